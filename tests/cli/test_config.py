"""params.yaml and the built-in defaults; the sweep section; the run's spawn key."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.config import Config, SweepParams, load_config, load_sweep_params, read_yaml
from pipeline.errors import ConfigError
from pipeline.seeds import Streams, spawn_key
from tests.helpers import ROOT


def test_params_yaml_repeats_the_built_in_defaults():
    config, _ = load_config(ROOT / "params.yaml")
    assert config.model_dump() == Config().model_dump()
    assert load_sweep_params(ROOT / "params.yaml") == SweepParams()
    assert set(read_yaml(ROOT / "params.yaml")) == set(Config.model_fields) | {"sweep"}
    # every key, at every depth, is written out (params.yaml documents them all)

    def keys(data, prefix=""):
        out = set()
        for key, value in data.items():
            out.add(prefix + key)
            if isinstance(value, dict) and value:
                out |= keys(value, f"{prefix}{key}.")
        return out

    written = keys({k: v for k, v in read_yaml(ROOT / "params.yaml").items() if k != "sweep"})
    assert sorted(keys(Config().model_dump(mode="json", by_alias=True)) - written) == []


def test_a_run_ignores_the_sweep_section_and_sweep_errors_name_the_key(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("trials: 2\nsweep:\n  seeds: 0\n")
    config, _ = load_config(path)
    assert config.trials == 2
    with pytest.raises(ConfigError, match=r"sweep\.seeds = 0"):
        load_sweep_params(path)
    path.write_text("sweep:\n  grid: {'not a key': [1]}\n")
    with pytest.raises(ConfigError, match="not a dotted parameter key"):
        load_sweep_params(path)
    path.write_text("sweep:\n  colour: red\n")
    with pytest.raises(ConfigError, match=r"sweep\.colour"):
        load_sweep_params(path)
    with pytest.raises(ConfigError, match="spawn_key"):
        load_config(None, ["spawn_key=[-1]"])


def test_spawn_key_makes_child_streams_of_the_root():
    alone, child = Streams(7), Streams(7, [3])
    a = alone("initial_input").random(4)
    c = child("initial_input").random(4)
    assert not np.array_equal(a, c)
    expected = np.random.default_rng(np.random.SeedSequence(7, spawn_key=(3, *spawn_key("initial_input")))).random(4)
    assert np.array_equal(c, expected)
    # a sweep's run i is below child i of the root: SeedSequence(7).spawn gives the same child
    assert np.random.SeedSequence(7).spawn(4)[3].spawn_key == (3,)
    assert child.used["initial_input"][0] == 3


def test_a_parameter_file_that_is_not_a_regular_file_or_too_large_is_refused(tmp_path, monkeypatch):
    """A FIFO would block for ever and ``/dev/zero`` fill the memory: refused, naming the file and what it is."""
    import os

    from tests.helpers import no_hang

    fifo = tmp_path / "params.yaml"
    os.mkfifo(fifo)
    with no_hang(), pytest.raises(ConfigError, match="params.yaml: the parameter file is a FIFO, not a regular file"):
        read_yaml(fifo)
    with no_hang(), pytest.raises(ConfigError, match="/dev/zero: the parameter file is a device, not a regular file"):
        read_yaml(Path("/dev/zero"))
    with pytest.raises(ConfigError, match="the parameter file is a directory, not a regular file"):
        read_yaml(tmp_path)
    big = tmp_path / "big.yaml"
    big.write_text("trials: 3\n" + "# padding\n" * 20)
    monkeypatch.setattr("pipeline.config.PARAMS_MAX_BYTES", 100)
    with pytest.raises(ConfigError, match="big.yaml: the parameter file is larger than"):
        read_yaml(big)
    monkeypatch.setattr("pipeline.config.PARAMS_MAX_BYTES", 1000)
    assert read_yaml(big) == {"trials": 3}


@pytest.mark.parametrize("text", ["a: &a [*a]\n", "a1: &a1 [1, 2]\na2: [*a1, *a1]\n", "base: &b {trials: 3}\n<<: *b\n"])
def test_yaml_aliases_are_refused_with_the_line(tmp_path, text):
    """An alias of its own anchor is a structure without end (a RecursionError before) and nested aliases
    grow exponentially (a "billion laughs" file never finished): no alias is read, in a file or a --set."""
    from pipeline.config import apply_override

    path = tmp_path / "p.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=r"p.yaml: not valid YAML at line \d+, column \d+: an alias \(\*\w+\)"):
        read_yaml(path)
    with pytest.raises(ConfigError, match=r"--set 'poilc.Q=&a \[\*a\]': an alias \(\*a\)"):
        apply_override({}, "poilc.Q=&a [*a]")
    path.write_text("trials: &t 3\n")  # an anchor alone is harmless
    assert read_yaml(path) == {"trials": 3}


@pytest.mark.parametrize("depth", [65, 400])
def test_parameters_nested_too_deep_are_refused_in_one_line(tmp_path, depth):
    from tests.helpers import cli

    why = "nested too deep to read" if depth > 100 else "nested more than 64 levels deep (lists and mappings)"
    params = tmp_path / "p.yaml"
    params.write_text("poilc:\n  Q: " + "[" * depth + "]" * depth + "\n")
    done = cli("run", "--params", params, "--out", tmp_path / "r")
    prefix = f"error: {params}: " + ("not valid YAML: " if depth > 100 else "")
    assert done.returncode == 2 and done.stderr == f"{prefix}{why}\n"
    value = "[" * depth + "]" * depth
    done = cli("run", "--out", tmp_path / "r", "--set", f"poilc.Q={value}")
    assert done.returncode == 2
    assert done.stderr == f"error: --set {('poilc.Q=' + value)[:60]!r}...: the value is {why}\n"
    assert not (tmp_path / "r").exists()


def test_an_indexed_field_unquoted_in_a_set_flow_mapping_says_to_quote_it(tmp_path):
    with pytest.raises(ConfigError) as exc:
        load_config(None, [f"out={tmp_path}", "measurement.y={topic: /rig/joint_states, field: position[1]}"])
    assert str(exc.value) == (
        "--set 'measurement.y={topic: /rig/joint_states, field: position[1]}': the value is not valid YAML "
        "(expected ',' or '}', but got '['); inside {...} or [...] quote a value that holds brackets, braces or "
        'commas, e.g. field: "position[1]"'
    )
    config, _ = load_config(
        None,
        [
            f"out={tmp_path}",
            "plant.name=external",
            "plant.n=0",
            "plant.l=1",
            "plant.m=1",
            "poilc.lifting.delays=2",
            'measurement.y={topic: /rig/joint_states, field: "position[1]"}',
        ],
    )
    assert (config.measurement.y.topic, config.measurement.y.field) == ("/rig/joint_states", "position[1]")
    # a value that only looks like text stays text, for the schema to judge
    with pytest.raises(ConfigError, match=r"^parameters: poilc.gamma"):
        load_config(None, [f"out={tmp_path}", "poilc.gamma=a[1"])


@pytest.mark.parametrize(("yaml_key", "shown"), [("true", "True"), ("1", "1"), ("null", "None")])
def test_a_key_yaml_reads_as_another_type_is_named_as_such(tmp_path, yaml_key, shown):
    params = tmp_path / "p.yaml"
    params.write_text(f"poilc:\n  {yaml_key}: 5\n")
    with pytest.raises(ConfigError) as exc:
        load_config(params)
    assert str(exc.value) == (
        f"{params}: poilc: the key {shown} is not a parameter name (YAML reads true, false, yes, no, on, off, "
        "null and numbers unquoted as such: quote a name that looks like one)"
    )
