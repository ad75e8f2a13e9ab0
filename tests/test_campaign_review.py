"""Campaigns: defects found by review (issue 15), each test failing without its fix.

Helpers come from tests/test_campaign.py (``measure`` plays an input on the case-study plant and
writes the measured CSV, ``digests`` fingerprints a directory).
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline.campaign import Campaign
from pipeline.errors import MeasurementError
from pipeline.store.log import read_log
from pipeline.store.measurements import Dims, read_csv
from tests.test_campaign import CASE, ENV, ROOT, digests, measure, pipeline

TWO = [*CASE[:3], "designs=[poilc, ptype]", "trials=3"]


def kill_at(point: str, count: int, *args) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / "tests/kill_at.py"), point, str(count), *map(str, args)],
        capture_output=True,
        text=True,
        env=ENV,
        cwd=ROOT,
        timeout=300,
    )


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
    killed = kill_at(
        "rewrite", 2, "run", "--out", out, "--set", "plant.name=external", *[a for kv in TWO for a in ("--set", kv)]
    )
    assert killed.returncode == -9, (killed.stdout, killed.stderr)
    assert (out / "poilc.mcap").is_file() and not (out / "ptype.mcap").exists()
    u = Campaign.open(out).next_input("poilc").u
    r = pipeline("record", out, measure(u, tmp_path / "a.csv"), "--design", "poilc", "--no-figures", "--no-view")
    assert r.returncode == 0, (r.stdout, r.stderr)
    assert read_log(out / "ptype.mcap").trials == [] and (out / "inputs/ptype/u_0000.csv").is_file()
    assert pipeline("check", out).returncode == 0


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
    r = pipeline("record", out, bad, "--log-only")
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, r.stderr
    assert str(bad) in r.stderr and message in r.stderr, r.stderr
    assert digests(out) == before


def test_a_csv_the_csv_module_cannot_parse_is_one_line(next_trial, tmp_path):
    out, good = next_trial
    text = good.read_text()
    bad = tmp_path / "huge_cell.csv"
    bad.write_text(text.replace("\n5,", "\n" + "5" * 200_000 + ",", 1))  # beyond csv's field size limit
    _refused(out, bad, "not a CSV file this package reads (line 7: field larger than field limit")


def test_a_csv_with_old_mac_line_ends_is_read(next_trial, tmp_path):
    out, good = next_trial
    cr = tmp_path / "cr.csv"
    cr.write_bytes(good.read_bytes().replace(b"\n", b"\r"))
    r = pipeline("record", out, cr, "--log-only")
    assert r.returncode == 0, (r.stdout, r.stderr)
    rec = read_log(out / "poilc.mcap").trials[-1]
    lf = read_csv(good, Dims(N=50, n=2, l=1, m=1, dt=1.0))
    assert np.array_equal(rec.trial.y, lf.y[1:]) and np.array_equal(rec.trial.x, lf.x)


def test_a_bad_cell_is_named_by_its_line_in_the_file(next_trial, tmp_path):
    out, good = next_trial
    lines = good.read_text().splitlines()
    cells = lines[20].split(",")
    cells[1] = "oops"
    lines[20] = ",".join(cells)
    bad = tmp_path / "blank_lines.csv"
    bad.write_text("\n\n".join(lines) + "\n")  # a blank line after every row: row 21 is line 41
    _refused(out, bad, "row 41, column 'y': 'oops' is not a number")


def test_a_csv_of_far_too_many_rows_is_refused_without_reading_them_all(next_trial, tmp_path):
    out, good = next_trial
    lines = good.read_text().splitlines()
    bad = tmp_path / "long.csv"
    bad.write_text("\n".join(lines[:1] + lines[1:] * 2000) + "\n")
    _refused(out, bad, "more than 51 samples; expected 51 rows")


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
    assert pipeline("check", out).returncode == 0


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
    r = pipeline("record", out, second, "--log-only")
    assert r.returncode == 0 and "recorded trial 1" in r.stdout, (r.stdout, r.stderr)
    assert not json.loads((out / "manifest.json").read_text())["outputs_pending"]
    before = digests(out)
    r = pipeline("record", out, second, "--log-only")
    assert r.returncode == 2 and "already recorded as trial 1" in r.stderr, (r.stdout, r.stderr)
    assert "repaired" not in r.stdout and digests(out) == before


def test_the_same_file_again_without_outputs_completes_a_record_killed_writing_them_once(tmp_path):
    out = tmp_path / "rig"
    campaign = Campaign.start(out, overrides=CASE)
    first = measure(campaign.next_input().u, tmp_path / "a.csv")
    assert kill_at("tables", 1, "record", out, first, "--no-figures", "--no-view").returncode == -9
    r = pipeline("record", out, first, "--log-only")
    assert r.returncode == 0 and "completed it" in r.stdout, (r.stdout, r.stderr)
    assert not json.loads((out / "manifest.json").read_text())["outputs_pending"]
    r = pipeline("record", out, first, "--log-only")
    assert r.returncode == 2 and "already recorded as trial 0" in r.stderr, (r.stdout, r.stderr)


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
        r = pipeline("record", out, a, "--design", "poilc", "--no-figures", "--no-view")
        if r.returncode == 0 or "another run or sweep is writing there" not in r.stderr or time.monotonic() > deadline:
            break
        time.sleep(0.5)
    assert r.returncode == 0 and "completed it" in r.stdout, (r.stdout, r.stderr)
    assert not json.loads((out / "manifest.json").read_text())["outputs_pending"]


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
from tests.test_campaign import measure

here = Path({str(tmp_path)!r})
with open(here / "runs.txt", "a") as f:  # what the machine does at the top of the script
    f.write("ran\\n")
campaign = Campaign.start(here / "rig", overrides={[*CASE[:-1], "trials=1"]!r})
nxt = campaign.next_input()
result = campaign.record(measure(nxt.u, here / "a.csv"), derive=True, figures=False)
print("recorded", result.trial)
""")
    r = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, env=ENV, cwd=tmp_path, timeout=300
    )
    assert r.returncode == 0 and "recorded 0" in r.stdout, (r.stdout, r.stderr)
    assert (tmp_path / "runs.txt").read_text() == "ran\n"
    assert (tmp_path / "rig/run.rrd").is_file()
    assert not json.loads((tmp_path / "rig/manifest.json").read_text())["outputs_pending"]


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
    r = pipeline(*args)
    assert r.returncode == 2 and "not a run directory" in r.stderr, (r.stdout, r.stderr)
    assert digests(other) == before and sorted(p.name for p in other.iterdir()) == [".lock", "notes.txt"]


# ---------------------------------------------------------------------------- read_csv, check by check
# One small file per check (N = 2, one state, one output, one input; or two inputs), the message word for word.

SMALL = Dims(N=2, n=1, l=1, m=1, dt=0.5)
GOOD = "t,y,x1,u\n0,1,2,3\n1,4,5,6\n2,7,8,\n"
CSV_REFUSALS = {  # case: (the file's bytes, the dimensions, the message after "{path}: ")
    "not UTF-8": (b"t,y\n\xff\xfe\n", SMALL, "not a CSV file (not UTF-8 text)"),
    "binary": (b"t,y\n\0\n", SMALL, "not a CSV file (binary data)"),
    "csv.Error": (
        b"t,y,x1\n" + b"5" * 200_000 + b",1,2\n",
        SMALL,
        "not a CSV file this package reads (line 2: field larger than field limit (131072))",
    ),
    "empty": (b"", SMALL, "empty; expected a header and 3 rows (t = 0 .. 2)"),
    "blank lines only": (b"\n , \n\n", SMALL, "empty; expected a header and 3 rows (t = 0 .. 2)"),
    "a column twice": (b"t,y,y,x1\n", SMALL, "column 'y' given twice"),
    "unknown column": (
        b"t,y,x1,w\n",
        SMALL,
        "unknown column 'w'; this campaign (n=1, l=1, m=1) reads the columns t, y, x1, u (the u columns optional)",
    ),
    "no column": (b"t,y\n", SMALL, "no column 'x1'; this campaign (n=1, l=1, m=1) needs t, y, x1"),
    "some of the inputs": (
        b"t,y,x1,u2\n",
        Dims(N=2, n=1, l=2, m=1, dt=0.5),
        "the applied input has columns u2; expected all of u1, u2 or none",
    ),
    "too few rows": (b"t,y,x1\n0,1,2\n1,4,5\n", SMALL, "2 samples; expected 3 rows (t = 0 .. 2, N = 2)"),
    "too many rows": (
        b"t,y,x1\n" + b"0,1,2\n" * 9,
        SMALL,
        "more than 3 samples; expected 3 rows (t = 0 .. 2, N = 2)",
    ),
    "a row's fields": (b"t,y,x1\n0,1,2\n\n1,4\n2,7,8\n", SMALL, "row 4 has 2 fields, the header 3"),
    "an empty cell": (b"t,y,x1\n0,1,2\n1, ,5\n2,7,8\n", SMALL, "row 3, column 'y' is empty"),
    "an empty input": (GOOD.replace("6", "").encode(), SMALL, "row 3, column 'u' is empty"),
    "the last input": (
        GOOD.replace("8,", "8,9").encode(),
        SMALL,
        "row 4 (t = 2), column 'u': the applied input has samples t = 0 .. 1; leave the last row's empty",
    ),
    "not a number": (
        GOOD.replace("5", "x" * 50).encode(),
        SMALL,
        f"row 3, column 'x1': {'x' * 40!r} is not a number",
    ),
    "not finite": (GOOD.replace("5", " Inf ").encode(), SMALL, "row 3, column 'x1': 'Inf' is not finite"),
    "t out of order": (
        b"t,y,x1\r\n0,1,2\r\n2,4,5\r\n1,7,8\r\n",
        SMALL,
        "row 3: t = 2; expected the sample indices t = 0, 1, .., 2 in order",
    ),
}


@pytest.mark.parametrize("case", CSV_REFUSALS, ids=list(CSV_REFUSALS))
def test_each_check_of_the_csv_reader_says_what_it_found(case, tmp_path):
    data, dims, message = CSV_REFUSALS[case]
    path = tmp_path / "trial.csv"
    path.write_bytes(data)
    with pytest.raises(MeasurementError) as exc:
        read_csv(path, dims)
    assert str(exc.value) == f"{path}: {message}"


def test_what_the_csv_reader_refuses_before_reading_a_row(tmp_path, monkeypatch):
    with pytest.raises(MeasurementError) as exc:
        read_csv(tmp_path, SMALL)
    assert str(exc.value) == f"{tmp_path}: a directory, not a regular file"
    with pytest.raises(MeasurementError) as exc:
        read_csv(tmp_path / "none.csv", SMALL)
    assert str(exc.value) == f"{tmp_path / 'none.csv'}: cannot read it (No such file or directory)"

    def unreadable(path):
        raise OSError("no strerror")

    monkeypatch.setattr("pipeline.store.measurements.read_regular", unreadable)
    with pytest.raises(MeasurementError) as exc:
        read_csv(tmp_path / "any.csv", SMALL)
    assert str(exc.value) == f"{tmp_path / 'any.csv'}: cannot read it (no strerror)"


def test_what_the_csv_reader_reads(tmp_path):
    path = tmp_path / "trial.csv"
    path.write_bytes(b"\xef\xbb\xbf u , x1,t ,y\r\n\r\n3,2,0,1\r\n6,5,1,4\r\n,8,2,7\r\n")  # a BOM, blank lines, CRLF
    got = read_csv(path, SMALL)
    assert got.y.tolist() == [[1], [4], [7]] and got.x.tolist() == [[2], [5], [8]] and got.u.tolist() == [[3], [6]]
    assert (got.path, got.format, got.t_start, got.t_end, got.messages) == (path.resolve(), "csv", 0.0, 1.0, 3)
    assert got.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    path.write_text("t,y\n0,1\n1,4\n2,7\n")
    got = read_csv(path, Dims(N=2, n=0, l=1, m=1, dt=0.5))
    assert got.u is None and got.x.shape == (3, 0) and got.y.tolist() == [[1], [4], [7]]
