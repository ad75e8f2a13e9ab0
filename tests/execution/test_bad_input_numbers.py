"""Bad numbers and misbehaving user plants: a clear one-line error or a recorded design failure,
never a traceback, a warning on standard error, or a hang.

- a user plant that raises, returns a wrong shape or type, or recurses during a trial ends that
  design (exit 1, one line naming design, trial and exception; its traceback in the manifest);
  the other designs still run; at start-up (a module that fails to import, ``os:system``) it is
  bad input (exit 2, one line naming ``plant.name``, nothing written);
- numerical failures of a stage (``LinAlgError``, ``OverflowError``) end the design naming the
  trial; a NaN plant Jacobian leaves the bound checks undetermined, the analysis does not crash;
- start-up: ranges that overflow, configurations larger than the machine's memory, weights whose
  squares overflow, integers too long to read: exit 2, one line, nothing written;
- input files: complex, boolean, text, record or empty arrays refused, no numpy warning;
- duplicate keys in YAML (files and ``--set`` mappings) refused naming the key and both lines;
- no float parameter may be inf or NaN (the manifest could not record it).
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path

import numpy as np
import pytest

from pipeline.cli import main
from pipeline.config import Config, load_config
from tests.helpers import run_cli

QUICK = ["--log-only", "--no-progress", "--set", "trials=2", "--set", "designs=[ptype]"]


def refused(argv, out, capsys) -> str:
    """``main(argv)`` exits 2 with one ``error:`` line, no warning, nothing written; returns the line."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        code = main(argv)
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert code == 2, captured.err
    assert len(lines) == 1 and lines[0].startswith("error: "), captured.err
    assert not caught, [str(w.message) for w in caught]
    assert not Path(out).exists()
    return lines[0]


def one_line_per_failed_design(stderr: str, designs: int = 1) -> list[str]:
    lines = stderr.strip().splitlines()
    assert "Traceback" not in stderr and "Warning" not in stderr, stderr
    assert len(lines) == designs and all(line.startswith("error: design ") for line in lines), stderr
    return lines


# --- 7. user plants -----------------------------------------------------------------------------

MISBEHAVING = [
    # (plant, words the one line must hold)
    ("RaisesOnce", ["step()", "RuntimeError", "the user's plant failed"]),
    ("DividesByZeroOnce", ["output()", "ZeroDivisionError"]),
    ("WrongShapeOnce", ["step()", "shape (3,)"]),
    ("ScalarOnce", ["step()", "shape ()"]),
    ("RecursesOnce", ["step()", "RecursionError"]),
    ("ComplexOnce", ["step()", "complex128"]),
    ("TextOnce", ["step()", "<U1"]),
    ("BadJacobianOnce", ["jacobians()", "shape (3, 3)"]),
    ("NaNOnce", ["output is not finite", "t=0"]),  # a divergence, also of y(0)
]


@pytest.mark.parametrize("plant, words", MISBEHAVING, ids=[p for p, _ in MISBEHAVING])
def test_a_plant_that_misbehaves_mid_run_ends_only_its_design(plant, words, tmp_path, capsys):
    out = tmp_path / "run"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        code = main(
            [
                "run",
                "--out",
                str(out),
                "--log-only",
                "--no-progress",
                "--set",
                "trials=5",
                "--set",
                f"plant.name=tests.support.bad_plants:{plant}",
                "--set",
                "designs=[ptype, ddpilc]",
            ]
        )
    captured = capsys.readouterr()
    assert code == 1
    assert not caught, [str(w.message) for w in caught]
    (line,) = one_line_per_failed_design(captured.err)
    assert line.startswith("error: design 'ptype': trial 3: ") and all(w in line for w in words), line
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "failed"
    ptype, ddpilc = manifest["designs"]["ptype"], manifest["designs"]["ddpilc"]
    assert (
        ptype["status"] == "failed"
        and ptype["trials_completed"] == 3
        and ptype["error"] == line.removeprefix("error: ")
    )
    assert ddpilc["status"] == "complete" and ddpilc["trials_completed"] == 5  # the next design still ran
    if plant not in ("NaNOnce", "WrongShapeOnce", "ScalarOnce", "ComplexOnce", "TextOnce", "BadJacobianOnce"):
        assert "bad_plants.py" in ptype["traceback"]  # the user's own traceback
    else:
        assert "traceback" not in ptype
    # the run is whole: --resume has nothing to do, check finds no damage
    assert (
        main(
            [
                "run",
                "--out",
                str(out),
                "--resume",
                "--log-only",
                "--no-progress",
                "--set",
                "trials=5",
                "--set",
                f"plant.name=tests.support.bad_plants:{plant}",
                "--set",
                "designs=[ptype, ddpilc]",
            ]
        )
        == 1
    )
    assert "Traceback" not in capsys.readouterr().err
    assert main(["check", str(out), "-q"]) == 0


@pytest.mark.slow
def test_a_plant_failure_is_one_line_in_a_fresh_process(tmp_path):
    done = run_cli(
        "run",
        "--out",
        str(tmp_path / "run"),
        "--no-progress",
        "--set",
        "trials=5",
        "--set",
        "plant.name=tests.support.bad_plants:RecursesOnce",
        "--set",
        "designs=[ptype, ddpilc]",
    )
    assert done.returncode == 1, done.stderr
    (line,) = one_line_per_failed_design(done.stderr)
    assert "design 'ptype': trial 3" in line and "RecursionError" in line


STARTUP = {
    "syntax.py": "x = (\n",
    "zero.py": "1 / 0\n",
    "raises.py": "raise RuntimeError('module fails')\n",
}


@pytest.mark.parametrize(
    "spec, words",
    [
        ("syntax:Plant", ["SyntaxError", "syntax"]),
        ("zero:Plant", ["ZeroDivisionError"]),
        ("raises:Plant", ["RuntimeError", "module fails"]),
        ("os:system", ["built-in"]),
        ("os:abort", ["built-in"]),
        ("tests.support.bad_plants:factory_that_raises", ["the factory failed"]),
        ("tests.support.bad_plants:ComplexAtOnce", ["complex128"]),
    ],
)
def test_a_plant_that_fails_at_start_up_is_bad_input(spec, words, tmp_path, capsys, monkeypatch):
    for name, text in STARTUP.items():
        (tmp_path / name).write_text(text)
    monkeypatch.syspath_prepend(str(tmp_path))
    out = tmp_path / "run"
    line = refused(["run", "--out", str(out), *QUICK, "--set", f"plant.name={spec}"], out, capsys)
    assert "plant.name" in line and all(w in line for w in words), line


def test_a_reference_of_complex_values_is_refused(tmp_path, capsys):
    out = tmp_path / "run"
    line = refused(
        ["run", "--out", str(out), *QUICK, "--set", "reference.name=tests.support.bad_plants:complex_reference"],
        out,
        capsys,
    )
    assert "reference.name" in line and "complex128" in line


# --- 8. numerical failures ------------------------------------------------------------------------


def test_a_stage_that_fails_numerically_ends_its_design_naming_the_trial(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(
        [
            "run",
            "--out",
            str(out),
            "--log-only",
            "--no-progress",
            "--set",
            "trials=3",
            "--set",
            "designs=[poilc, ptype]",
            "--set",
            "poilc.lifting.centers_low=-1e200",
            "--set",
            "poilc.lifting.centers_high=1e200",
        ]
    )
    assert code == 1
    (line,) = one_line_per_failed_design(capsys.readouterr().err)
    assert (
        line == "error: design 'poilc': trial 0: identify stage: numerical failure (LinAlgError: SVD did not converge)"
    )
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["designs"]["poilc"]["status"] == "failed" and "svd" in manifest["designs"]["poilc"]["traceback"]
    assert manifest["designs"]["ptype"]["status"] == "complete"


def test_an_overflow_in_a_stage_ends_its_design(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(
        [
            "run",
            "--out",
            str(out),
            "--log-only",
            "--no-progress",
            "--set",
            "trials=2",
            "--set",
            "designs=[poilc]",
            "--set",
            "poilc.lifting.basis=gaussian",
            "--set",
            "poilc.lifting.sigma=1e300",
        ]
    )
    assert code == 1
    (line,) = one_line_per_failed_design(capsys.readouterr().err)
    assert "design 'poilc': trial 0: identify stage: numerical failure (OverflowError" in line


@pytest.mark.slow
def test_a_nan_plant_jacobian_leaves_the_bound_checks_undetermined(tmp_path):
    out = tmp_path / "run"
    done = run_cli(
        "run",
        "--out",
        str(out),
        "--no-progress",
        "--no-figures",
        "--no-view",
        "--set",
        "trials=3",
        "--set",
        "designs=[poilc, ptype]",
        "--set",
        "plant.name=tests.support.bad_plants:NaNJacobian",
    )
    assert done.returncode == 0 and done.stderr == "", done.stderr
    import polars as pl

    bounds = pl.read_parquet(out / "bounds.parquet")
    for design in ("poilc", "ptype"):
        mine = bounds.filter(pl.col("design") == design)
        fitted = mine.filter(pl.col("check").str.contains("fitted"))
        assert fitted.height == 2 and fitted["holds"].is_null().all() and fitted["observed"].is_nan().all()
        jac = mine.filter(pl.col("check").str.contains("beta_G~"))
        assert jac["holds"].is_null().all()
    shown = run_cli("analyse", str(out), "--bounds")
    assert shown.returncode == 0 and shown.stderr == "", shown.stderr
    assert "undetermined: the plant's Jacobian J_k is not finite" in shown.stdout


def test_norms_of_non_finite_matrices_are_nan():
    from pipeline.analysis.bounds import _norms, _radii
    from pipeline.analysis.spans import spectral_norm, spectral_radius

    good, bad = np.eye(3), np.full((3, 3), np.nan)
    assert np.array_equal(_norms([good, bad, good]), [1.0, np.nan, 1.0], equal_nan=True)
    assert np.array_equal(_radii([bad, good]), [np.nan, 1.0], equal_nan=True)
    big_bad = np.eye(401)
    big_bad[0, 0] = np.inf
    assert np.isnan(spectral_norm(big_bad)) and np.isnan(spectral_radius(big_bad))


# --- 9. start-up: ranges, memory, weights, long integers -------------------------------------------


@pytest.mark.parametrize(
    "args, key",
    [
        (["--set", "initial_input.low=-1e308", "--set", "initial_input.high=1e308"], "initial_input.high"),
        (
            [
                "--set",
                "designs=[poilc]",
                "--set",
                "poilc.lifting.centers_low=-1e308",
                "--set",
                "poilc.lifting.centers_high=1e308",
            ],
            "poilc.lifting.centers_high",
        ),
        (["--set", "designs=[poilc, ptype]", "--set", "N=10000000"], "N = 10000000"),
        (["--set", "designs=[ptype]", "--set", "N=10000000"], "N = 10000000"),  # its analysis: J_k, L_k of (N, N)
        (["--set", "designs=[ddoilc]", "--set", "N=10000000"], "N = 10000000"),
        (["--set", "designs=[ddpilc]", "--set", "ddpilc.n_p=100000000000"], "ddpilc.n_p = 100000000000"),
        (["--set", "designs=[ddpilc]", "--set", "ddpilc.m=100000000000"], "ddpilc.m = 100000000000"),
        (["--set", "designs=[poilc]", "--set", "poilc.lifting.n_centers=10000000000"], "poilc.lifting.n_centers = "),
        (
            [
                "--set",
                "designs=[poilc]",
                "--set",
                "poilc.lifting.basis=polynomial",
                "--set",
                "poilc.lifting.degree=1000000",
            ],
            "poilc.lifting.degree = ",
        ),
        (
            ["--set", "designs=[poilc]", "--set", "poilc.window=all", "--set", "trials=1000000000"],
            "poilc.window = all, trials",
        ),
        (["--set", "N=1" + "0" * 5000], "N"),
        (["--set", "designs=[poilc]", "--set", "poilc.Q=1e308"], "poilc.Q"),
        (["--set", "designs=[poilc]", "--set", "poilc.R=[1e200, 1, 1]", "--set", "N=3"], "poilc.R"),
    ],
    ids=lambda v: " ".join(v)[:60] if isinstance(v, list) else None,
)
def test_start_up_extremes_are_refused_in_one_line(args, key, tmp_path, capsys):
    out = tmp_path / "run"
    line = refused(["run", "--out", str(out), "--log-only", "--no-progress", "--set", "trials=2", *args], out, capsys)
    assert key in line, line
    if " = " in key:  # the memory estimate names each key with its value
        assert "memory" in line and "physical memory" in line


def test_the_memory_limit_is_the_machines_physical_memory(monkeypatch):
    from pipeline import resources as cores
    from pipeline.errors import ConfigError

    assert cores.physical_memory() == os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    config, _ = load_config(None, ["N=100000"])
    monkeypatch.setattr(cores, "physical_memory", lambda: 64 << 30)
    with pytest.raises(ConfigError, match=r"^N = 100000: the run would need at least 596 GiB of memory \(poilc: "):
        cores.refuse_beyond_memory(config, 2, 1, 1)
    cores.refuse_beyond_memory(load_config(None, [])[0], 2, 1, 1)  # the case study fits in far less
    monkeypatch.setattr(cores, "physical_memory", lambda: 1 << 30)
    cores.refuse_beyond_memory(
        load_config(None, ["N=2000", "trials=10"])[0], 2, 1, 1
    )  # README's long trials: about 0.5 GiB


@pytest.mark.slow
def test_a_large_predictor_order_needs_no_square_matrix(tmp_path):
    out = tmp_path / "run"
    assert (
        main(
            [
                "run",
                "--out",
                str(out),
                "--log-only",
                "--no-progress",
                "--set",
                "trials=3",
                "--set",
                "designs=[ddpilc]",
                "--set",
                "ddpilc.n_p=100000",
            ]
        )
        == 0
    )
    small = tmp_path / "small"
    assert (
        main(
            [
                "run",
                "--out",
                str(small),
                "--log-only",
                "--no-progress",
                "--set",
                "trials=3",
                "--set",
                "designs=[ddpilc]",
            ]
        )
        == 0
    )
    assert (
        main(["stage", "identify", str(small), "--design", "ddpilc", "--trial", "0", "--set", "ddpilc.n_p=100000"]) == 0
    )


def test_an_integer_too_long_to_read_in_a_parameter_file(tmp_path, capsys):
    params = tmp_path / "long.yaml"
    params.write_text("N: 1" + "0" * 5000 + "\n")
    out = tmp_path / "run"
    line = refused(["run", "--out", str(out), "--params", str(params)], out, capsys)
    assert "long.yaml" in line and "line 1" in line and "too long" in line


# --- 14. input files and warnings --------------------------------------------------------------


@pytest.fixture
def arrays(tmp_path):
    d = tmp_path / "arrays"
    d.mkdir()
    np.save(d / "complex.npy", np.full(50, 0.1 + 0.5j))
    np.save(d / "bool.npy", np.ones(50, dtype=bool))
    np.save(d / "text.npy", np.array(["0.1"] * 50))
    np.save(d / "records.npy", np.zeros(50, dtype=[("u", float)]))
    np.save(d / "empty.npy", np.zeros(0))
    np.savez(d / "archive.npz", u=np.zeros(50))
    (d / "archive.npy").write_bytes((d / "archive.npz").read_bytes())
    (d / "empty.csv").write_text("")
    np.save(d / "ints.npy", np.zeros(50, dtype=np.int64))
    return d


@pytest.mark.parametrize(
    "name, words",
    [
        ("complex.npy", ["complex128", "real numbers"]),
        ("bool.npy", ["bool"]),
        ("text.npy", ["<U3"]),
        ("records.npy", ["records"]),
        ("empty.npy", ["no values"]),
        ("archive.npy", ["not a single array"]),
        ("empty.csv", ["no values"]),
    ],
)
def test_input_arrays_that_are_not_real_numbers_are_refused(name, words, arrays, tmp_path, capsys):
    out = tmp_path / "run"
    line = refused(["run", "--out", str(out), *QUICK, "--set", f"initial_input.file={arrays / name}"], out, capsys)
    assert "initial_input.file" in line and all(w in line for w in words), line


def test_integer_input_arrays_are_read_as_numbers(arrays, tmp_path):
    assert (
        main(["run", "--out", str(tmp_path / "run"), *QUICK, "--set", f"initial_input.file={arrays / 'ints.npy'}"]) == 0
    )


@pytest.mark.slow
def test_an_empty_csv_prints_no_numpy_warning(arrays, tmp_path):
    done = run_cli("run", "--out", str(tmp_path / "run"), *QUICK, "--set", f"initial_input.file={arrays / 'empty.csv'}")
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "Warning" not in done.stderr, done.stderr


@pytest.mark.slow
def test_a_diverging_gain_prints_no_runtime_warning(tmp_path):
    done = run_cli("run", "--out", str(tmp_path / "run"), *QUICK, "--set", "ptype.alpha=1e308")
    assert done.returncode == 1
    (line,) = one_line_per_failed_design(done.stderr)
    assert line.startswith("error: design 'ptype': trial 1: state exceeds the bound"), line


# --- 13. duplicate keys ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "text, words",
    [
        ("poilc:\n  gamma: 0.9\ntrials: 3\npoilc:\n  tol: 1.0e-9\n", ["'poilc' given twice", "line 1", "line 4"]),
        (
            "poilc:\n  lifting:\n    sigma: 2.0\n    sigma: 3.0\n",
            ["'poilc.lifting.sigma' given twice", "line 3", "line 4"],
        ),
        ("designs: [poilc]\ndesigns: [ptype]\n", ["'designs' given twice", "line 1", "line 2"]),
    ],
)
def test_duplicate_keys_in_a_parameter_file_are_refused(text, words, tmp_path, capsys):
    params = tmp_path / "dup.yaml"
    params.write_text(text)
    out = tmp_path / "run"
    line = refused(["run", "--out", str(out), "--params", str(params)], out, capsys)
    assert "dup.yaml" in line and all(w in line for w in words), line


def test_duplicate_keys_in_a_set_mapping_are_refused(tmp_path, capsys):
    out = tmp_path / "run"
    line = refused(["run", "--out", str(out), "--set", "poilc={gamma: 0.9, gamma: 0.5}"], out, capsys)
    assert "'gamma' given twice" in line and "column" in line


def test_yaml_merge_keys_and_equal_keys_in_different_mappings_are_fine(tmp_path):
    params = tmp_path / "ok.yaml"
    params.write_text("poilc:\n  gamma: 0.9\nddpilc:\n  gamma: 0.9\n")
    assert load_config(params)[0].poilc.gamma == 0.9


# --- 3. inf and NaN ------------------------------------------------------------------------------


def _float_keys(model, prefix=""):
    from pydantic import BaseModel

    for name, field in model.model_fields.items():
        key = prefix + (field.alias or name)
        value = getattr(model(), name) if False else field.default
        if isinstance(value, BaseModel):
            yield from _float_keys(type(value), key + ".")
        elif isinstance(value, float) or (value is None and "float" in str(field.annotation)):
            yield key


FLOAT_KEYS = sorted(_float_keys(Config))


def test_every_float_parameter_is_found():
    assert {
        "poilc.max_condition",
        "poilc.max_spectral_radius",
        "poilc.rcond",
        "ddoilc.eps_reset",
        "plant.bound",
        "ddpilc.eps_reset",
        "initial_input.low",
        "poilc.lifting.sigma",
    } <= set(FLOAT_KEYS)


@pytest.mark.parametrize("key", FLOAT_KEYS)
@pytest.mark.parametrize("value", [".inf", "-.inf", ".nan"])
def test_no_float_parameter_accepts_inf_or_nan(key, value):
    from pipeline.errors import ConfigError

    with pytest.raises(ConfigError, match=rf"^parameters: {key} = "):
        load_config(None, [f"{key}={value}"])


def test_an_infinite_limit_is_refused_before_anything_is_written(tmp_path, capsys):
    out = tmp_path / "fresh"
    line = refused(["run", "--out", str(out), "--log-only", "--set", "poilc.max_condition=.inf"], out, capsys)
    assert line == "error: parameters: poilc.max_condition = inf: Input should be a finite number"


@pytest.mark.parametrize(
    "low, high, key",
    [
        (
            "initial_input.low=1",
            "initial_input.high=0",
            "initial_input.high: expected a value above initial_input.low=1.0",
        ),
        (
            "poilc.lifting.centers_low=2",
            "poilc.lifting.centers_high=2",
            "poilc.lifting.centers_high: expected a value above poilc.lifting.centers_low=2.0",
        ),
    ],
)
def test_an_empty_range_to_draw_from_is_refused(low, high, key, tmp_path, capsys):
    err = refused(
        ["run", "--out", str(tmp_path / "r"), *QUICK, "--set", "designs=[poilc]", "--set", low, "--set", high],
        tmp_path / "r",
        capsys,
    )
    assert key in err, err
