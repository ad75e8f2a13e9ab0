"""Sweeps on a local Dask cluster: same logs as runs one by one, failures, re-invocation, aggregation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from pipeline.analysis.sweep_stats import metric_statistics
from pipeline.cli import main
from pipeline.config import load_config
from pipeline.execution.sweep import parse_grid
from pipeline.execution.trials import run
from pipeline.store.sweeps import SWEEP_FILE, read_sweep, run_state
from tests.helpers import ROOT, cli_env

DESIGNS = ("poilc", "ptype")
SMALL = ["--set", "trials=3", "--set", f"designs=[{','.join(DESIGNS)}]", "--no-progress"]


def sweep(out: Path, *args: str) -> int:
    return main(["sweep", "--out", str(out), "--workers", "2", *SMALL, *args])


def mtimes(run_dir: Path) -> dict[str, int]:
    return {p.name: p.stat().st_mtime_ns for p in sorted(run_dir.iterdir()) if p.is_file()}


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "seeds"
    assert sweep(out, "--seeds", "4") == 0  # 4: the quartiles fall between runs (interpolation shows)
    return out


@pytest.mark.slow
def test_a_sweep_gives_the_logs_of_its_runs_one_by_one(swept, tmp_path):
    record = read_sweep(swept)
    assert sorted(record["runs"]) == ["seed-0000", "seed-0001", "seed-0002", "seed-0003"]
    for i in range(3):
        name = f"seed-{i:04d}"
        assert record["runs"][name]["status"] == "complete"
        manifest = json.loads((swept / name / "manifest.json").read_text())
        assert manifest["seeds"]["root"] == 0 and manifest["seeds"]["spawn_key"] == [i]
        alone = tmp_path / name
        config, source = load_config(
            None, ["trials=3", f"designs=[{','.join(DESIGNS)}]", f"out={alone}", f"spawn_key=[{i}]"]
        )
        run(config, source, show_progress=False)
        for d in DESIGNS:
            assert (swept / name / f"{d}.mcap").read_bytes() == (alone / f"{d}.mcap").read_bytes(), (name, d)
    # the seeds are different streams: the initial inputs differ between runs
    u0 = [
        pl.read_parquet(swept / f"seed-{i:04d}" / "samples.parquet").filter(pl.col("trial") == 0)["u"].to_numpy()
        for i in range(3)
    ]
    assert not np.array_equal(u0[0], u0[1]) and not np.array_equal(u0[1], u0[2])


@pytest.mark.slow
def test_aggregated_statistics_match_numpy_over_the_run_tables(swept):
    stats = pl.read_parquet(swept / "sweep_metrics.parquet")
    runs = [pl.read_parquet(swept / f"seed-{i:04d}" / "metrics.parquet") for i in range(4)]
    for d in DESIGNS:
        for t in range(3):
            row = stats.filter((pl.col("design") == d) & (pl.col("trial") == t)).row(0, named=True)
            assert row["runs"] == 4
            for metric in ("rmse", "modelling_error", "modelling_error_ahead"):
                values = [r.filter((pl.col("design") == d) & (pl.col("trial") == t))[metric][0] for r in runs]
                if metric != "rmse" and (d == "ptype" or (metric == "modelling_error_ahead" and t == 0)):
                    assert (
                        all(v is None for v in values) and row[f"{metric}_median"] is None and row[f"{metric}_n"] == 0
                    )
                    continue
                v = np.array(values, dtype=float)
                assert row[f"{metric}_median"] == pytest.approx(np.median(v), rel=1e-12)
                assert row[f"{metric}_q25"] == pytest.approx(np.quantile(v, 0.25), rel=1e-12)
                assert row[f"{metric}_q75"] == pytest.approx(np.quantile(v, 0.75), rel=1e-12)
                assert row[f"{metric}_min"] == v.min() and row[f"{metric}_max"] == v.max()
    shares = pl.read_parquet(swept / "sweep_bounds.parquet")
    bounds = [pl.read_parquet(swept / f"seed-{i:04d}" / "bounds.parquet") for i in range(4)]
    for row in shares.iter_rows(named=True):
        holds = [
            b.filter((pl.col("design") == row["design"]) & (pl.col("check") == row["check"]))["holds"][0]
            for b in bounds
        ]
        decided = [h for h in holds if h is not None]
        assert row["held"] == sum(decided) and row["failed"] == len(decided) - sum(decided)
        assert row["undetermined"] == holds.count(None)
        assert row["share_held"] == (pytest.approx(np.mean(decided)) if decided else None)
    remark1 = shares.filter((pl.col("design") == "poilc") & pl.col("check").str.starts_with("Remark 1"))
    assert remark1["share_held"][0] == 0.0  # it fails on the case study, whatever the seed


@pytest.mark.slow
def test_sweep_figures_and_commands_on_a_sweep_directory(swept, tmp_path, capsys):
    for name in ("fig6_rmse_sweep.png", "fig5_modelling_error_sweep.png"):
        assert (swept / "figures" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["figures", str(swept), "--out", str(tmp_path / "f")]) == 0
    assert sorted(p.name for p in (tmp_path / "f").iterdir()) == [
        "fig5_modelling_error_sweep.png",
        "fig6_rmse_sweep.png",
    ]
    assert main(["analyse", str(swept)]) == 0
    out = capsys.readouterr().out
    assert "runs: 4 complete" in out and "poilc (4 runs)" in out
    assert main(["check", str(swept), "-q"]) == 0
    assert main(["view", str(swept)]) == 2
    assert "is a sweep directory" in capsys.readouterr().err


@pytest.mark.slow
def test_a_failed_run_does_not_stop_the_others_and_a_second_sweep_completes_only_it(tmp_path, capsys):
    out = tmp_path / "sweep"
    assert sweep(out, "--seeds", "1", "--no-figures") == 0
    (out / "seed-0001").mkdir(parents=True)
    (out / "seed-0001" / "notes.txt").write_text("not a run")  # the run cannot use its directory
    capsys.readouterr()
    assert sweep(out, "--seeds", "3", "--no-figures") == 1
    err = capsys.readouterr().err
    assert "failed: seed-0001" in err and "not a run directory" in err
    record = read_sweep(out)
    assert (
        record["runs"]["seed-0001"]["status"] == "failed"
        and "not a run directory" in record["runs"]["seed-0001"]["error"]
    )
    assert [record["runs"][f"seed-000{i}"]["status"] for i in (0, 2)] == ["complete", "complete"]
    assert main(["check", str(out), "-q"]) == 1
    before = {i: mtimes(out / f"seed-000{i}") for i in (0, 2)}
    (out / "seed-0001" / "notes.txt").unlink()
    assert sweep(out, "--seeds", "3", "--no-figures") == 0
    assert "3 runs: 2 already complete, 1 run " in capsys.readouterr().out
    assert {i: mtimes(out / f"seed-000{i}") for i in (0, 2)} == before  # untouched
    assert all(e["status"] == "complete" for e in read_sweep(out)["runs"].values())
    assert pl.read_parquet(out / "sweep_metrics.parquet")["runs"].unique().to_list() == [3]


@pytest.mark.slow
def test_an_interrupted_run_is_resumed_and_more_seeds_add_runs(tmp_path, capsys):
    out = tmp_path / "sweep"
    assert sweep(out, "--seeds", "1", "--no-figures") == 0
    manifest_path = out / "seed-0000" / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    logs = {d: (out / "seed-0000" / f"{d}.mcap").read_bytes() for d in DESIGNS}
    manifest["status"] = "running"  # as a killed run leaves it
    manifest_path.write_text(json.dumps(manifest))
    assert run_state(out / "seed-0000") == "incomplete"
    capsys.readouterr()
    assert sweep(out, "--seeds", "2", "--no-figures") == 0
    assert "2 runs: 0 already complete, 2 run" in capsys.readouterr().out
    record = read_sweep(out)
    assert record["runs"]["seed-0000"]["was"] == "incomplete" and record["runs"]["seed-0001"]["was"] == "missing"
    assert {d: (out / "seed-0000" / f"{d}.mcap").read_bytes() for d in DESIGNS} == logs
    assert run_state(out / "seed-0000") == "complete"


@pytest.mark.slow
def test_a_run_directory_with_another_run_is_not_taken_for_the_sweeps(tmp_path, capsys):
    out = tmp_path / "sweep"
    assert sweep(out, "--seeds", "1", "--no-figures") == 0
    mine = out / "seed-0000"
    assert (
        main(
            [
                "run",
                "--out",
                str(mine),
                "--force",
                "--no-figures",
                "--no-view",
                "--set",
                "trials=2",
                "--set",
                "designs=[ptype]",
                "--no-progress",
            ]
        )
        == 0
    )  # someone puts another run there
    logs = (mine / "ptype.mcap").read_bytes()
    capsys.readouterr()
    assert sweep(out, "--seeds", "1", "--no-figures") == 1
    assert "holds a run with other parameters (designs, spawn_key, trials)" in capsys.readouterr().err
    assert (mine / "ptype.mcap").read_bytes() == logs  # left alone
    assert (
        not (out / "sweep_metrics.parquet").exists()
        or pl.read_parquet(out / "sweep_metrics.parquet").filter(pl.col("runs") > 0).height == 0
    )  # and not counted


@pytest.mark.slow
def test_a_grid_runs_each_point_on_the_same_seeds_and_counts_the_designs_that_completed(tmp_path, capsys):
    out = tmp_path / "grid"
    code = main(
        [
            "sweep",
            "--out",
            str(out),
            "--workers",
            "2",
            "--seeds",
            "2",
            "--no-progress",
            "--no-figures",
            "--set",
            "trials=3",
            "--set",
            "designs=[poilc,ptype]",
            "--grid",
            "ptype.alpha=0.02,8",
        ]
    )
    assert code == 1  # P-type diverges with alpha = 8
    assert "ptype: design 'ptype': trial 1: state exceeds the bound" in capsys.readouterr().err
    record = read_sweep(out)
    assert {n: (e["status"], e["designs_complete"]) for n, e in record["runs"].items()} == {
        "ptype.alpha=0.02/seed-0000": ("complete", ["poilc", "ptype"]),
        "ptype.alpha=0.02/seed-0001": ("complete", ["poilc", "ptype"]),
        "ptype.alpha=8/seed-0000": ("failed", ["poilc"]),
        "ptype.alpha=8/seed-0001": ("failed", ["poilc"]),
    }
    for i in range(2):  # common random numbers: the same u_0 at every grid point
        u0 = [
            pl.read_parquet(out / point / f"seed-000{i}" / "samples.parquet")
            .filter(pl.col("trial") == 0)["u"]
            .to_numpy()
            for point in ("ptype.alpha=0.02", "ptype.alpha=8")
        ]
        assert np.array_equal(u0[0], u0[1])
    manifest = json.loads((out / "ptype.alpha=8" / "seed-0001" / "manifest.json").read_text())
    assert manifest["params"]["ptype"]["alpha"] == 8 and manifest["seeds"]["spawn_key"] == [1]
    stats = pl.read_parquet(out / "sweep_metrics.parquet")
    counted = stats.group_by("point", "design").agg(pl.col("runs").max()).sort("point", "design").rows()
    assert counted == [
        ("ptype.alpha=0.02", "poilc", 2),
        ("ptype.alpha=0.02", "ptype", 2),
        ("ptype.alpha=8", "poilc", 2),
    ]
    poilc = stats.filter(pl.col("design") == "poilc").sort("trial")
    a, b = (poilc.filter(pl.col("point") == p)["rmse_median"].to_numpy() for p in ("ptype.alpha=0.02", "ptype.alpha=8"))
    assert np.array_equal(a, b)  # POILC does not depend on P-type's gain: same seeds, same numbers
    runs = pl.read_parquet(out / "sweep_runs.parquet")
    assert sorted(runs["status"].to_list()) == ["complete", "complete", "failed", "failed"]


@pytest.mark.slow
def test_list_valued_grid_points_make_plain_directory_names(tmp_path):
    out = tmp_path / "designs"
    assert (
        main(
            [
                "sweep",
                "--out",
                str(out),
                "--workers",
                "2",
                "--seeds",
                "1",
                "--no-progress",
                "--set",
                "trials=2",
                "--grid",
                "designs=[poilc],[ptype]",
            ]
        )
        == 0
    )
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == ["designs=(poilc)", "designs=(ptype)", "figures"]
    stats = pl.read_parquet(out / "sweep_metrics.parquet")
    assert stats.select("point", "design").unique().sort("point").rows() == [
        ("designs=(poilc)", "poilc"),
        ("designs=(ptype)", "ptype"),
    ]
    assert main(["check", str(out), "-q"]) == 0


@pytest.mark.slow
def test_fewer_seeds_than_before_leave_the_extra_runs_out(tmp_path, capsys):
    out = tmp_path / "sweep"
    assert sweep(out, "--seeds", "3", "--no-figures") == 0
    assert sweep(out, "--seeds", "2", "--no-figures") == 0
    record = read_sweep(out)
    assert sorted(record["runs"]) == ["seed-0000", "seed-0001"] and sorted(record["outside_plan"]) == ["seed-0002"]
    assert pl.read_parquet(out / "sweep_metrics.parquet")["runs"].unique().to_list() == [2]
    assert pl.read_parquet(out / "sweep_runs.parquet").height == 2
    assert (out / "seed-0002" / "manifest.json").is_file()  # left on disk
    assert sweep(out, "--seeds", "3", "--no-figures") == 0
    assert "3 runs: 3 already complete, 0 run" in capsys.readouterr().out
    assert (
        sorted(read_sweep(out)["runs"]) == ["seed-0000", "seed-0001", "seed-0002"]
        and not read_sweep(out)["outside_plan"]
    )


@pytest.mark.slow
def test_a_changed_input_file_makes_the_runs_that_read_it_run_again(tmp_path, capsys):
    u0 = tmp_path / "u0.npy"
    np.save(u0, np.linspace(-0.3, 0.3, 50))
    out = tmp_path / "sweep"
    assert sweep(out, "--seeds", "1", "--no-figures", "--set", f"initial_input.file={u0}") == 0
    first = (out / "seed-0000" / "poilc.mcap").read_bytes()
    np.save(u0, np.linspace(-0.2, 0.2, 50))
    capsys.readouterr()
    assert sweep(out, "--seeds", "1", "--no-figures", "--set", f"initial_input.file={u0}") == 0
    assert "1 runs: 0 already complete, 1 run" in capsys.readouterr().out
    assert read_sweep(out)["runs"]["seed-0000"]["was"] == "stale"
    assert (out / "seed-0000" / "poilc.mcap").read_bytes() != first


def test_bad_sweeps_are_refused_before_anything_runs(tmp_path, capsys):
    out = tmp_path / "bad"
    assert sweep(out, "--seeds", "1", "--grid", "ptype.alpha=0.1,-") == 2
    assert "grid point ptype.alpha=-" in capsys.readouterr().err
    assert sweep(out, "--seeds", "1", "--grid", "poilc.gama=0.9") == 2
    assert "poilc.gama" in capsys.readouterr().err
    assert sweep(out, "--seeds", "0") == 2
    assert sweep(out, "--seeds", "2", "--set", f"initial_input.file={tmp_path / 'missing.npy'}") == 2
    assert "initial_input.file" in capsys.readouterr().err
    assert sweep(out, "--seeds", "1", "--grid", "spawn_key=[1],[2]") == 2
    assert "set by the sweep" in capsys.readouterr().err
    for address in ("foo", "tcp://127.0.0.1:notaport"):
        assert sweep(out, "--seeds", "1", "--scheduler", address) == 2
        err = capsys.readouterr().err
        assert "cannot connect to a Dask scheduler" in err and "Traceback" not in err
    assert not out.exists()
    assert parse_grid(["designs=[poilc],[ptype]", "poilc.gamma=0.9,0.99"]) == {
        "designs": [["poilc"], ["ptype"]],
        "poilc.gamma": [0.9, 0.99],
    }
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "x").write_text("")
    assert sweep(tmp_path / "other", "--seeds", "1") == 2
    assert "not a sweep directory" in capsys.readouterr().err


@pytest.mark.slow
def test_a_sweep_of_other_parameters_is_refused(swept, capsys):
    before = (swept / SWEEP_FILE).read_bytes()
    assert (
        main(
            [
                "sweep",
                "--out",
                str(swept),
                "--seeds",
                "4",
                "--set",
                "trials=4",
                "--set",
                f"designs=[{','.join(DESIGNS)}]",
                "--no-progress",
            ]
        )
        == 2
    )
    assert "holds a sweep with other parameters (trials)" in capsys.readouterr().err
    assert (swept / SWEEP_FILE).read_bytes() == before


@pytest.mark.slow
def test_a_sweep_on_an_existing_cluster_and_a_scheduler_that_is_not_there(tmp_path, capsys):
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        out = tmp_path / "remote"
        assert (
            main(
                [
                    "sweep",
                    "--out",
                    str(out),
                    "--seeds",
                    "1",
                    "--scheduler",
                    cluster.scheduler_address,
                    "--no-figures",
                    *SMALL,
                ]
            )
            == 0
        )
        assert read_sweep(out)["scheduler"] == cluster.scheduler_address
        assert run_state(out / "seed-0000") == "complete"
    assert (
        main(["sweep", "--out", str(tmp_path / "nowhere"), "--seeds", "1", "--scheduler", "tcp://127.0.0.1:9", *SMALL])
        == 2
    )
    assert "cannot connect to a Dask scheduler" in capsys.readouterr().err
    assert not (tmp_path / "nowhere").exists()


def test_statistics_treat_nan_as_missing_as_numpy_nanfunctions_do():
    values = [1.0, 2.0, float("nan"), 4.0, None, 7.5]
    frame = pl.DataFrame(
        {
            "point": [""] * 6,
            "seed_index": list(range(6)),
            "run": [f"r{i}" for i in range(6)],
            "design": ["poilc"] * 6,
            "trial": [0] * 6,
            "rmse": values,
            "rmse_measured": values,
            "modelling_error": [None] * 6,
            "modelling_error_ahead": [float("nan")] * 6,
        },
        schema_overrides={"rmse": pl.Float64, "modelling_error": pl.Float64},
    )
    row = metric_statistics(frame).row(0, named=True)
    v = np.array([np.nan if x is None else x for x in values])
    assert row["runs"] == 6 and row["rmse_n"] == 4
    assert row["rmse_median"] == np.nanmedian(v)
    assert row["rmse_q25"] == pytest.approx(np.nanquantile(v, 0.25)) and row["rmse_q75"] == pytest.approx(
        np.nanquantile(v, 0.75)
    )
    assert (row["rmse_min"], row["rmse_max"]) == (np.nanmin(v), np.nanmax(v))
    assert row["modelling_error_median"] is None and row["modelling_error_ahead_n"] == 0


@pytest.mark.slow
@pytest.mark.skipif(
    __import__("pipeline.resources").resources.cores() < 2, reason="one core: every BLAS runs on one thread anyway"
)
def test_a_large_sweep_on_a_cluster_computes_as_run_and_replays(tmp_path):
    """A cluster's worker has its own environment (a Dask nanny sets ``OPENBLAS_NUM_THREADS=1``, and no
    variable of the submitting command reaches a remote worker): the sweep hands each run the
    command's BLAS policy, so a large run (every core from ``N * max(l, m) = 500``) computes as
    ``run`` and ``replay`` do; before, its digest-only gains could not be restored bit for bit.  The
    cluster is started here, its worker in a process of its own as a remote one (the variables its
    nanny sets here are put back by ``tests/conftest.py``); the sweep and the replay are commands, as
    a user runs them."""
    import subprocess
    import sys

    from dask.distributed import LocalCluster

    from pipeline.resources import BLAS_THREAD_VARIABLES

    env = cli_env(unset=BLAS_THREAD_VARIABLES)
    command = [sys.executable, "-m", "pipeline"]
    out = tmp_path / "large"
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        done = subprocess.run(
            [
                *command,
                "sweep",
                "--out",
                str(out),
                "--seeds",
                "1",
                "--scheduler",
                cluster.scheduler_address,
                "--no-figures",
                "--params",
                str(ROOT / "benchmarks" / "long_trial.yaml"),
                "--set",
                "N=600",
                "--set",
                "trials=2",
                "--no-progress",
            ],
            env=env,
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=600,
        )
        assert done.returncode == 0, done.stdout + done.stderr
    done = subprocess.run(
        [*command, "replay", str(out / "seed-0000")], env=env, capture_output=True, text=True, cwd=ROOT, timeout=600
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "all 6 stage outputs identical bit for bit" in done.stdout


@pytest.mark.slow
def test_a_local_sweep_leaves_the_environment_as_it_was(tmp_path, monkeypatch):
    """Dask's nannies set ``OPENBLAS_NUM_THREADS=1`` (and ``OMP_``, ``MKL_``) in the process that starts a
    local cluster, for good; the sweep puts them back, so that a program of the user's that called it
    still computes with the BLAS policy afterwards (:func:`pipeline.resources.blas_policy_applies`)."""
    import os

    from pipeline.resources import BLAS_AUTO_ENV, BLAS_THREAD_VARIABLES, blas_policy_applies

    for variable in (*BLAS_THREAD_VARIABLES, BLAS_AUTO_ENV):
        monkeypatch.delenv(variable, raising=False)
    assert blas_policy_applies()
    assert main(["sweep", "--out", str(tmp_path / "s"), "--seeds", "1", "--workers", "1", "--no-figures", *SMALL]) == 0
    assert not any(v in os.environ for v in BLAS_THREAD_VARIABLES), {
        v: os.environ.get(v) for v in BLAS_THREAD_VARIABLES
    }
    assert blas_policy_applies()
