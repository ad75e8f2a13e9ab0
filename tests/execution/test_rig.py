"""Campaigns end to end against the rig emulator, a separate process the package never imports.

``examples/rig_emulator.py`` plays each input file on the case-study plant and writes a ROS 2 bag
(rosbags, the real message definitions) or a CSV, then calls ``python -m pipeline record``.  The
oracle: with the state measured, no noise and no jitter, a campaign carries the per-trial RMSE of
``python -m pipeline run`` on the same plant, design and seed to 1e-12 relative (in fact bit for
bit: each trial's model, gain and input); the same from CSV files and through the Python API; with
jitter a 30-trial campaign still converges; and from the outputs alone with the delay lifting.
The campaigns that compare numbers run SHORT trials: past the first trial each trial runs the
same code on new numbers (POILC's data window is one trial), so more trials compare nothing new.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline.campaign import Campaign
from pipeline.store.log import read_log
from tests.helpers import ROOT, cli_env, run_cli, sets

EMULATOR = ROOT / "examples" / "rig_emulator.py"
TRIALS = 30  # a campaign that must converge
SHORT = 6  # a campaign compared number for number with the simulated run
TOPICS = [
    "measurement.y={topic: /plant/y, field: data}",
    "measurement.x={topic: /plant/x, field: data}",
    "measurement.u={topic: /plant/u, field: data}",
]
CASE = ["designs=[poilc]", f"trials={TRIALS}"]
CASE_SHORT = ["designs=[poilc]", f"trials={SHORT}"]


def emulator(*args) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(EMULATOR), *map(str, args)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=cli_env(),
        timeout=900,
    )


def start(out: Path, *overrides: str, dims=("plant.n=2", "plant.l=1", "plant.m=1"), case=CASE_SHORT) -> None:
    r = run_cli("run", "--out", out, "--set", "plant.name=external", *sets([*dims, *case, *overrides]))
    assert r.returncode == 0, r.stderr


def rmse(run_dir: Path) -> np.ndarray:
    return np.array([np.sqrt(np.mean(rec.trial.e**2)) for rec in read_log(run_dir / "poilc.mcap").trials])


@pytest.fixture(scope="module")
def simulated(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sim") / "run"
    r = run_cli("run", "--out", out, *sets(CASE), "--log-only", "--no-progress")
    assert r.returncode == 0, r.stderr
    return out


@pytest.mark.slow
def test_a_bag_campaign_carries_the_numbers_of_the_simulated_run(tmp_path, simulated):
    out = tmp_path / "rig"
    start(out, *TOPICS)
    r = emulator(out, "--format", "bag", "--record", "--trials", SHORT, "--record-args=--log-only")
    assert r.returncode == 0, r.stdout + r.stderr
    lines = r.stdout.splitlines()
    assert len(lines) == SHORT + 1 and lines[-1].startswith(f"campaign complete: {SHORT} of {SHORT} trials")
    np.testing.assert_allclose(rmse(out), rmse(simulated)[:SHORT], rtol=1e-12, atol=0)
    sim = read_log(simulated / "poilc.mcap").trials[:SHORT]
    for a, b in zip(sim, read_log(out / "poilc.mcap").trials, strict=True):
        assert a.model == b.model and a.gain == b.gain and a.input == b.input  # in fact bit for bit
        assert b.measurement.format == "ros2-mcap" and b.measurement.topics.startswith("y=/plant/y:data")
    # the campaign is a run directory like any other
    for command in ("analyse", "figures", "view", "check", "replay"):
        r = run_cli(command, out)
        assert r.returncode == 0, (command, r.stdout, r.stderr)


@pytest.mark.slow
def test_with_timing_jitter_the_campaign_still_converges(tmp_path, simulated):
    """Stamps off by up to 5 % of a period: the resampled outputs carry an interpolation error, a
    noise the law learns down to (docs/rig.md has the table for other jitters).  The true error is
    the plant's on the logged inputs, computed here."""
    from stages.simulate import resolve_plant, resolve_reference, simulate

    out = tmp_path / "rig"
    start(out, *TOPICS, case=CASE)
    r = emulator(
        out,
        "--format",
        "bag-dir",
        "--message",
        "multiarray",
        "--jitter",
        "0.05",
        "--seed",
        "3",
        "--record",
        "--trials",
        TRIALS,
        "--record-args=--log-only",
    )
    assert r.returncode == 0, r.stdout + r.stderr
    records = read_log(out / "poilc.mcap").trials
    plant, ref = resolve_plant("case_study"), resolve_reference("case_study", 50, 1)
    true = np.array([np.sqrt(np.mean(simulate(plant, rec.trial.u, np.zeros(2), ref, 0).e ** 2)) for rec in records])
    got, sim = rmse(out), rmse(simulated)
    print(
        f"jitter 0.05 periods: RMSE measured {got[[0, 10, 20, 29]]}, true {true[[0, 10, 20, 29]]} "
        f"(no jitter: {sim[[0, 10, 20, 29]]})"
    )
    assert got[0] == pytest.approx(sim[0], rel=0.01) and true[0] == sim[0]  # the same u_0
    assert true[10] < 0.1 * true[0] and true[29] < 0.02 * true[0]  # it converges ...
    assert true[29] > sim[29]  # ... to a floor the jitter sets
    assert max(rec.measurement.max_gap for rec in records) > 0  # it did interpolate


@pytest.mark.slow
def test_a_csv_campaign_by_the_command_line(tmp_path, simulated):
    out = tmp_path / "rig"
    start(out)
    r = emulator(out, "--format", "csv", "--record", "--trials", SHORT, "--record-args=--log-only")
    assert r.returncode == 0, r.stdout + r.stderr
    np.testing.assert_allclose(rmse(out), rmse(simulated)[:SHORT], rtol=1e-12, atol=0)
    r = emulator(out, "--format", "csv")
    assert r.returncode == 2 and "are recorded" in r.stderr


@pytest.mark.slow
def test_a_campaign_through_the_python_api(tmp_path, simulated):
    out = tmp_path / "rig"
    campaign = Campaign.start(out, overrides=["plant.n=2", "plant.l=1", "plant.m=1", *CASE_SHORT, *TOPICS])
    measured = tmp_path / "measured"
    while not campaign.complete:
        nxt = campaign.next_input()
        r = emulator(out, "--format", "bag", "--message", "multiarray", "--out-dir", measured)
        assert r.returncode == 0, r.stderr
        result = campaign.record(measured / f"poilc-trial{nxt.trial:04d}.mcap")
        assert result.trial == nxt.trial and result.error is None
    assert result.complete and result.next_input is None
    np.testing.assert_allclose(rmse(out), rmse(simulated)[:SHORT], rtol=1e-12, atol=0)


@pytest.mark.slow
def test_outputs_only_with_delay_coordinates(tmp_path):
    """No state measured (plant.n = 0): POILC lifts the delay vector [y(t), y(t-1), u(t-1)] (d = 2).
    The campaign carries the numbers of the simulated run that hides the state the same way."""
    delays = [
        "poilc.lifting.delays=2",
        "poilc.lifting.centers_low=-3.0",
        "poilc.lifting.centers_high=3.0",
        "designs=[poilc]",
        "trials=21",
    ]
    out = tmp_path / "rig"
    r = run_cli(
        "run",
        "--out",
        out,
        *sets(["plant.name=external", "plant.n=0", "plant.l=1", "plant.m=1", *delays, TOPICS[0], TOPICS[2]]),
    )
    assert r.returncode == 0, r.stderr
    r = emulator(out, "--format", "bag", "--record", "--trials", 21, "--record-args=--log-only")
    assert r.returncode == 0, r.stdout + r.stderr
    sim = tmp_path / "sim"
    assert run_cli("run", "--out", sim, *sets(delays), "--log-only").returncode == 0
    got = rmse(out)
    np.testing.assert_allclose(got, rmse(sim), rtol=1e-12, atol=0)
    print(f"outputs only, d = 2: RMSE at trial 20: {got[20]:.4g}")
    assert got[20] < 0.02  # the order of the full state's 0.0134 at trial 20
    assert read_log(out / "poilc.mcap").trials[0].trial.x.shape == (51, 0)


@pytest.mark.slow
def test_a_bag_without_the_campaigns_topic_is_refused_through_the_command(tmp_path):
    import hashlib

    first = tmp_path / "first"
    start(first, *TOPICS)
    r = emulator(first, "--format", "bag", "--out-dir", tmp_path / "m")
    assert r.returncode == 0, r.stderr
    bag = tmp_path / "m" / "poilc-trial0000.mcap"
    other = tmp_path / "other"
    start(other, "measurement.y={topic: /arm/y, field: data}", *TOPICS[1:])
    before = {p: hashlib.sha256(p.read_bytes()).hexdigest() for p in other.rglob("*") if p.is_file()}
    r = run_cli("record", other, bag)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert str(bag) in r.stderr and "no topic '/arm/y'" in r.stderr and "/plant/y" in r.stderr
    assert {p: hashlib.sha256(p.read_bytes()).hexdigest() for p in other.rglob("*") if p.is_file()} == before
