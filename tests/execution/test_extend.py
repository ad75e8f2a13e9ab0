"""``run --resume --set trials=K2`` extends a finished run: ``trials`` is the one parameter
that may change on resume, and only upwards.  Oracle: the extended logs equal, byte for byte, those
of a run made with ``K2`` trials from the start; the manifest records the extension."""

from __future__ import annotations

import hashlib
import json
import subprocess
from pathlib import Path

import pytest

from tests.helpers import kill_at, run_cli

pytestmark = pytest.mark.slow  # each test runs and extends whole runs through the command line


def run(out: Path, *sets: str, resume: bool = False) -> subprocess.CompletedProcess:
    return run_cli(
        "run",
        "--out",
        out,
        *(["--resume"] if resume else []),
        *[a for kv in sets for a in ("--set", kv)],
        "--log-only",
        "--no-progress",
    )


def digests(directory: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(directory.iterdir()) if p.is_file()}


def test_an_extended_run_equals_a_run_of_that_many_trials(tmp_path):
    designs = "designs=[poilc, ptype, ddpilc]"
    assert run(tmp_path / "short", designs, "trials=4").returncode == 0
    r = run(tmp_path / "short", designs, "trials=7", resume=True)
    assert r.returncode == 0, r.stderr
    assert run(tmp_path / "long", designs, "trials=7").returncode == 0
    for name in ("poilc", "ptype", "ddpilc"):
        assert (tmp_path / "short" / f"{name}.mcap").read_bytes() == (tmp_path / "long" / f"{name}.mcap").read_bytes()
    manifest = json.loads((tmp_path / "short" / "manifest.json").read_text())
    assert manifest["params"]["trials"] == 7 and manifest["status"] == "complete"
    assert manifest["resumed"][-1]["trials"] == [4, 7] and manifest["resumed"][-1]["from_trial"]["poilc"] == 4
    assert all(d["trials_completed"] == d["trials_requested"] == 7 for d in manifest["designs"].values())
    assert run_cli("check", tmp_path / "short").returncode == 0
    # extending again with the same trials runs nothing
    before = digests(tmp_path / "short")
    assert run(tmp_path / "short", designs, "trials=7", resume=True).returncode == 0
    assert {k: v for k, v in digests(tmp_path / "short").items() if k != "manifest.json"} == {
        k: v for k, v in before.items() if k != "manifest.json"
    }


def test_fewer_trials_or_another_parameter_is_refused_and_changes_nothing(tmp_path):
    out = tmp_path / "run"
    assert run(out, "designs=[ptype]", "trials=5").returncode == 0
    before = digests(out)
    r = run(out, "designs=[ptype]", "trials=3", resume=True)
    assert r.returncode == 2 and "can only be extended (it has trials = 5)" in r.stderr
    r = run(out, "designs=[ptype]", "trials=8", "ptype.alpha=0.03", resume=True)
    assert r.returncode == 2 and "ptype.alpha" in r.stderr
    assert digests(out) == before


def test_a_failed_design_stays_as_it_ended_when_the_run_is_extended(tmp_path):
    out = tmp_path / "run"
    sets = ["designs=[poilc, ptype]", "poilc.max_spectral_radius=0.5"]
    assert run(out, *sets, "trials=3").returncode == 1  # poilc's first model is rejected
    r = run(out, *sets, "trials=5", resume=True)
    assert r.returncode == 1, r.stderr
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["designs"]["poilc"]["status"] == "failed" and manifest["designs"]["poilc"]["trials_completed"] == 0
    assert (
        manifest["designs"]["ptype"]["status"] == "complete" and manifest["designs"]["ptype"]["trials_completed"] == 5
    )
    r = run_cli("check", out)
    assert r.returncode == 0, r.stdout  # both logs carry the extended run's metadata


def test_an_extension_killed_midway_is_finished_by_the_next_resume(tmp_path):
    """Killed while the first design is being extended (the others not reached yet, still complete
    with the old number of trials and their logs' old metadata), the next resume finishes it."""
    designs = "designs=[poilc, ptype, ddoilc]"
    out = tmp_path / "run"
    assert run(out, designs, "trials=4").returncode == 0
    killed = kill_at(
        "end_trial",
        "6",
        "run",
        "--out",
        out,
        "--resume",
        "--set",
        designs,
        "--set",
        "trials=7",
        "--log-only",
        "--no-progress",
        timeout=300,
    )
    assert killed.returncode == -9, killed.stderr
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["params"]["trials"] == 7 and manifest["designs"]["ptype"]["trials_completed"] == 4
    r = run(out, designs, "trials=7", resume=True)
    assert r.returncode == 0, r.stderr
    assert run(tmp_path / "fresh", designs, "trials=7").returncode == 0
    for name in ("poilc", "ptype", "ddoilc"):
        assert (out / f"{name}.mcap").read_bytes() == (tmp_path / "fresh" / f"{name}.mcap").read_bytes()
    assert run_cli("check", out).returncode == 0
