"""Campaigns: defects found by review (issue 15), each test failing without its fix.

Helpers come from tests/test_campaign.py (``measure`` plays an input on the case-study plant and
writes the measured CSV, ``digests`` fingerprints a directory).
"""

from __future__ import annotations

import json
import subprocess
import sys

from pipeline.campaign import Campaign
from pipeline.store.log import read_log
from tests.test_campaign import CASE, ENV, ROOT, digests, measure, pipeline

TWO = [*CASE[:3], "designs=[poilc, ptype]", "trials=3"]


def kill_at(point: str, count: int, *args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "tests/kill_at.py"), point, str(count), *map(str, args)],
                          capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=300)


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
    r = pipeline("record", out, b, "--design", "ptype", "--no-figures", "--no-view")
    assert r.returncode == 0, (r.stdout, r.stderr)
    assert "recorded trial 0 of 'ptype'" in r.stdout and "the manifest counted 0 trials of 'poilc'" in r.stdout
    manifest = json.loads((out / "manifest.json").read_text())
    assert not manifest["outputs_pending"]
    assert {d: e["trials_completed"] for d, e in manifest["designs"].items()} == {"poilc": 1, "ptype": 1}
    r = pipeline("check", out)
    assert r.returncode == 0, r.stdout
    # poilc's trial 0 is in and its manifest entry says so: the same file again is a duplicate
    before = digests(out)
    r = pipeline("record", out, a, "--design", "poilc", "--log-only")
    assert r.returncode == 2 and "already recorded as trial 0" in r.stderr, (r.stdout, r.stderr)
    assert digests(out) == before
    # poilc's trial 1 killed after its commit again: a record of ptype's last file again repairs
    # poilc, but that is no sign of an interrupted record of ptype: still a duplicate
    a1 = measure(campaign.next_input("poilc").u, tmp_path / "poilc-1.csv")
    assert kill_at("manifest", 1, "record", out, a1, "--design", "poilc", "--log-only").returncode == -9
    r = pipeline("record", out, b, "--design", "ptype", "--log-only")
    assert r.returncode == 2 and "already recorded as trial 0" in r.stderr, (r.stdout, r.stderr)
    assert campaign.trials_completed("poilc") == 2 and campaign.trials_completed("ptype") == 1


def test_a_start_killed_before_every_log_was_written_is_completed_by_a_record_of_any_design(tmp_path):
    out = tmp_path / "rig"
    killed = kill_at("rewrite", 2, "run", "--out", out, "--set", "plant.name=external",
                     *[a for kv in TWO for a in ("--set", kv)])
    assert killed.returncode == -9, (killed.stdout, killed.stderr)
    assert (out / "poilc.mcap").is_file() and not (out / "ptype.mcap").exists()
    u = Campaign.open(out).next_input("poilc").u
    r = pipeline("record", out, measure(u, tmp_path / "a.csv"), "--design", "poilc", "--no-figures", "--no-view")
    assert r.returncode == 0, (r.stdout, r.stderr)
    assert read_log(out / "ptype.mcap").trials == [] and (out / "inputs/ptype/u_0000.csv").is_file()
    assert pipeline("check", out).returncode == 0
