"""The command line end to end, and bad input: exit 2, one line naming the key, nothing written."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from pipeline.cli import main
from tests.helpers import cli, run_cli


@pytest.mark.slow
def test_run_then_analyse_end_to_end(tmp_path):
    out = tmp_path / "run"
    done = run_cli("run", "--set", "trials=6", "--out", str(out))
    assert done.returncode == 0, done.stderr
    assert "RMSE" in done.stdout and all(d in done.stdout for d in ("poilc", "ptype", "ddoilc", "ddpilc"))
    assert "Traceback" not in done.stderr
    assert sorted(p.name for p in out.iterdir()) == [
        "bounds.parquet",
        "ddoilc.cache.npz",
        "ddoilc.mcap",
        "ddpilc.cache.npz",
        "ddpilc.mcap",
        "figures",
        "manifest.json",
        "metrics.parquet",
        "poilc.cache.npz",
        "poilc.mcap",
        "ptype.cache.npz",
        "ptype.mcap",
        "run.rrd",
        "samples.parquet",
    ]  # the analysis caches (<design>.cache.npz) too
    assert sorted(p.name for p in (out / "figures").iterdir()) == [
        "fig2_output.png",
        "fig3_error.png",
        "fig4_cost.png",
        "fig5_modelling_error.png",
        "fig6_rmse.png",
        "fig7_bounds.png",
    ]
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "complete" and manifest["designs"]["poilc"]["trials_completed"] == 6
    assert manifest["versions"]["numpy"] == np.__version__

    shown = run_cli("analyse", str(out), "--format", "json")
    assert shown.returncode == 0, shown.stderr
    rows = json.loads(shown.stdout)  # stdout is nothing but the JSON array
    designs = ["poilc", "ptype", "ddoilc", "ddpilc"]
    assert [(r["design"], r["trial"]) for r in rows] == [(d, k) for d in designs for k in range(6)]
    assert all(r["J"] is None for r in rows if r["design"] != "poilc")
    poilc = [r["rmse"] for r in rows if r["design"] == "poilc"]
    assert poilc[-1] < poilc[0]
    assert all(r["J"] > 0 for r in rows if r["design"] == "poilc")

    table = run_cli("analyse", str(out))
    assert table.returncode == 0 and "rmse" in table.stdout

    again = run_cli("run", "--set", "trials=6", "--out", str(out))
    assert again.returncode == 2 and "--force" in again.stderr
    forced = run_cli("run", "--set", "trials=2", "--out", str(out), "--force")
    assert forced.returncode == 0
    assert json.loads((out / "manifest.json").read_text())["params"]["trials"] == 2


def test_analyse_json_matches_the_logged_artifacts(small_run, capsys):
    assert main(["analyse", str(small_run), "--format", "json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    from pipeline.store.log import read_log

    log = read_log(small_run / "poilc.mcap")
    for row, rec in zip([r for r in rows if r["design"] == "poilc"], log.trials, strict=True):
        e = rec.trial.e.reshape(-1)
        assert row["rmse"] == pytest.approx(np.sqrt(np.sum(e**2) / e.size), rel=1e-14)
        assert row["J"] == pytest.approx(e @ rec.gain.P @ e, rel=1e-12)


@pytest.fixture
def files(tmp_path):
    d = tmp_path / "files"
    d.mkdir()
    np.save(d / "centers_bad.npy", np.zeros((10, 3)))
    np.savetxt(d / "u0_nan.csv", np.r_[np.zeros(49), np.nan], delimiter=",")
    np.savetxt(d / "u0_short.csv", np.zeros(10), delimiter=",")
    (d / "broken.yaml").write_text("trials: [1, 2\nseed: 3\n")
    (d / "list.yaml").write_text("- 1\n- 2\n")
    (d / "not.npy").write_text("not numpy")
    return d


BAD_INPUTS = [
    # (arguments, text the one-line message must contain)
    (["--set", "poilc.gama=0.9"], "poilc.gama"),
    (["--set", "trials=abc"], "trials"),
    (["--set", "trials=0"], "trials"),
    (["--set", "poilc.gamma=1.5"], "poilc.gamma"),
    (["--set", "poilc.solver=newton"], "poilc.solver"),
    (["--set", "designs=[poilc, nope]"], "designs"),
    (["--set", "poilc.Q=[1, 2, 3]"], "poilc.Q"),
    (["--set", "N=2", "--set", "poilc.Q=[[1, 2], [2, 1]]"], "poilc.Q"),  # symmetric, not positive definite
    (["--set", "N=2", "--set", "poilc.R=[[1, 0.5], [0, 1]]"], "poilc.R"),  # not symmetric
    (["--set", "poilc.R=-5"], "poilc.R"),
    (["--set", "plant.name=no_such_plant"], "plant.name"),
    (["--set", "plant.x0=[0, 0, 0]"], "plant.x0"),
    (["--set", "initial_input.file=FILES/missing.npy"], "initial_input.file"),
    (["--set", "initial_input.file=FILES/u0_nan.csv"], "initial_input.file"),
    (["--set", "initial_input.file=FILES/u0_short.csv"], "initial_input.file"),
    (["--set", "initial_input.file=FILES/not.npy"], "initial_input.file"),
    (["--set", "poilc.lifting.centers_file=FILES/centers_bad.npy"], "poilc.lifting.centers_file"),
    (["--set", "ptype.alpha=.nan"], "ptype.alpha"),
    (["--set", "novalue"], "KEY=VALUE"),
    (["--params", "FILES/absent.yaml"], "absent.yaml"),
    (["--params", "FILES/broken.yaml"], "broken.yaml"),
    (["--params", "FILES/list.yaml"], "list.yaml"),
]


@pytest.mark.parametrize("args, key", BAD_INPUTS, ids=[" ".join(a) for a, _ in BAD_INPUTS])
def test_bad_input_exits_2_naming_the_key_and_writes_nothing(args, key, files, tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["run", "--out", str(out), *[a.replace("FILES", str(files)) for a in args]]
    assert main(argv) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), captured.err
    assert key in lines[0]
    assert captured.out == ""
    assert not out.exists()


def test_existing_run_dir_is_untouched_without_force(small_run, capsys):
    before = {p.name: p.read_bytes() for p in small_run.iterdir()}
    assert main(["run", "--out", str(small_run), "--set", "trials=2"]) == 2
    assert "exists" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in small_run.iterdir()} == before


def test_force_refuses_to_delete_a_directory_that_is_not_a_run(tmp_path, capsys):
    precious = tmp_path / "precious"
    precious.mkdir()
    (precious / "thesis.tex").write_text("years of work")
    assert main(["run", "--out", str(precious), "--force", "--set", "trials=1"]) == 2
    assert "not a run directory" in capsys.readouterr().err
    assert (precious / "thesis.tex").read_text() == "years of work"


def test_analyse_of_a_missing_run_dir(tmp_path, capsys):
    assert main(["analyse", str(tmp_path / "nothing")]) == 2
    assert "not found" in capsys.readouterr().err


@pytest.mark.slow
def test_a_diverging_design_fails_alone(tmp_path, capsys):
    """P-type with a huge gain diverges: exit 1, its trials so far logged, POILC still complete."""
    out = tmp_path / "div"
    code = main(
        [
            "run",
            "--out",
            str(out),
            "--set",
            "trials=6",
            "--set",
            "ptype.alpha=-40",
            "--set",
            "plant.bound=50",
            "--no-progress",
        ]
    )
    assert code == 1
    err = capsys.readouterr().err
    assert "design 'ptype'" in err and "trial" in err and "t=" in err
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "failed"
    assert manifest["designs"]["poilc"]["status"] == "complete"
    ptype = manifest["designs"]["ptype"]
    assert ptype["status"] == "failed" and 0 < ptype["trials_completed"] < 6
    from pipeline.store.log import read_log

    assert len(read_log(out / "ptype.mcap").trials) == ptype["trials_completed"]


@pytest.mark.slow
def test_help_lists_the_commands():
    """Every command has a line of its own in ``--help`` with its description, and nothing else is listed."""
    import re

    from pipeline.cli import COMMANDS

    done = run_cli("--help")
    assert done.returncode == 0, done.stderr
    section = done.stdout.split("positional arguments:")[1].split("options:")[0]
    listed = re.findall(r"^ {4}([a-z]+)(?: \(([a-z]+)\))?(?: {2,}\S|$)", section, re.M)
    names = {name for name, _ in listed} | {alias for _, alias in listed if alias}
    assert names == set(COMMANDS), (names, section)
    for name, _ in listed:  # each command's own --help works and describes it
        sub = run_cli(name, "--help")
        assert sub.returncode == 0 and sub.stdout.startswith(f"usage: python -m pipeline {name}"), (name, sub.stderr)
    done = run_cli("run", "--help")
    for option in ("--set", "--force", "--resume", "--params", "--out", "--log-only", "--no-figures", "--no-view"):
        assert re.search(rf"^\s+(\S+, )?{option}\b", done.stdout, re.M), option


@pytest.mark.slow
@pytest.mark.parametrize("window, starts", [("current", [0, 1, 2, 3]), ("all", [0, 0, 0, 0]), ("2", [0, 0, 1, 2])])
def test_the_data_window_reaches_identify_through_the_runner(window, starts, tmp_path):
    from pipeline.store.log import read_log

    out = tmp_path / window
    assert (
        main(
            [
                "run",
                "--out",
                str(out),
                "--set",
                "trials=4",
                "--set",
                "designs=[poilc]",
                "--set",
                f"poilc.window={window}",
                "--no-progress",
            ]
        )
        == 0
    )
    assert [r.model.window_start for r in read_log(out / "poilc.mcap").trials] == starts


class WrongOutputPlant:
    """Declares one output but returns two."""

    n, l, m = 2, 1, 1

    def step(self, x, u):
        return x * 0.5 + u[0]

    def output(self, x):
        return x


def test_a_user_plant_with_wrong_shapes_is_refused_before_any_trial(tmp_path, capsys):
    out = tmp_path / "wrong"
    assert main(["run", "--out", str(out), "--set", "plant.name=tests.cli.test_cli:WrongOutputPlant"]) == 2
    err = capsys.readouterr().err
    assert "plant.name" in err and "output() returns shape (2,)" in err and "shape (1,)" in err
    assert not out.exists()


@pytest.mark.slow
@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="the run's helper processes need two cores")
def test_run_with_helper_processes_writes_what_a_run_without_them_writes(tmp_path):
    """`run` on two cores analyses, draws and writes the timeline in two forked helpers
    (pipeline.execution.postrun); with POILC_WORKERS=1 it does everything in order in one process.  The
    tables are equal, the figures byte for byte."""
    import polars as pl

    outs = {}
    for label, workers in (("helpers", None), ("alone", "1")):
        out = outs[label] = tmp_path / label
        env = {"POILC_WORKERS": workers} if workers else {}
        done = run_cli("run", "--set", "trials=5", "--out", out, env=env, unset=["POILC_WORKERS"])
        assert done.returncode == 0, done.stderr
        assert "figures: 6 PNG files" in done.stdout and "timeline:" in done.stdout
        assert (out / "run.rrd").stat().st_size > 0
    for name in ("metrics", "samples", "bounds"):
        a, b = (pl.read_parquet(outs[k] / f"{name}.parquet") for k in ("helpers", "alone"))
        assert a.equals(b), name
    figures = sorted(p.name for p in (outs["helpers"] / "figures").iterdir())
    assert figures == sorted(p.name for p in (outs["alone"] / "figures").iterdir()) and len(figures) == 6
    for name in figures:
        assert (outs["helpers"] / "figures" / name).read_bytes() == (outs["alone"] / "figures" / name).read_bytes(), (
            name
        )


@pytest.mark.parametrize(
    ("argv", "why"),
    [
        (
            ["run", "--resume", "--force"],
            "python -m pipeline run: error: argument --force: not allowed with argument --resume",
        ),
        (
            ["run", "--out", ""],
            "python -m pipeline run: error: argument --out: an empty path; name a file or directory",
        ),
        (["nope"], "python -m pipeline: error: argument COMMAND: invalid choice: 'nope'"),
        (["stage"], "python -m pipeline stage: error: the following arguments are required: STAGE, RUN_DIR"),
    ],
)
def test_a_usage_error_is_one_line_with_where_the_help_is(argv, why):
    done = cli(*argv)
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.count("\n") == 1 and done.stderr.startswith(why), done.stderr
    prog = why.split(": error:")[0]
    assert done.stderr.endswith(f"; see {prog} --help\n")
