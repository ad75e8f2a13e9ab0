"""Sweeps on a local Dask cluster: same logs as runs one by one, failures, re-invocation, aggregation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from pipeline.cli import main
from pipeline.config import load_config
from pipeline.runner import run
from pipeline.sweep import SWEEP_FILE, parse_grid, read_sweep, run_state

DESIGNS = ("poilc", "ptype")
SMALL = ["--set", "trials=3", "--set", f"designs=[{','.join(DESIGNS)}]", "--no-progress"]


def sweep(out: Path, *args: str) -> int:
    return main(["sweep", "--out", str(out), "--workers", "2", *SMALL, *args])


def mtimes(run_dir: Path) -> dict[str, int]:
    return {p.name: p.stat().st_mtime_ns for p in sorted(run_dir.iterdir()) if p.is_file()}


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "seeds"
    assert sweep(out, "--seeds", "3") == 0
    return out


def test_a_sweep_gives_the_logs_of_its_runs_one_by_one(swept, tmp_path):
    record = read_sweep(swept)
    assert sorted(record["runs"]) == ["seed-0000", "seed-0001", "seed-0002"]
    for i in range(3):
        name = f"seed-{i:04d}"
        assert record["runs"][name]["status"] == "complete"
        manifest = json.loads((swept / name / "manifest.json").read_text())
        assert manifest["seeds"]["root"] == 0 and manifest["seeds"]["spawn_key"] == [i]
        alone = tmp_path / name
        config, source = load_config(None, ["trials=3", f"designs=[{','.join(DESIGNS)}]", f"out={alone}", f"spawn_key=[{i}]"])
        run(config, source, show_progress=False)
        for d in DESIGNS:
            assert (swept / name / f"{d}.mcap").read_bytes() == (alone / f"{d}.mcap").read_bytes(), (name, d)
    # the seeds are different streams: the initial inputs differ between runs
    u0 = [pl.read_parquet(swept / f"seed-{i:04d}" / "samples.parquet").filter(pl.col("trial") == 0)["u"].to_numpy()
          for i in range(3)]
    assert not np.array_equal(u0[0], u0[1]) and not np.array_equal(u0[1], u0[2])


def test_aggregated_statistics_match_numpy_over_the_run_tables(swept):
    stats = pl.read_parquet(swept / "sweep_metrics.parquet")
    runs = [pl.read_parquet(swept / f"seed-{i:04d}" / "metrics.parquet") for i in range(3)]
    for d in DESIGNS:
        for t in range(3):
            row = stats.filter((pl.col("design") == d) & (pl.col("trial") == t)).row(0, named=True)
            assert row["runs"] == 3
            for metric in ("rmse", "modelling_error"):
                values = [r.filter((pl.col("design") == d) & (pl.col("trial") == t))[metric][0] for r in runs]
                if d == "ptype" and metric == "modelling_error":
                    assert all(v is None for v in values) and row[f"{metric}_median"] is None and row[f"{metric}_n"] == 0
                    continue
                v = np.array(values, dtype=float)
                assert row[f"{metric}_median"] == pytest.approx(np.median(v), rel=1e-12)
                assert row[f"{metric}_q25"] == pytest.approx(np.quantile(v, 0.25), rel=1e-12)
                assert row[f"{metric}_q75"] == pytest.approx(np.quantile(v, 0.75), rel=1e-12)
                assert row[f"{metric}_min"] == v.min() and row[f"{metric}_max"] == v.max()
    shares = pl.read_parquet(swept / "sweep_bounds.parquet")
    bounds = [pl.read_parquet(swept / f"seed-{i:04d}" / "bounds.parquet") for i in range(3)]
    for row in shares.iter_rows(named=True):
        holds = [b.filter((pl.col("design") == row["design"]) & (pl.col("check") == row["check"]))["holds"][0] for b in bounds]
        decided = [h for h in holds if h is not None]
        assert row["held"] == sum(decided) and row["failed"] == len(decided) - sum(decided)
        assert row["undetermined"] == holds.count(None)
        assert row["share_held"] == (pytest.approx(np.mean(decided)) if decided else None)
    remark1 = shares.filter((pl.col("design") == "poilc") & pl.col("check").str.starts_with("Remark 1"))
    assert remark1["share_held"][0] == 0.0  # it fails on the case study, whatever the seed


def test_sweep_figures_and_commands_on_a_sweep_directory(swept, tmp_path, capsys):
    for name in ("fig6_rmse_sweep.png", "fig5_modelling_error_sweep.png"):
        assert (swept / "figures" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["figures", str(swept), "--out", str(tmp_path / "f")]) == 0
    assert sorted(p.name for p in (tmp_path / "f").iterdir()) == ["fig5_modelling_error_sweep.png", "fig6_rmse_sweep.png"]
    assert main(["analyse", str(swept)]) == 0
    out = capsys.readouterr().out
    assert "runs: 3 complete" in out and "poilc (3 runs)" in out
    assert main(["check", str(swept), "-q"]) == 0
    assert main(["view", str(swept)]) == 2
    assert "is a sweep directory" in capsys.readouterr().err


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
    assert record["runs"]["seed-0001"]["status"] == "failed" and "not a run directory" in record["runs"]["seed-0001"]["error"]
    assert [record["runs"][f"seed-000{i}"]["status"] for i in (0, 2)] == ["complete", "complete"]
    assert main(["check", str(out), "-q"]) == 1
    before = {i: mtimes(out / f"seed-000{i}") for i in (0, 2)}
    (out / "seed-0001" / "notes.txt").unlink()
    assert sweep(out, "--seeds", "3", "--no-figures") == 0
    assert "3 runs: 2 already complete, 1 run " in capsys.readouterr().out
    assert {i: mtimes(out / f"seed-000{i}") for i in (0, 2)} == before  # untouched
    assert all(e["status"] == "complete" for e in read_sweep(out)["runs"].values())
    assert pl.read_parquet(out / "sweep_metrics.parquet")["runs"].unique().to_list() == [3]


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


def test_a_run_directory_with_another_run_is_not_taken_for_the_sweeps(tmp_path, capsys):
    out = tmp_path / "sweep"
    assert sweep(out, "--seeds", "1", "--no-figures") == 0
    mine = out / "seed-0000"
    assert main(["run", "--out", str(mine), "--force", "--no-figures", "--no-view", "--set", "trials=2",
                 "--set", "designs=[ptype]", "--no-progress"]) == 0  # someone puts another run there
    logs = (mine / "ptype.mcap").read_bytes()
    capsys.readouterr()
    assert sweep(out, "--seeds", "1", "--no-figures") == 1
    assert "holds a run with other parameters (designs, spawn_key, trials)" in capsys.readouterr().err
    assert (mine / "ptype.mcap").read_bytes() == logs  # left alone


def test_a_grid_runs_each_point_on_the_same_seeds_and_records_diverged_runs(tmp_path, capsys):
    out = tmp_path / "grid"
    code = main(["sweep", "--out", str(out), "--workers", "2", "--seeds", "2", "--no-progress", "--no-figures",
                 "--set", "trials=3", "--set", "designs=[ptype]", "--grid", "ptype.alpha=0.02,8"])
    assert code == 1
    assert "state exceeds the bound" in capsys.readouterr().err
    record = read_sweep(out)
    assert {n: e["status"] for n, e in record["runs"].items()} == {
        "ptype.alpha=0.02/seed-0000": "complete", "ptype.alpha=0.02/seed-0001": "complete",
        "ptype.alpha=8/seed-0000": "failed", "ptype.alpha=8/seed-0001": "failed"}
    a = pl.read_parquet(out / "ptype.alpha=0.02" / "seed-0001" / "samples.parquet").filter(pl.col("trial") == 0)
    b = pl.read_parquet(out / "ptype.alpha=8" / "seed-0001" / "samples.parquet").filter(pl.col("trial") == 0) \
        if (out / "ptype.alpha=8" / "seed-0001" / "samples.parquet").exists() else None
    manifest = json.loads((out / "ptype.alpha=8" / "seed-0001" / "manifest.json").read_text())
    assert manifest["params"]["ptype"]["alpha"] == 8 and manifest["seeds"]["spawn_key"] == [1]
    assert b is None or np.array_equal(a["u"].to_numpy(), b["u"].to_numpy())
    stats = pl.read_parquet(out / "sweep_metrics.parquet")
    assert stats["point"].unique().to_list() == ["ptype.alpha=0.02"]  # failed runs are left out
    runs = pl.read_parquet(out / "sweep_runs.parquet")
    assert sorted(runs["status"].to_list()) == ["complete", "complete", "failed", "failed"]


def test_bad_sweeps_are_refused_before_anything_runs(tmp_path, capsys):
    out = tmp_path / "bad"
    assert sweep(out, "--seeds", "1", "--grid", "ptype.alpha=0.1,-") == 2
    assert "grid point ptype.alpha=-" in capsys.readouterr().err
    assert sweep(out, "--seeds", "1", "--grid", "poilc.gama=0.9") == 2
    assert "poilc.gama" in capsys.readouterr().err
    assert sweep(out, "--seeds", "0") == 2
    assert not out.exists()
    with pytest.raises(Exception, match="set by the sweep"):
        parse_grid(["spawn_key=[1],[2]"])
    assert parse_grid(["designs=[poilc],[ptype]", "poilc.gamma=0.9,0.99"]) == {
        "designs": [["poilc"], ["ptype"]], "poilc.gamma": [0.9, 0.99]}
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "x").write_text("")
    assert sweep(tmp_path / "other", "--seeds", "1") == 2
    assert "not a sweep directory" in capsys.readouterr().err


def test_a_sweep_of_other_parameters_is_refused(swept, capsys):
    before = (swept / SWEEP_FILE).read_bytes()
    assert main(["sweep", "--out", str(swept), "--seeds", "3", "--set", "trials=4", "--set",
                 f"designs=[{','.join(DESIGNS)}]", "--no-progress"]) == 2
    assert "holds a sweep with other parameters (trials)" in capsys.readouterr().err
    assert (swept / SWEEP_FILE).read_bytes() == before


def test_a_sweep_on_an_existing_cluster_and_a_scheduler_that_is_not_there(tmp_path, capsys):
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        out = tmp_path / "remote"
        assert main(["sweep", "--out", str(out), "--seeds", "1", "--scheduler", cluster.scheduler_address,
                     "--no-figures", *SMALL]) == 0
        assert read_sweep(out)["scheduler"] == cluster.scheduler_address
        assert run_state(out / "seed-0000") == "complete"
    assert main(["sweep", "--out", str(tmp_path / "nowhere"), "--seeds", "1", "--scheduler", "tcp://127.0.0.1:9",
                 *SMALL]) == 2
    assert "cannot connect to a Dask scheduler" in capsys.readouterr().err
    assert not (tmp_path / "nowhere").exists()
