"""The typed manifest: a lossless round trip of what a run writes, and one-line errors naming the field."""

from __future__ import annotations

import json
import re
import shutil

import pytest

from pipeline.cli import main
from pipeline.errors import ManifestError
from pipeline.store.manifest import MANIFEST, DesignEntry, Status, manifest_from_json, read_manifest


def test_a_run_s_manifest_reads_back_to_the_same_json(small_run):
    written = json.loads((small_run / MANIFEST).read_text())
    manifest = read_manifest(small_run)
    assert manifest.to_json() == written
    assert list(manifest.to_json()) == list(written)  # nothing added, nothing left out
    assert manifest.status is Status.COMPLETE and all(isinstance(e, DesignEntry) for e in manifest.designs.values())
    assert manifest.config().designs == written["params"]["designs"]


def test_fields_never_set_stay_out_of_the_file():
    entry = DesignEntry(log="poilc.mcap", trials_requested=3)
    assert "seconds" not in entry.model_dump(exclude_unset=True)
    entry.seconds = 1.5
    assert entry.model_dump(exclude_unset=True)["seconds"] == 1.5


def test_assignments_are_validated():
    entry = DesignEntry(log="poilc.mcap", trials_requested=3)
    entry.status = "failed"
    assert entry.status is Status.FAILED and entry.ended
    with pytest.raises(ValueError):
        entry.status = "done"
    with pytest.raises(ValueError):
        entry.trials_completed = -1


def _edit(data: dict, path: str, value) -> dict:
    *parents, last = path.split(".")
    node = data
    for part in parents:
        node = node[part]
    if value is KeyError:
        del node[last]
    else:
        node[last] = value
    return data


@pytest.mark.parametrize(
    "path, value, named",
    [
        ("designs.poilc.status", 12, "designs.poilc.status = 12"),
        ("designs.poilc.status", "done", "designs.poilc.status = 'done'"),
        ("designs.poilc.trials_completed", -1, "designs.poilc.trials_completed = -1"),
        ("designs.poilc.log", "../poilc.mcap", "designs.poilc.log = '../poilc.mcap'"),
        ("designs.poilc.log", "thesis.tex", "designs.poilc.log = 'thesis.tex': expected 'poilc.mcap'"),
        ("params.designs", ["ptype"], "designs.poilc: not one of the run's designs"),
        ("designs.poilc.seconds", float("inf"), "designs.poilc.seconds = inf"),
        ("status", None, "status = None"),
        ("designs", KeyError, "no 'designs' entry"),
        ("seeds.root", "zero", "seeds.root = 'zero'"),
        ("surprise", 1, "unknown entry 'surprise'"),
        ("params.N", "abc", "params: N = 'abc'"),
        ("params.N", None, "params: N = None"),
        ("params.N", float("inf"), "params: N = inf"),
        ("params.poilc.gamma", 2.0, "params: poilc.gamma = 2.0"),
    ],
)
def test_an_invalid_field_is_named(small_run, path, value, named):
    data = _edit(json.loads((small_run / MANIFEST).read_text()), path, value)
    with pytest.raises(ManifestError) as info:
        manifest_from_json(data, "run/manifest.json")
    message = str(info.value)
    assert message.startswith("run/manifest.json: ") and named in message and "\n" not in message


def test_the_command_line_exits_2_with_one_line_and_changes_nothing(small_run, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(small_run, run)
    text = (run / MANIFEST).read_text().replace('"N": 50', '"N": 1e400', 1)
    assert text != (run / MANIFEST).read_text()
    (run / MANIFEST).write_text(text)
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    for command in (["analyse", str(run)], ["figures", str(run)], ["replay", str(run)], ["view", str(run)]):
        capsys.readouterr()
        assert main(command) == 2, command
        err = capsys.readouterr().err.strip()
        assert "params: N = inf" in err and len(err.splitlines()) == 1 and "Traceback" not in err, (command, err)
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()} == before
    assert main(["check", str(run)]) == 1
    assert "params: N = inf" in capsys.readouterr().out


@pytest.mark.parametrize("depth", [65, 2000])
def test_a_manifest_nested_too_deep_is_one_line_for_every_command(small_run, tmp_path, depth):
    from tests.helpers import cli

    run_dir = tmp_path / "run"
    shutil.copytree(small_run, run_dir)
    data = json.loads((run_dir / MANIFEST).read_text())
    data["params"]["poilc"]["Q"] = "DEEP"
    (run_dir / MANIFEST).write_text(json.dumps(data).replace('"DEEP"', "[" * depth + "]" * depth))
    # 65 levels: json reads them, the depth check refuses; 2000: beyond the recursion limit of json itself
    why = "nested too deep to read" if depth > 1000 else "nested more than 64 levels deep (lists and mappings)"
    with pytest.raises(ManifestError, match=rf"^{run_dir / MANIFEST}: not a manifest \({re.escape(why)}\)$"):
        read_manifest(run_dir)
    before = (run_dir / MANIFEST).read_bytes()
    for args in (["analyse", run_dir], ["run", "--out", run_dir, "--force", "--set", "trials=1"]):
        done = cli(*args)
        assert done.returncode == 2 and done.stderr.count("\n") == 1 and why in done.stderr, (args, done.stderr)
    done = cli("check", run_dir)
    assert done.returncode == 1 and f"problem: {run_dir / MANIFEST}: not a manifest ({why})" in done.stdout
    assert (run_dir / MANIFEST).read_bytes() == before


def test_nesting_is_measured_without_recursion():
    from pipeline.config import nesting_problem

    deep: list = []
    node = deep
    for _ in range(100_000):
        node.append([])
        node = node[0]
    assert nesting_problem(deep) == "nested more than 64 levels deep (lists and mappings)"
    assert nesting_problem({"a": [{"b": [1, 2]}]}) is None and nesting_problem(5) is None
    assert nesting_problem([[1]], limit=2) is None and nesting_problem([[[1]]], limit=2) is not None
