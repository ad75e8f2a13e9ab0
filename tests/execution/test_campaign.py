"""Campaigns on a machine the pipeline does not simulate (``plant.name: external``, ``record``).

The machine is stood in for by the case-study plant run here (``measure``) or, end to end, by the
rig emulator process (``examples/rig_emulator.py``, tests/execution/test_rig.py).  Oracles: a noise-free
campaign with the state measured carries exactly the numbers of the simulated run of the same
seed (its decoded artifacts equal bit for bit); every bad input is refused with exit 2 and a line
naming the file and what is wrong, and no file of the campaign changes (SHA-256 of each before
and after); a record killed at any point and recorded again leaves the log byte for byte the
uninterrupted campaign's.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline.campaign import Campaign
from pipeline.errors import MeasurementError, RunDirError, UserError
from pipeline.measurement.csv import read_csv
from pipeline.measurement.data import TrialShape
from pipeline.store.log import read_log
from tests.helpers import CASE, ROOT, cli, cli_env, digests, kill_at, measure, run_cli, sets


def run_campaign(out: Path, measured: Path, trials: int, overrides=CASE, **measure_kw) -> Campaign:
    campaign = Campaign.start(out, overrides=[*overrides[:-1], f"trials={trials}"] if overrides is CASE else overrides)
    measured.mkdir(exist_ok=True)
    while not campaign.complete:
        nxt = campaign.next_input()
        campaign.record(measure(nxt.u, measured / f"trial_{nxt.trial:04d}.csv", **measure_kw))
    return campaign


@pytest.fixture(scope="module")
def simulated(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sim") / "run"
    r = cli("run", "--out", out, "--set", "designs=[poilc]", "--set", "trials=6", "--log-only", "--no-progress")
    assert r.returncode == 0, r.stderr
    return out


@pytest.mark.slow
def test_start_writes_the_first_input_and_says_what_to_do(tmp_path, simulated):
    out = tmp_path / "rig"
    r = cli("run", "--out", out, "--set", "plant.name=external", *[a for kv in CASE for a in ("--set", kv)])
    assert r.returncode == 0, r.stderr
    assert f"{out}/inputs/poilc/u_0000.csv" in r.stdout and "python -m pipeline record" in r.stdout
    lines = (out / "inputs/poilc/u_0000.csv").read_text().splitlines()
    assert lines[0] == "t,u" and len(lines) == 51
    assert [int(line.split(",")[0]) for line in lines[1:]] == list(range(50))
    u_csv = np.array([[float(line.split(",")[1])] for line in lines[1:]])
    u_npy = np.load(out / "inputs/poilc/u_0000.npy")
    u_sim = read_log(simulated / "poilc.mcap").trials[0].trial.u
    assert np.array_equal(u_csv, u_sim) and np.array_equal(u_npy, u_sim)  # the same stream, the same u_0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["designs"]["poilc"]["status"] == "waiting" and manifest["designs"]["poilc"]["trials_completed"] == 0
    assert read_log(out / "poilc.mcap").trials == []
    handed = manifest["designs"]["poilc"]["next_input"]  # the input handed to the machine, recorded
    assert handed == {
        "trial": 0,
        "csv_sha256": hashlib.sha256((out / "inputs/poilc/u_0000.csv").read_bytes()).hexdigest(),
        "npy_sha256": hashlib.sha256((out / "inputs/poilc/u_0000.npy").read_bytes()).hexdigest(),
    }
    # a campaign directory is a run directory of ours: check passes, analyse gives empty tables
    assert cli("check", out).returncode == 0
    assert cli("analyse", out).returncode == 0
    # an input file changed after it was handed out is reported, and written again by the next record
    (out / "inputs/poilc/u_0000.csv").write_text("t,u\n")
    r = cli("check", out)
    assert "not the file handed to the machine" in r.stdout, r.stdout


@pytest.mark.slow
def test_a_csv_campaign_carries_the_numbers_of_the_simulated_run(tmp_path, simulated):
    campaign = run_campaign(tmp_path / "rig", tmp_path / "measured", trials=6)
    assert campaign.complete and campaign.next_input() is None
    sim, rig = read_log(simulated / "poilc.mcap"), read_log(tmp_path / "rig/poilc.mcap")
    assert len(rig.trials) == 6
    for a, b in zip(sim.trials, rig.trials, strict=True):
        assert a.model == b.model and a.gain == b.gain and a.input == b.input
        for field in ("u", "x", "y0", "y", "r", "e"):
            assert np.array_equal(getattr(a.trial, field), getattr(b.trial, field)), field
        assert b.trial.jacobian_method == "unavailable" and b.measurement.file == f"trial_{b.trial.trial:04d}.csv"
        assert (
            b.measurement.sha256
            == hashlib.sha256((tmp_path / "measured" / b.measurement.file).read_bytes()).hexdigest()
        )
    assert cli("replay", tmp_path / "rig").returncode == 0


@pytest.mark.slow
def test_every_command_reads_a_campaign_and_the_plant_checks_are_not_available(tmp_path):
    import polars as pl

    out = tmp_path / "rig"
    run_campaign(out, tmp_path / "measured", trials=3)
    for command in (("analyse", out), ("figures", out), ("view", out), ("replay", out), ("check", out)):
        r = cli(*command)
        assert r.returncode == 0, (command, r.stdout, r.stderr)
    bounds = pl.read_parquet(out / "bounds.parquet")
    na = bounds.filter(pl.col("note").str.starts_with("not available"))
    assert {"Remark 2: ||I - J_k L_k|| < 1", "Theorem 4.2: sup ||e_k|| <= beta_e"} <= set(na["check"])
    assert na["holds"].is_null().all()
    model = bounds.filter(pl.col("check") == "model: ||I - G_k L_k|| < 1")
    assert model.height == 1 and model["holds"][0] is not None  # what needs only the model still runs
    metrics = pl.read_parquet(out / "metrics.parquet")
    assert metrics["contraction_plant"].is_null().all() and metrics["contraction_model"].is_not_null().all()


@pytest.mark.slow
def test_record_prints_the_rmse_and_the_next_step_then_says_complete(tmp_path):
    out = tmp_path / "rig"
    campaign = Campaign.start(out, overrides=[*CASE[:-1], "trials=2"])
    first = measure(campaign.next_input().u, tmp_path / "a.csv")
    r = cli("record", out, first, "--no-figures", "--no-view")
    assert r.returncode == 0, r.stderr
    assert "recorded trial 0" in r.stdout and "RMSE by trial (1 of 2): 0: 1.95" in r.stdout
    assert f"{out}/inputs/poilc/u_0001.csv" in r.stdout
    assert (out / "metrics.parquet").is_file() and not (out / "run.rrd").exists()
    second = measure(campaign.next_input().u, tmp_path / "b.csv")
    r = cli("record", out, second, "--log-only")
    assert r.returncode == 0 and "campaign complete: 2 of 2" in r.stdout
    assert not (out / "inputs/poilc/u_0002.csv").exists()
    r = cli("record", out, measure(np.zeros((50, 1)), tmp_path / "c.csv"))
    assert r.returncode == 2 and "is complete" in r.stderr


@pytest.mark.slow
def test_a_mimo_campaign_without_the_applied_input(tmp_path):
    over = ["plant.n=4", "plant.l=2", "plant.m=2", "designs=[poilc]", "trials=3", "poilc.lifting.basis=state"]
    campaign = run_campaign(tmp_path / "rig", tmp_path / "m", 3, overrides=over, plant="mimo_linear", applied=False)
    sim = tmp_path / "sim"
    r = cli(
        "run",
        "--out",
        sim,
        "--set",
        "plant.name=mimo_linear",
        *[a for kv in over[3:] for a in ("--set", kv)],
        "--log-only",
    )
    assert r.returncode == 0, r.stderr
    for a, b in zip(read_log(sim / "poilc.mcap").trials, read_log(campaign.path / "poilc.mcap").trials, strict=True):
        assert a.model == b.model and a.input == b.input
        assert not b.measurement.input_measured
    assert (campaign.path / "inputs/poilc/u_0001.csv").read_text().startswith("t,u1,u2\n0,")


# ------------------------------------------------------------------------------------ bad input


@pytest.fixture(scope="module")
def recorded_once(tmp_path_factory) -> Path:
    """A directory made once and never changed: ``rig``, a campaign with one trial recorded from
    ``done.csv``, and ``good.csv``, the next trial's correct measurement."""
    base = tmp_path_factory.mktemp("once")
    campaign = Campaign.start(base / "rig", overrides=CASE)
    campaign.record(measure(campaign.next_input().u, base / "done.csv"))
    measure(campaign.next_input().u, base / "good.csv")
    return base


@pytest.fixture
def one_trial(recorded_once, tmp_path) -> tuple[Path, Path]:
    """A copy of :func:`recorded_once` in this test's ``tmp_path``: the campaign and the next trial's
    correct measurement (``done.csv`` beside them)."""
    shutil.copytree(recorded_once, tmp_path, symlinks=True, dirs_exist_ok=True)
    return tmp_path / "rig", tmp_path / "good.csv"


def _rows(path: Path) -> list[list[str]]:
    return [line.split(",") for line in path.read_text().splitlines()]


def _write(path: Path, rows) -> Path:
    path.write_text("\n".join(",".join(r) for r in rows) + "\n")
    return path


def _set(rows: list[list[str]], i: int, j: int, value: str) -> list[list[str]]:
    rows[i][j] = value
    return rows


def _swap_t(rows: list[list[str]]) -> list[list[str]]:
    rows[4][0], rows[5][0] = rows[5][0], rows[4][0]
    return rows


#: a bad CSV made from the good one: its file name, the edit of its rows, the refusal's words
ROW_EDITS = {
    "too few samples": ("short.csv", lambda rows: rows[:-1], "50 samples; expected 51 rows"),
    "a column missing": ("nox.csv", lambda rows: [r[:3] + r[4:] for r in rows], "no column 'x2'"),
    "an unknown column": (
        "extra.csv",
        lambda rows: [r + (["w"] if i == 0 else ["1"]) for i, r in enumerate(rows)],
        "unknown column 'w'",
    ),
    "NaN": ("nan.csv", lambda rows: _set(rows, 7, 1, "nan"), "row 8, column 'y': 'nan' is not finite"),
    "inf": ("inf.csv", lambda rows: _set(rows, 3, 2, "-inf"), "'-inf' is not finite"),
    # a glitch: it ended the design, or taught the next input from it
    "y beyond plant.bound": (
        "big.csv",
        lambda rows: _set(rows, 7, 1, "2e6"),
        "y at sample 6 is 2000000.0, beyond plant.bound = 1e+06",
    ),
    "a finite x near overflow": (
        "huge.csv",
        lambda rows: _set(rows, 3, 2, "1e308"),
        "x1 at sample 2 is 1e+308, beyond plant.bound = 1e+06",
    ),
    "text": ("text.csv", lambda rows: _set(rows, 3, 2, "oops"), "'oops' is not a number"),
    "t out of order": ("t.csv", _swap_t, "expected the sample indices"),
    "another applied input": (
        "u.csv",
        lambda rows: _set(rows, 10, 4, repr(float(rows[10][4]) + 0.01)),
        "the applied input differs from the logged input of trial 1",
    ),
}


def _bad(kind: str, good: Path, tmp: Path) -> tuple[Path, str]:
    if kind in ROW_EDITS:
        name, edit, message = ROW_EDITS[kind]
        return _write(tmp / name, edit(_rows(good))), message
    if kind == "a trial out of order":
        return tmp / "done.csv", "already recorded as trial 0"
    if kind == "binary named .csv":
        (tmp / "bin.csv").write_bytes(bytes(range(256)) * 4)
        return tmp / "bin.csv", "not a CSV file"
    if kind == "CSV named .mcap":
        (tmp / "trial.mcap").write_bytes(good.read_bytes())
        return tmp / "trial.mcap", "trial.mcap"
    if kind == "another extension":
        (tmp / "trial.txt").write_bytes(good.read_bytes())
        return tmp / "trial.txt", "not a measured trial this package reads"
    if kind == "missing":
        return tmp / "nothing.csv", "file not found"
    raise AssertionError(kind)


BAD = [
    "too few samples",
    "a column missing",
    "an unknown column",
    "NaN",
    "inf",
    "y beyond plant.bound",
    "a finite x near overflow",
    "text",
    "t out of order",
    "another applied input",
    "a trial out of order",
    "binary named .csv",
    "CSV named .mcap",
    "another extension",
    "missing",
]


@pytest.mark.slow
@pytest.mark.parametrize("kind", BAD)
def test_bad_measured_files_are_refused_and_change_nothing(kind, one_trial, tmp_path):
    out, good = one_trial
    bad, message = _bad(kind, good, tmp_path)
    before = digests(out)
    r = cli("record", out, bad)
    assert r.returncode == 2, (r.stdout, r.stderr)
    line = r.stderr.strip()
    assert len(line.splitlines()) == 1 and "Traceback" not in r.stderr
    assert str(bad) in line and message in line, line
    assert digests(out) == before
    assert cli("record", out, good, "--log-only").returncode == 0  # and the campaign goes on


def test_an_input_of_another_trial_is_named(tmp_path):
    out = tmp_path / "rig"
    campaign = Campaign.start(out, overrides=CASE)
    u0 = campaign.next_input().u
    campaign.record(measure(u0, tmp_path / "a.csv"))
    # the rig played u_0000 again (a trial out of order), with another measurement (noise)
    rows = _rows(measure(u0, tmp_path / "b.csv"))
    rows[5][1] = repr(float(rows[5][1]) + 1e-3)
    before = digests(out)
    with pytest.raises(MeasurementError, match=r"the applied input is that of trial 0 \(u_0000\), not of trial 1"):
        campaign.record(_write(tmp_path / "b.csv", rows))
    assert digests(out) == before


@pytest.mark.slow
def test_record_refuses_what_is_not_a_campaign(tmp_path, simulated):
    good = measure(np.zeros((50, 1)), tmp_path / "m.csv")
    before = digests(simulated)
    r = cli("record", simulated, good)
    assert r.returncode == 2 and "not a campaign" in r.stderr and digests(simulated) == before
    r = cli("record", tmp_path / "nowhere", good)
    assert r.returncode == 2 and "campaign directory not found" in r.stderr
    with pytest.raises(RunDirError, match="not a campaign"):
        Campaign.open(simulated)


@pytest.mark.slow
def test_design_choice_and_the_other_commands_refusals(tmp_path):
    out = tmp_path / "rig"
    campaign = Campaign.start(out, overrides=[*CASE[:3], "designs=[poilc, ptype]", "trials=2"])
    good = measure(campaign.next_input("ptype").u, tmp_path / "m.csv")
    before = digests(out)
    r = cli("record", out, good)
    assert r.returncode == 2 and "name one with --design" in r.stderr
    r = cli("record", out, good, "--design", "ddoilc")
    assert r.returncode == 2 and "not a design of the campaign" in r.stderr
    assert digests(out) == before
    r = cli("record", out, good, "--design", "ptype", "--log-only")
    assert r.returncode == 0, r.stderr
    assert campaign.trials_completed("ptype") == 1 and campaign.trials_completed("poilc") == 0
    r = cli(
        "run", "--out", out, "--resume", "--set", "plant.name=external", *[a for kv in CASE[:3] for a in ("--set", kv)]
    )
    assert r.returncode == 2 and "continues with python -m pipeline record" in r.stderr
    with pytest.raises(UserError):
        from pipeline.config import load_config
        from pipeline.execution.trials import run

        run(load_config(None, ["plant.name=external", *CASE, f"out={tmp_path / 'x'}"])[0], "test")


@pytest.mark.slow
def test_the_declared_dimensions_are_checked(tmp_path):
    r = cli("run", "--out", tmp_path / "a", "--set", "plant.name=external", "--set", "plant.n=2")
    assert r.returncode == 2 and "set plant.l, plant.m" in r.stderr
    r = cli("run", "--out", tmp_path / "b", "--set", "plant.n=2")
    assert r.returncode == 2 and "declared only for plant.name: external" in r.stderr
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


# ------------------------------------------------------------------------------ crash safety

POINTS = [("rewrite", 1), ("write_record", 2), ("replaced", 1), ("input", 1), ("manifest", 1), ("tables", 1)]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory) -> tuple[Path, Path]:
    base = tmp_path_factory.mktemp("whole")
    campaign = run_campaign(base / "rig", base / "measured", trials=3)
    return campaign.path, base / "measured"


@pytest.mark.slow
@pytest.mark.parametrize("point,count", POINTS)
def test_a_record_killed_at_any_point_then_recorded_again(point, count, tmp_path, uninterrupted):
    whole, measured = uninterrupted
    out = tmp_path / "rig"
    campaign = Campaign.start(out, overrides=[*CASE[:-1], "trials=3"])
    campaign.record(measured / "trial_0000.csv")
    killed = kill_at(point, count, "record", out, measured / "trial_0001.csv", "--no-figures", "--no-view", timeout=300)
    assert killed.returncode == -9, (killed.stdout, killed.stderr)
    log = read_log(out / "poilc.mcap")
    assert len(log.trials) in (1, 2) and log.incomplete is None  # the trial is in, or it is not
    again = cli("record", out, measured / "trial_0001.csv", "--log-only")
    assert again.returncode == 0, again.stderr
    assert ("was recorded from this file by a record that was interrupted" in again.stdout) == (len(log.trials) == 2)
    assert json.loads((out / "manifest.json").read_text())["designs"]["poilc"]["trials_completed"] == 2
    assert cli("check", out, "-q").returncode == 0  # the campaign is whole again after each record
    assert cli("record", out, measured / "trial_0002.csv", "--log-only").returncode == 0
    assert (out / "poilc.mcap").read_bytes() == (whole / "poilc.mcap").read_bytes()
    assert json.loads((out / "manifest.json").read_text())["designs"]["poilc"]["status"] == "complete"
    r = cli("check", out)
    assert r.returncode == 0, r.stdout


@pytest.mark.slow
def test_record_with_no_viewer_at_the_address_records_nothing(one_trial):
    import socket

    out, good = one_trial
    with socket.socket() as s:  # a free port: nothing listens there
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    before = digests(out)
    r = run_cli("record", out, good, "--connect", f"rerun+http://127.0.0.1:{port}/proxy")
    assert r.returncode == 2 and "no rerun viewer listens there" in r.stderr, r.stderr
    assert digests(out) == before
    r = run_cli("view", out, "--connect", f"rerun+http://127.0.0.1:{port}/proxy")
    assert r.returncode == 2 and "no rerun viewer listens there" in r.stderr


@pytest.mark.slow
def test_a_sweep_of_a_campaign_is_refused_before_anything_is_written(tmp_path):
    r = cli(
        "sweep",
        "--seeds",
        2,
        "--out",
        tmp_path / "sweep",
        "--no-progress",
        "--set",
        "plant.name=external",
        *[a for kv in CASE[:3] for a in ("--set", kv)],
    )
    assert r.returncode == 2 and "a sweep cannot run it" in r.stderr, r.stderr
    assert not (tmp_path / "sweep").exists()


@pytest.mark.slow
def test_a_design_whose_stages_fail_on_a_measured_trial_ends_as_in_a_run(tmp_path):
    out = tmp_path / "rig"
    campaign = Campaign.start(out, overrides=[*CASE, "poilc.max_spectral_radius=0.01"])
    first = measure(campaign.next_input().u, tmp_path / "a.csv")
    r = cli("record", out, first, "--no-figures", "--no-view")
    assert r.returncode == 1 and "spectral radius" in r.stderr, (r.stdout, r.stderr)
    manifest = json.loads((out / "manifest.json").read_text())
    entry = manifest["designs"]["poilc"]
    assert entry["status"] == "failed" and "trial 0" in entry["error"] and entry["trials_completed"] == 0
    assert manifest["status"] == "failed" and campaign.complete and campaign.next_input() is None
    assert read_log(out / "poilc.mcap").trials == []
    r = cli("record", out, first)
    assert r.returncode == 2 and "failed at trial 0" in r.stderr
    assert cli("check", out).returncode == 0


@pytest.mark.slow
def test_check_and_analyse_on_a_campaign_left_by_an_interrupted_record(tmp_path, uninterrupted):
    _, measured = uninterrupted
    out = tmp_path / "rig"
    campaign = Campaign.start(out, overrides=[*CASE[:-1], "trials=3"])
    campaign.record(measured / "trial_0000.csv", derive=True, figures=False)  # tables and run.rrd of 1 trial
    killed = kill_at("input", "1", "record", out, measured / "trial_0001.csv", "--log-only", timeout=300)
    assert killed.returncode == -9
    r = cli("check", out)
    assert r.returncode == 1 and "record the same file again to complete it" in r.stdout, r.stdout
    r = cli("analyse", out)
    assert r.returncode == 2 and "record the same file again" in r.stderr
    assert cli("record", out, measured / "trial_0001.csv", "--log-only").returncode == 0
    r = cli("check", out)  # the tables and run.rrd of one trial are stale: warnings, not problems
    assert r.returncode == 0 and "of fewer trials of this campaign" in r.stdout, r.stdout
    (out / "inputs/poilc/u_0002.csv").unlink()
    r = cli("check", out)
    assert r.returncode == 0 and "the next record writes it again" in r.stdout
    assert campaign.next_input().csv.is_file()  # and next_input did


@pytest.mark.slow
def test_column_order_does_not_matter(one_trial, tmp_path):
    out, good = one_trial
    rows = _rows(good)
    order = [4, 2, 0, 3, 1]  # u, x1, t, x2, y
    shuffled = _write(tmp_path / "shuffled.csv", [[r[i] for i in order] for r in rows])
    assert shuffled.read_text().startswith("u,x1,t,x2,y\n")
    before = read_log(out / "poilc.mcap").trials
    r = cli("record", out, shuffled, "--log-only")
    assert r.returncode == 0, r.stderr
    other = tmp_path / "other"
    Campaign.start(other, overrides=CASE).record(tmp_path / "done.csv")
    Campaign.open(other).record(good)
    a, b = read_log(out / "poilc.mcap").trials, read_log(other / "poilc.mcap").trials
    assert len(a) == len(b) == len(before) + 1
    assert a[-1].trial == b[-1].trial and a[-1].model == b[-1].model and a[-1].input == b[-1].input


@pytest.mark.slow
def test_a_users_file_in_inputs_is_foreign_but_blocks_nothing(one_trial):
    out, good = one_trial
    (out / "inputs" / "notes.txt").write_text("rig log book\n")
    r = cli("record", out, good, "--no-figures", "--no-view")
    assert r.returncode == 0, r.stderr
    r = cli("check", out)
    assert r.returncode == 0 and "holds what a run does not write (inputs/notes.txt)" in r.stdout
    r = cli("run", "--out", out, "--force", "--set", "plant.name=external", *[a for kv in CASE for a in ("--set", kv)])
    assert r.returncode == 2 and "inputs/notes.txt" in r.stderr
    assert (out / "inputs" / "notes.txt").read_text() == "rig log book\n"


BAG = [
    "measurement.y={topic: /plant/y, field: data}",
    "measurement.x={topic: /plant/x, field: data}",
    "measurement.u={topic: /plant/u, field: data}",
]


@pytest.mark.slow
@pytest.mark.parametrize(
    "settings,message",
    [
        (BAG[:2], "measurement.start: input starts the trial at the first applied input message"),
        ([BAG[0], BAG[2]], "set measurement.x.topic and measurement.x.field"),
        ([*BAG, "plant.dt=1e-12"], "plant.dt = 1e-12 s is less than a nanosecond"),
        ([BAG[1], BAG[2]], "started without measurement.y"),
    ],
)
def test_bag_settings_no_bag_could_meet_are_refused_when_the_campaign_starts(tmp_path, settings, message):
    """The bag settings are fixed for a campaign's life: settings under which every bag would be refused
    are refused by ``run`` (exit 2, the key named, nothing written), not by each ``record`` after."""
    out = tmp_path / "rig"
    r = cli(
        "run", "--out", out, "--set", "plant.name=external", *[a for kv in [*CASE, *settings] for a in ("--set", kv)]
    )
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "the campaign's bag settings" in r.stderr and message in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not out.exists()
    r = cli("run", "--out", out, "--set", "plant.name=external", *[a for kv in [*CASE, *BAG] for a in ("--set", kv)])
    assert r.returncode == 0, r.stderr  # all three given: a campaign that reads bags


# --- interrupted records: a record of any design completes what a killed start or record left ---------

TWO = [*CASE[:3], "designs=[poilc, ptype]", "trials=3"]


@pytest.mark.slow
def test_a_record_of_one_design_repairs_what_an_interrupted_record_of_another_left(tmp_path):
    # a record of poilc killed after its commit leaves the manifest counting 0 poilc trials; the
    # next record is of ptype: it must bring poilc's entry in line too, or the tables it writes
    # (which read every log) fail with exit 2 after ptype's trial was recorded
    out = tmp_path / "rig"
    campaign = Campaign.start(out, overrides=TWO)
    a = measure(campaign.next_input("poilc").u, tmp_path / "poilc-0.csv")
    b = measure(campaign.next_input("ptype").u, tmp_path / "ptype-0.csv")
    killed = kill_at("manifest", 1, "record", out, a, "--design", "poilc", "--log-only")
    assert killed.returncode == -9, (killed.stdout, killed.stderr)
    assert len(read_log(out / "poilc.mcap").trials) == 1 and campaign.trials_completed("poilc") == 0
    r = cli("record", out, b, "--design", "ptype", "--no-figures", "--no-view")
    assert r.returncode == 0, (r.stdout, r.stderr)
    assert "recorded trial 0 of 'ptype'" in r.stdout and "the manifest counted 0 trials of 'poilc'" in r.stdout
    manifest = json.loads((out / "manifest.json").read_text())
    assert not manifest["outputs_pending"]
    assert {d: e["trials_completed"] for d, e in manifest["designs"].items()} == {"poilc": 1, "ptype": 1}
    r = cli("check", out)
    assert r.returncode == 0, r.stdout
    # poilc's trial 0 is in and its manifest entry says so: the same file again is a duplicate
    before = digests(out)
    r = cli("record", out, a, "--design", "poilc", "--log-only")
    assert r.returncode == 2 and "already recorded as trial 0" in r.stderr, (r.stdout, r.stderr)
    assert digests(out) == before
    # poilc's trial 1 killed after its commit again: a record of ptype's last file again repairs
    # poilc, but that is no sign of an interrupted record of ptype: still a duplicate
    a1 = measure(campaign.next_input("poilc").u, tmp_path / "poilc-1.csv")
    assert kill_at("manifest", 1, "record", out, a1, "--design", "poilc", "--log-only").returncode == -9
    r = cli("record", out, b, "--design", "ptype", "--log-only")
    assert r.returncode == 2 and "already recorded as trial 0" in r.stderr, (r.stdout, r.stderr)
    assert campaign.trials_completed("poilc") == 2 and campaign.trials_completed("ptype") == 1


@pytest.mark.slow
def test_a_start_killed_before_every_log_was_written_is_completed_by_a_record_of_any_design(tmp_path):
    out = tmp_path / "rig"
    killed = kill_at(
        "rewrite", 2, "run", "--out", out, "--set", "plant.name=external", *[a for kv in TWO for a in ("--set", kv)]
    )
    assert killed.returncode == -9, (killed.stdout, killed.stderr)
    assert (out / "poilc.mcap").is_file() and not (out / "ptype.mcap").exists()
    u = Campaign.open(out).next_input("poilc").u
    r = cli("record", out, measure(u, tmp_path / "a.csv"), "--design", "poilc", "--no-figures", "--no-view")
    assert r.returncode == 0, (r.stdout, r.stderr)
    assert read_log(out / "ptype.mcap").trials == [] and (out / "inputs/ptype/u_0000.csv").is_file()
    assert cli("check", out).returncode == 0


# ------------------------------------------------------------------------------------ CSV files


@pytest.fixture
def next_trial(tmp_path) -> tuple[Path, Path]:
    """A campaign with one trial recorded and the correct measurement of the next."""
    out = tmp_path / "rig"
    campaign = Campaign.start(out, overrides=CASE)
    campaign.record(measure(campaign.next_input().u, tmp_path / "done.csv"))
    return out, measure(campaign.next_input().u, tmp_path / "good.csv")


def _refused(out: Path, bad: Path, message: str) -> None:
    before = digests(out)
    r = cli("record", out, bad, "--log-only")
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, r.stderr
    assert str(bad) in r.stderr and message in r.stderr, r.stderr
    assert digests(out) == before


@pytest.mark.slow
def test_a_csv_the_csv_module_cannot_parse_is_one_line(next_trial, tmp_path):
    out, good = next_trial
    text = good.read_text()
    bad = tmp_path / "huge_cell.csv"
    # beyond csv's field size limit (131072), within what a trial of 51 rows may take (198656 bytes)
    bad.write_text(text.replace("\n5,", "\n" + "5" * 150_000 + ",", 1))
    _refused(out, bad, "not a CSV file this package reads (line 7: field larger than field limit")


@pytest.mark.slow
def test_a_csv_with_old_mac_line_ends_is_read(next_trial, tmp_path):
    out, good = next_trial
    cr = tmp_path / "cr.csv"
    cr.write_bytes(good.read_bytes().replace(b"\n", b"\r"))
    r = cli("record", out, cr, "--log-only")
    assert r.returncode == 0, (r.stdout, r.stderr)
    rec = read_log(out / "poilc.mcap").trials[-1]
    lf = read_csv(good, TrialShape(N=50, n=2, l=1, m=1, dt=1.0))
    assert np.array_equal(rec.trial.y, lf.y[1:]) and np.array_equal(rec.trial.x, lf.x)


@pytest.mark.slow
def test_a_bad_cell_is_named_by_its_line_in_the_file(next_trial, tmp_path):
    out, good = next_trial
    lines = good.read_text().splitlines()
    cells = lines[20].split(",")
    cells[1] = "oops"
    lines[20] = ",".join(cells)
    bad = tmp_path / "blank_lines.csv"
    bad.write_text("\n\n".join(lines) + "\n")  # a blank line after every row: row 21 is line 41
    _refused(out, bad, "row 41, column 'y': 'oops' is not a number")


@pytest.mark.slow
def test_a_csv_of_far_too_many_rows_is_refused_without_reading_them_all(next_trial, tmp_path):
    out, good = next_trial
    lines = good.read_text().splitlines()
    bad = tmp_path / "long.csv"
    bad.write_text("\n".join(lines[:1] + lines[1:] * 2000) + "\n")
    _refused(out, bad, "larger than a trial of this campaign can be")  # not even read
    bad.write_text("\n".join(lines[:1] + lines[1:] * 2) + "\n")  # within the size: counted
    _refused(out, bad, "more than 51 samples; expected 51 rows")


# ------------------------------------------------------------------ killed records, locks, rig scripts


@pytest.mark.slow
def test_campaign_open_after_the_last_record_was_killed_says_complete(tmp_path):
    # the loop of docs/rig.md in a new process after the last record was killed once its trial was
    # in: Campaign.open brings the manifest in line (complete, trials_completed), so the loop ends
    # instead of asking next_input() for an input there is none of (None)
    out = tmp_path / "rig"
    campaign = Campaign.start(out, overrides=[*CASE[:-1], "trials=2"])
    campaign.record(measure(campaign.next_input().u, tmp_path / "a.csv"))
    last = measure(campaign.next_input().u, tmp_path / "b.csv")
    assert kill_at("manifest", 1, "record", out, last, "--log-only").returncode == -9
    again = Campaign.open(out)
    assert again.complete and again.trials_completed() == 2 and again.next_input() is None
    assert cli("check", out).returncode == 0


@pytest.mark.slow
def test_records_without_outputs_clear_the_pending_outputs_of_a_killed_record(tmp_path):
    # a record killed while writing its tables leaves outputs_pending; the records after it with
    # --log-only must not carry it on, or every later one says it repaired the outputs and takes
    # the design's last file again as the completion of an interrupted record
    out = tmp_path / "rig"
    campaign = Campaign.start(out, overrides=CASE)
    first = measure(campaign.next_input().u, tmp_path / "a.csv")
    assert kill_at("tables", 1, "record", out, first, "--no-figures", "--no-view").returncode == -9
    assert json.loads((out / "manifest.json").read_text())["outputs_pending"]
    second = measure(campaign.next_input().u, tmp_path / "b.csv")
    r = cli("record", out, second, "--log-only")
    assert r.returncode == 0 and "recorded trial 1" in r.stdout, (r.stdout, r.stderr)
    assert not json.loads((out / "manifest.json").read_text())["outputs_pending"]
    before = digests(out)
    r = cli("record", out, second, "--log-only")
    assert r.returncode == 2 and "already recorded as trial 1" in r.stderr, (r.stdout, r.stderr)
    assert "repaired" not in r.stdout and digests(out) == before


@pytest.mark.slow
def test_the_same_file_again_without_outputs_completes_a_record_killed_writing_them_once(tmp_path):
    out = tmp_path / "rig"
    campaign = Campaign.start(out, overrides=CASE)
    first = measure(campaign.next_input().u, tmp_path / "a.csv")
    assert kill_at("tables", 1, "record", out, first, "--no-figures", "--no-view").returncode == -9
    r = cli("record", out, first, "--log-only")
    assert r.returncode == 0 and "completed it" in r.stdout, (r.stdout, r.stderr)
    assert not json.loads((out / "manifest.json").read_text())["outputs_pending"]
    r = cli("record", out, first, "--log-only")
    assert r.returncode == 2 and "already recorded as trial 0" in r.stderr, (r.stdout, r.stderr)


@pytest.mark.slow
def test_a_record_killed_while_its_workers_analyse_leaves_no_process_holding_the_lock(tmp_path):
    # the tables are computed by forked worker processes (one per design); killed with their
    # parent they waited for jobs forever, with the campaign's lock they inherited: every later
    # record was refused ("another run or sweep is writing there now") until they were killed
    import time

    out = tmp_path / "rig"
    campaign = Campaign.start(out, overrides=TWO)
    a = measure(campaign.next_input("poilc").u, tmp_path / "a.csv")
    killed = kill_at("analysis", 1, "record", out, a, "--design", "poilc", "--no-figures", "--no-view")
    assert killed.returncode == -9, (killed.stdout, killed.stderr)
    deadline = time.monotonic() + 20
    while True:
        r = cli("record", out, a, "--design", "poilc", "--no-figures", "--no-view")
        if r.returncode == 0 or "another run or sweep is writing there" not in r.stderr or time.monotonic() > deadline:
            break
        time.sleep(0.5)
    assert r.returncode == 0 and "completed it" in r.stdout, (r.stdout, r.stderr)
    assert not json.loads((out / "manifest.json").read_text())["outputs_pending"]


@pytest.mark.slow
def test_a_rig_script_recording_with_outputs_is_not_run_again_by_the_timeline_process(tmp_path):
    # Campaign.record(derive=True) writes run.rrd in a spawned process; spawned, it ran the user's
    # script again from its top (as __mp_main__: the loop of docs/rig.md has no __main__ guard),
    # the machine's code with it, and the record failed (BrokenProcessPool) after its trial was in
    script = tmp_path / "rig_script.py"
    script.write_text(f"""
import sys
sys.path.insert(0, {str(ROOT)!r})
from pathlib import Path
from pipeline.campaign import Campaign
from tests.helpers import measure

here = Path({str(tmp_path)!r})
with open(here / "runs.txt", "a") as f:  # what the machine does at the top of the script
    f.write("ran\\n")
campaign = Campaign.start(here / "rig", overrides={[*CASE[:-1], "trials=1"]!r})
nxt = campaign.next_input()
result = campaign.record(measure(nxt.u, here / "a.csv"), derive=True, figures=False)
print("recorded", result.trial)
""")
    r = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, env=cli_env(), cwd=tmp_path, timeout=300
    )
    assert r.returncode == 0 and "recorded 0" in r.stdout, (r.stdout, r.stderr)
    assert (tmp_path / "runs.txt").read_text() == "ran\n"
    assert (tmp_path / "rig/run.rrd").is_file()
    assert not json.loads((tmp_path / "rig/manifest.json").read_text())["outputs_pending"]


@pytest.mark.slow
@pytest.mark.parametrize("command", ["record", "analyse", "figures", "view"])
def test_a_directory_that_is_not_a_run_keeps_a_lock_file_of_another_program(command, tmp_path):
    # the run's lock is RUN_DIR/.lock; taken in a directory without a manifest, a .lock of another
    # program there was truncated and then deleted, before the command found it was no run directory
    other = tmp_path / "project"
    other.mkdir()
    (other / ".lock").write_text("held by another program\n")
    (other / "notes.txt").write_text("mine\n")
    before = digests(other)
    args = [command, other] + ([measure(np.zeros((50, 1)), tmp_path / "m.csv")] if command == "record" else [])
    r = cli(*args)
    assert r.returncode == 2 and "not a run directory" in r.stderr, (r.stdout, r.stderr)
    assert digests(other) == before and sorted(p.name for p in other.iterdir()) == [".lock", "notes.txt"]


def test_campaign_start_on_an_existing_directory_names_the_apis_remedy_and_the_command_its_own(tmp_path):
    out = tmp_path / "rig"
    Campaign.start(out, overrides=[*CASE[:-1], "trials=2"])
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    with pytest.raises(RunDirError) as exc:
        Campaign.start(out, overrides=[*CASE[:-1], "trials=2"])
    assert str(exc.value) == (
        f"{out}: run directory exists; pass force=True to replace it, open it with Campaign.open to go on "
        "with it, or choose another"
    )
    done = cli("run", "--out", out, *sets([*CASE[:-1], "trials=2", "plant.name=external"]))
    assert done.returncode == 2
    assert (
        done.stderr == f"error: {out}: run directory exists; use --force to replace it or choose another with --out\n"
    )
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert Campaign.start(out, overrides=[*CASE[:-1], "trials=2"], force=True).trials == 2


@pytest.mark.parametrize("applied", [False, True])
def test_an_earlier_trial_measured_again_in_other_bytes_is_refused_as_a_duplicate(tmp_path, applied):
    out = tmp_path / "rig"
    campaign = Campaign.start(out, overrides=[*CASE[:-1], "trials=3"])
    first = measure(campaign.next_input().u, tmp_path / "a.csv", applied=applied)
    done = cli("record", out, first, "--log-only")
    assert done.returncode == 0, done.stderr
    order = "holds no applied input: the order of the trials could not be checked"
    assert (order in done.stderr) is not applied  # said only when the input is not in the file
    # the same trial in other bytes: the columns in another order, the numbers in another form
    lines = first.read_text().splitlines()
    header = lines[0].split(",")
    rows = [dict(zip(header, line.split(","), strict=True)) for line in lines[1:]]
    moved = list(reversed(header))
    again = tmp_path / "a-again.csv"
    again.write_text(
        ",".join(moved)
        + "\n"
        + "\n".join(",".join(f"{float(r[c]):.17e}" if r[c] and c != "t" else r[c] for c in moved) for r in rows)
        + "\n"
    )
    assert again.read_bytes() != first.read_bytes()
    before = digests(out)
    done = cli("record", out, again, "--log-only")
    assert done.returncode == 2
    assert done.stderr == (
        f"error: {again}: the same measured y and x, sample for sample, as trial 0 of design 'poilc' "
        "(recorded from 'a.csv'): already recorded\n"
    )
    assert digests(out) == before
    assert campaign.trials_completed() == 1


def test_a_refused_record_changes_nothing_and_the_next_one_says_what_it_repaired(tmp_path):
    out = tmp_path / "rig"
    campaign = Campaign.start(out, overrides=[*CASE[:-1], "trials=3"])
    done = cli("record", out, measure(campaign.next_input().u, tmp_path / "a.csv"), "--log-only")
    assert done.returncode == 0, done.stderr
    nxt = out / "inputs/poilc/u_0001.csv"
    lines = nxt.read_text().splitlines()
    lines[3] = "2,0.123"  # edited by hand
    nxt.write_text("\n".join(lines) + "\n")
    bad = measure(np.load(nxt.with_suffix(".npy")), tmp_path / "bad.csv")
    rows = [row.split(",") for row in bad.read_text().splitlines()]
    rows[2][rows[0].index("y")] = "nan"  # a glitch of the machine's: the file is refused
    bad.write_text("\n".join(",".join(row) for row in rows) + "\n")
    before = digests(out)
    done = cli("record", out, bad, "--log-only")
    assert done.returncode == 2 and "not finite" in done.stderr and "repaired" not in done.stdout
    assert digests(out) == before  # the hand-edited input file too
    good = measure(np.load(nxt.with_suffix(".npy")), tmp_path / "b.csv")
    done = cli("record", out, good, "--log-only")
    assert done.returncode == 0, done.stderr
    assert "repaired: wrote inputs/poilc/u_0001.csv again" in done.stdout
    assert nxt.read_text().splitlines()[3] != "2,0.123"
