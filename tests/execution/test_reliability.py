"""Reliability: crash and resume, damaged logs, bad input, divergence, determinism (docs/reliability.md)."""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline import LOG_FORMAT_VERSION
from pipeline.audit.check import check, compare_runs
from pipeline.cli import main
from pipeline.config import config_from_params, read_yaml
from pipeline.errors import ConfigError, LogError
from pipeline.store.log import MAGIC, read_log
from tests.helpers import ROOT, run_cli, small_config

CRASH = [
    "--set",
    "plant.name=tests.support.killing_plant:KillingPlant",
    "--set",
    "trials=4",
    "--set",
    "N=10",
    "--no-progress",
    "--log-only",
]


def snapshot(directory: Path) -> dict[str, bytes]:
    return {str(p.relative_to(directory)): p.read_bytes() for p in sorted(directory.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("reference") / "run"
    done = run_cli("run", "--out", str(out), *CRASH)
    assert done.returncode == 0, done.stderr
    return out


# refuse_misdeclared_plant calls step once; then N = 10 steps per trial, 4 trials per design, designs in order
# poilc, ptype, ddoilc, ddpilc.  (kill steps, complete trials of each design left on disk)
KILLS = {
    "mid-trial": ([1 + 2 * 10 + 5], {"poilc": 2}),
    "between-trials": ([1 + 3 * 10 + 1], {"poilc": 3}),
    "between-designs": ([1 + 4 * 10 + 1], {"poilc": 4, "ptype": 0}),
    "last-design": ([1 + 12 * 10 + 15], {"ddpilc": 1}),
    "killed-again-while-resuming": ([1 + 10 + 3, 1 + 4 * 10 + 25], {"poilc": 1}),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", KILLS, ids=list(KILLS))
def test_sigkill_then_resume_equals_an_uninterrupted_run(case, reference, tmp_path):
    steps, left = KILLS[case]
    out = tmp_path / "run"
    first = run_cli("run", "--out", str(out), *CRASH, env=dict(POILC_KILL_AT_STEP=str(steps[0])))
    assert first.returncode == -signal.SIGKILL
    for design, trials in left.items():  # every completed trial is readable, nothing more
        log = read_log(out / f"{design}.mcap")
        assert len(log.trials) == trials and all(r.trial.trial == k for k, r in enumerate(log.trials))
    analysed = run_cli("analyse", str(out))
    assert analysed.returncode == 2 and "--resume" in analysed.stderr and "Traceback" not in analysed.stderr
    assert main(["check", str(out), "-q"]) == 1
    for step in steps[1:]:  # a resume killed in its turn
        again = run_cli("run", "--out", str(out), "--resume", *CRASH, env=dict(POILC_KILL_AT_STEP=str(step)))
        assert again.returncode == -signal.SIGKILL
    resumed = run_cli("run", "--out", str(out), "--resume", *CRASH)
    assert resumed.returncode == 0, resumed.stderr
    findings = compare_runs(out, reference)
    assert [f.level for f in findings] == ["ok"] * 4, findings
    assert all("identical bit for bit" in f.message for f in findings)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "complete" and len(manifest["resumed"]) == len(steps)
    assert [f for f in check(out) if f.level == "problem"] == []


def test_resume_refuses_other_parameters_and_changes_nothing(reference, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(reference, run)
    before = snapshot(run)
    argv = ["run", "--out", str(run), "--resume", *CRASH, "--set", "trials=5", "--set", "poilc.gamma=0.9"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "poilc.gamma (run: 0.99, now: 0.9)" in err[0] and "trials (run: 4, now: 5)" in err[0]
    assert snapshot(run) == before
    assert main(["run", "--out", str(tmp_path / "nothing"), "--resume", *CRASH]) == 2
    assert "no run to resume" in capsys.readouterr().err


def test_resume_of_a_complete_run_runs_nothing(reference, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(reference, run)
    logs = {p.name: p.read_bytes() for p in run.glob("*.mcap")}
    assert main(["run", "--out", str(run), "--resume", *CRASH]) == 0
    assert {p.name: p.read_bytes() for p in run.glob("*.mcap")} == logs


# ---------------------------------------------------------------------------- damaged logs


@pytest.fixture(scope="module")
def small_log(tmp_path_factory):
    out = tmp_path_factory.mktemp("small") / "run"
    config, source = small_config(out, "designs=[ptype]", "N=5", "trials=3")
    from pipeline.execution.trials import run

    run(config, source, show_progress=False)
    return out / "ptype.mcap"


def record_ends(data: bytes, with_start: bool = False) -> list[tuple[int, int]]:
    """(opcode, end offset) (or (opcode, start, end)) of every record after the leading magic."""
    out, pos = [], len(MAGIC)
    while pos + 9 <= len(data) - len(MAGIC) or (pos + 9 <= len(data) and data[pos] == 0x02):
        opcode, length = struct.unpack("<BQ", data[pos : pos + 9])
        out.append((opcode, pos, pos + 9 + length) if with_start else (opcode, pos + 9 + length))
        pos += 9 + length
        if opcode == 0x02:  # footer
            break
    return out


def test_truncation_at_every_record_boundary_and_random_offsets(small_log, tmp_path):
    data = small_log.read_bytes()
    original = read_log(small_log).trials
    records = record_ends(data)
    chunk_ends = [end for opcode, end in records if opcode == 0x06]  # one chunk per trial
    assert len(chunk_ends) == len(original) == 3
    cuts = sorted(
        {
            0,
            1,
            7,
            8,
            *(e for _, e in records),
            *(e - 1 for _, e in records),
            *(e + 1 for _, e in records),
            *random.Random(0).sample(range(len(data)), 200),
        }
    )
    path = tmp_path / "ptype.mcap"
    for cut in cuts:
        if cut >= len(data):
            continue
        path.write_bytes(data[:cut])
        log = read_log(path, "ptype")  # a cut file is never an error, only an early end
        expected = sum(end <= cut for end in chunk_ends)
        assert len(log.trials) == expected, cut
        assert log.incomplete, cut
        for got, want in zip(log.trials, original[: len(log.trials)], strict=True):  # the trials before the cut
            assert (got.trial, got.model, got.gain, got.input) == (want.trial, want.model, want.gain, want.input)


def test_single_byte_flips_are_reported_never_misread(small_log, tmp_path):
    data = small_log.read_bytes()
    original = read_log(small_log).trials
    path = tmp_path / "ptype.mcap"
    offsets = sorted({*range(0, len(data), 3), *(e - 1 for _, e in record_ends(data))})
    errors = 0
    for i in offsets:
        flipped = bytearray(data)
        flipped[i] ^= 0x10
        path.write_bytes(bytes(flipped))
        try:
            log = read_log(path, "ptype")
        except LogError as exc:
            assert str(path) in str(exc) and "design 'ptype'" in str(exc) and "complete trial" in str(exc)
            errors += 1
            continue
        # not an error: only the closing bytes, read as a file that was not finished; every trial intact
        assert log.incomplete and i >= len(data) - 40, i
        assert [(r.trial, r.model, r.gain, r.input) for r in log.trials] == [
            (r.trial, r.model, r.gain, r.input) for r in original
        ]
    assert errors > 0.95 * len(offsets)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.binary(max_size=600), st.booleans())
def test_arbitrary_bytes_give_only_log_errors(tmp_path, data, with_magic):
    path = tmp_path / "any.mcap"
    path.write_bytes((MAGIC if with_magic else b"") + data)
    try:
        log = read_log(path, "any")
    except LogError:
        return
    assert log.trials == [] and log.incomplete


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.text(max_size=200))
def test_arbitrary_parameter_files_give_only_config_errors(tmp_path, text):
    path = tmp_path / "params.yaml"
    path.write_text(text)
    try:
        data = read_yaml(path)
        config_from_params(data, str(path))
    except ConfigError:
        pass


KEYS = [
    "seed",
    "trials",
    "N",
    "designs",
    "out",
    "plant",
    "plant.name",
    "plant.x0",
    "plant.bound",
    "reference.name",
    "initial_input.low",
    "poilc.gamma",
    "poilc.Q",
    "poilc.lifting.n_centers",
    "poilc.window",
    "ptype.alpha",
    "ddoilc.lambda",
    "ddpilc.Gamma0",
    "ddpilc.m",
    "nonsense",
    "poilc.nonsense",
]
VALUES = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**6), 10**6)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner, max_size=3),
    max_leaves=6,
)


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(st.sampled_from(KEYS), VALUES, max_size=4))
def test_arbitrary_parameter_values_give_only_config_errors(assignments):
    data: dict = {}
    for key, value in assignments.items():
        node = data
        *parents, last = key.split(".")
        for part in parents:
            node = node.setdefault(part, {}) if isinstance(node.get(part, {}), dict) else {}
        node[last] = value
    try:
        config_from_params(data, "params")
    except ConfigError:
        pass


def damaged_copy(run: Path, tmp_path: Path, how: str) -> Path:
    copy = tmp_path / how
    shutil.copytree(run, copy)
    for cache in copy.glob("*.cache.npz"):  # whether an earlier test analysed the shared run or not: none
        cache.unlink()
    log = copy / "poilc.mcap"
    data = log.read_bytes()
    chunks = [(start, end) for opcode, start, end in record_ends(data, with_start=True) if opcode == 0x06]
    if how == "truncated":
        log.write_bytes(data[: chunks[3][0] + 40])  # trials 0-2 whole, the file ends inside trial 3's chunk
    else:
        flipped = bytearray(data)
        flipped[(chunks[2][0] + chunks[2][1]) // 2] ^= 0x01  # inside trial 2's chunk
        log.write_bytes(bytes(flipped))
    return copy


@pytest.mark.parametrize("how, last", [("truncated", "last complete trial 2"), ("corrupted", "last complete trial 1")])
def test_every_command_reports_a_damaged_log_and_changes_nothing(small_run, tmp_path, capsys, how, last):
    run = damaged_copy(small_run, tmp_path, how)
    before = snapshot(run)
    commands = [
        ["analyse", str(run)],
        ["figures", str(run)],
        ["view", str(run)],
        ["replay", str(run)],
        ["stage", "design", str(run), "--design", "poilc", "--trial", "0"],
    ]
    if how == "corrupted":  # a cut file is what --resume is for; a corrupted one it refuses
        commands.append(["run", "--out", str(run), "--resume", "--set", "trials=4"])
    for argv in commands:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and str(run / "poilc.mcap") in err[0] and "design 'poilc'" in err[0] and last in err[0], (
            argv,
            err,
        )
    assert snapshot(run) == before
    assert main(["check", str(run)]) == 1
    out = capsys.readouterr().out
    assert "problem: " + str(run / "poilc.mcap") in out and last in out


def test_check_of_a_healthy_run_and_of_a_run_made_elsewhere(small_run, tmp_path, capsys):
    assert main(["check", str(small_run)]) == 0
    assert "check: 0 problem(s)" in capsys.readouterr().out
    other = tmp_path / "other"
    shutil.copytree(small_run, other)
    manifest = json.loads((other / "manifest.json").read_text())
    manifest["fingerprint"]["digest"] = "0" * 64
    (other / "manifest.json").write_text(json.dumps(manifest))
    assert main(["check", str(small_run), "--against", str(other)]) == 0
    out = capsys.readouterr().out
    assert "warning: " in out and "different environments" in out and "identical bit for bit" in out


def test_an_incompatible_format_version_is_refused_and_nothing_changes(small_run, tmp_path, capsys):
    old = tmp_path / "old"
    shutil.copytree(small_run, old)
    manifest = json.loads((old / "manifest.json").read_text())
    manifest["format_version"] = 1
    (old / "manifest.json").write_text(json.dumps(manifest))
    before = snapshot(old)
    for argv in (
        ["analyse", str(old)],
        ["figures", str(old)],
        ["replay", str(old)],
        ["run", "--out", str(old), "--resume", "--set", "trials=4"],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert "format version 1" in err and f"reads version {LOG_FORMAT_VERSION}" in err, err
    assert snapshot(old) == before


def test_an_unwritable_output_path_is_refused(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    assert main(["run", "--out", str(blocker / "run"), "--set", "trials=1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(blocker / "run") in err[0]
    assert blocker.read_text() == "not a directory"


# ---------------------------------------------------------------------------- divergence and bad models


class NanPlant:
    """A plant whose state becomes NaN on trial 2, sample 3."""

    n, l, m = 1, 1, 1
    has_jacobians = True  # no finite differences: step() is called once per sample

    def __init__(self):
        self.calls = 0

    def step(self, x, u):
        self.calls += 1  # one call checks the plant, then 10 per trial
        return np.array([np.nan]) if self.calls == 1 + 2 * 10 + 3 else 0.5 * x + u

    def output(self, x):
        return x

    def jacobians(self, x, u):
        return np.array([[0.5]]), np.array([[1.0]])

    def output_jacobian(self, x):
        return np.array([[1.0]])


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["plant.name=tests.execution.test_reliability:NanPlant", "designs=[ptype]"], "design 'ptype': trial 2: "),
        (["poilc.max_spectral_radius=0.5"], "design 'poilc': trial 0: "),
        (["poilc.solver=iteration", "poilc.max_iterations=2"], "design 'poilc': trial 0: "),
    ],
    ids=["non-finite state", "bad model", "riccati fails"],
)
def test_a_failing_design_is_named_and_the_others_complete(tmp_path, capsys, overrides, message):
    out = tmp_path / "fail"
    argv = ["run", "--out", str(out), "--no-progress", "--log-only", "--set", "trials=4", "--set", "N=10"]
    for o in overrides:
        argv += ["--set", o]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    manifest = json.loads((out / "manifest.json").read_text())
    failed = {d: v for d, v in manifest["designs"].items() if v["status"] == "failed"}
    assert len(failed) == 1 and manifest["status"] == "failed"
    ((name, entry),) = failed.items()
    assert message.split(": ", 1)[1] in entry["error"]
    assert len(read_log(out / f"{name}.mcap").trials) == entry["trials_completed"]
    assert all(v["status"] == "complete" for d, v in manifest["designs"].items() if d != name)
    assert main(["check", str(out), "-q"]) == 0  # a failed design is a consistent run
    assert main(["analyse", str(out)]) == 0  # and its trials can be analysed


def test_non_finite_sample_is_named(tmp_path, capsys):
    out = tmp_path / "nan"
    assert (
        main(
            [
                "run",
                "--out",
                str(out),
                "--log-only",
                "--set",
                "plant.name=tests.execution.test_reliability:NanPlant",
                "--set",
                "designs=[ptype]",
                "--set",
                "trials=4",
                "--set",
                "N=10",
            ]
        )
        == 1
    )
    err = capsys.readouterr().err
    assert "design 'ptype': trial 2: " in err and "not finite" in err and "t=3" in err, err


# ---------------------------------------------------------------------------- determinism


@pytest.mark.slow
def test_fresh_processes_give_identical_logs(tmp_path):
    args = ["--set", "trials=3", "--set", "N=10", "--no-progress", "--log-only"]
    env_a = dict(sorted(os.environ.items()))
    env_b = dict(sorted(os.environ.items(), reverse=True))

    def fresh(out: Path, cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess:
        # the environment's order is part of what differs, so it is built here, not by run_cli
        command = [sys.executable, "-m", "pipeline", "run", "--out", str(out), *args]
        return subprocess.run(command, capture_output=True, text=True, cwd=cwd, env=env, timeout=600)

    a = fresh(tmp_path / "a", ROOT, {**env_a, "PYTHONPATH": str(ROOT), "PYTHONHASHSEED": "1"})
    (tmp_path / "elsewhere").mkdir()
    b = fresh(tmp_path / "b", tmp_path / "elsewhere", {**env_b, "PYTHONPATH": str(ROOT), "PYTHONHASHSEED": "12345"})
    assert a.returncode == 0 and b.returncode == 0, a.stderr + b.stderr
    findings = compare_runs(tmp_path / "a", tmp_path / "b")
    assert [f.level for f in findings] == ["ok"] * 4, findings


# ---------------------------------------------------- logs of other runs, damaged manifests, pipes, bounds


def test_a_log_of_another_run_or_design_is_refused(small_run, tmp_path, capsys):
    run = tmp_path / "mixed"
    shutil.copytree(small_run, run)
    shutil.copy(run / "ddpilc.mcap", run / "poilc.mcap")
    for argv in (["analyse", str(run)], ["replay", str(run)], ["figures", str(run)]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "not the log of design 'poilc'" in err[0] and "design 'ddpilc'" in err[0], err


def test_resume_repairs_a_finished_log_that_lost_its_summary(reference, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(reference, run)
    data = (run / "ptype.mcap").read_bytes()
    (run / "ptype.mcap").write_bytes(data[:-100])  # the footer and part of the summary gone
    assert main(["analyse", str(run)]) == 2
    assert main(["run", "--out", str(run), "--resume", *CRASH]) == 0
    assert [f.level for f in compare_runs(run, reference) if f.level != "ok"] == []
    assert read_log(run / "ptype.mcap").incomplete is None


def test_input_files_are_fingerprinted_for_resume_and_replay(tmp_path, capsys):
    centers = tmp_path / "centers.npy"
    np.save(centers, np.random.default_rng(3).uniform(-1, 1, (10, 2)))
    out = tmp_path / "run"
    args = [
        "--out",
        str(out),
        "--set",
        "designs=[poilc]",
        "--set",
        "trials=3",
        "--set",
        "N=10",
        "--log-only",
        "--set",
        f"poilc.lifting.centers_file={centers}",
    ]
    assert main(["run", *args]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["inputs"]["poilc.lifting.centers_file"]["path"] == str(centers.resolve())
    np.save(centers, np.zeros((10, 2)))  # the file changes after the run
    assert main(["replay", str(out)]) == 2
    assert "poilc.lifting.centers_file" in capsys.readouterr().err
    assert main(["run", *args, "--resume"]) == 2
    assert "changed since the run" in capsys.readouterr().err


@pytest.mark.parametrize("designs", [{"poilc": 5}, {"poilc": {"status": "complete", "log": "../../etc/passwd"}}])
def test_malformed_manifests_are_reported_in_one_line(small_run, tmp_path, capsys, designs):
    run = tmp_path / "bad"
    shutil.copytree(small_run, run)
    manifest = json.loads((run / "manifest.json").read_text())
    manifest["designs"] = designs
    (run / "manifest.json").write_text(json.dumps(manifest))
    for argv in (["analyse", str(run)], ["replay", str(run)], ["view", str(run)]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "designs.poilc" in err[0], err
    assert main(["check", str(run)]) == 1
    assert "problem: " in capsys.readouterr().out


def test_a_directory_left_by_a_run_killed_before_its_manifest_is_reused(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    tmp = out / ".manifest.json.4242.0123abcd.tmp"  # as pipeline.store.atomic.temporary_name names it
    tmp.write_text("{")
    (out / ".lock").write_text("4242")
    assert (
        main(["run", "--out", str(out), "--set", "designs=[ptype]", "--set", "trials=2", "--set", "N=5", "--log-only"])
        == 0
    )
    assert not tmp.exists()


def test_a_run_directory_in_use_is_refused(reference, tmp_path, capsys):
    import fcntl

    run = tmp_path / "run"
    shutil.copytree(reference, run)
    with open(run / ".lock", "w") as f:
        f.write("12345")
        f.flush()
        fcntl.flock(f, fcntl.LOCK_EX)  # another process is running there
        for extra in (["--resume"], ["--force"]):
            assert main(["run", "--out", str(run), *CRASH, *extra]) == 2
            assert "another run or sweep is writing there now (pid 12345)" in capsys.readouterr().err
    assert main(["run", "--out", str(run), *CRASH, "--resume"]) == 0  # the lock released: it goes on
    assert not (run / ".lock").exists()


def test_one_trial_leaves_the_decay_rate_undetermined(tmp_path, capsys):
    out = tmp_path / "one"
    assert (
        main(
            [
                "run",
                "--out",
                str(out),
                "--set",
                "designs=[ptype]",
                "--set",
                "N=4",
                "--set",
                "trials=1",
                "--no-figures",
                "--no-view",
            ]
        )
        == 0
    )
    capsys.readouterr()
    assert main(["analyse", str(out), "--bounds"]) == 0
    report = capsys.readouterr().out
    assert "n/a    (42) fitted" in report and "FAILS  (42)" not in report


@pytest.mark.slow
def test_a_closed_pipe_is_not_an_error(small_run):
    done = subprocess.run(
        f"{sys.executable} -m pipeline analyse {small_run} --format json | head -c 10",
        shell=True,
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert done.stdout.startswith("[{") and "error" not in done.stderr


def test_resume_refuses_a_log_of_another_design(reference, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(reference, run)
    shutil.copy(run / "ddpilc.mcap", run / "ptype.mcap")
    manifest = json.loads((run / "manifest.json").read_text())
    manifest["designs"]["ptype"]["status"] = "running"
    (run / "manifest.json").write_text(json.dumps(manifest))
    before = snapshot(run)
    assert main(["run", "--out", str(run), "--resume", *CRASH]) == 2
    assert "not the log of design 'ptype'" in capsys.readouterr().err
    assert snapshot(run) == before


def test_an_infinite_bound_is_refused(tmp_path, capsys):
    """A bound must be finite (the manifest is strict JSON); non-finite states are caught whatever the bound."""
    assert main(["run", "--out", str(tmp_path / "inf"), "--set", "plant.bound=.inf"]) == 2
    assert "plant.bound" in capsys.readouterr().err
    assert not (tmp_path / "inf").exists()


def test_stage_errors_survive_a_trip_between_processes():
    import pickle

    from stages.errors import DivergenceError, ParameterError

    for error in (DivergenceError(3, 7, "state is not finite"), ParameterError("poilc.Q", "a ragged list", "a matrix")):
        back = pickle.loads(pickle.dumps(error))
        assert type(back) is type(error) and str(back) == str(error) and back.__dict__ == error.__dict__


def _processes_of(out: Path) -> list[int]:
    """Processes whose command line names ``out`` (a run and its forked helpers)."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if str(out).encode() in (entry / "cmdline").read_bytes():
                    found.append(int(entry.name))
            except OSError:
                pass
    return found


def _text(path: Path) -> str:
    try:
        return path.read_text()
    except OSError:
        return ""


def _gone(out: Path, within: float) -> bool:
    deadline = time.monotonic() + within
    while _processes_of(out) and time.monotonic() < deadline:
        time.sleep(0.1)
    return not _processes_of(out)


@pytest.mark.slow
@pytest.mark.skipif(
    not sys.platform.startswith("linux") or len(os.sched_getaffinity(0)) < 2,
    reason="the run's helper processes are forked on Linux with two cores",
)
@pytest.mark.parametrize(
    "sig, phase",
    [
        (signal.SIGINT, "trials"),
        (signal.SIGINT, "analysis"),
        (signal.SIGINT, "figures"),
        (signal.SIGTERM, "trials"),
        (signal.SIGTERM, "figures"),
        (signal.SIGKILL, "analysis"),
    ],
)
def test_an_interrupted_or_killed_run_leaves_no_helper_process_behind(sig, phase, tmp_path):
    """Ctrl-C (SIGINT to the run) during the trials, the analysis or the figures: exit 130, the
    helpers are closed and no temporary file is left; SIGTERM (kill, systemd, docker, timeout) the
    same, with exit 143; SIGKILL: the helpers notice their parent is
    gone and exit by themselves.  The signal is sent once the run is seen in that phase (the third
    log started; every design ended; the tables written), and the run must not have finished."""
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "pipeline", "run", "--out", str(out), "--no-progress"],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    # "trials": once the third design has started, when the run's lazy imports are done (a SIGINT inside
    # an import can be swallowed by importlib's own clean-up: a limit in docs/reliability.md)
    reached = {
        "trials": lambda: (out / "ddoilc.mcap").is_file(),
        "analysis": lambda: '"status": "complete"' in _text(out / "manifest.json"),
        "figures": lambda: (out / "metrics.parquet").is_file(),
    }[phase]
    deadline = time.monotonic() + 120
    while not reached() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    assert proc.poll() is None, f"the run ended before its {phase} were seen"
    helpers = [pid for pid in _processes_of(out) if pid != proc.pid]
    assert len(helpers) == 2, helpers  # the two helpers are there to be closed
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    if sig in (signal.SIGINT, signal.SIGTERM):
        assert proc.returncode == (130 if sig == signal.SIGINT else 143), err
        assert "Traceback" not in err and err.endswith("interrupted\n" if sig == signal.SIGINT else "terminated\n")
    else:
        assert proc.returncode == -signal.SIGKILL
    assert _gone(out, within=30), _processes_of(out)
    if sig != signal.SIGKILL:
        assert not [p for p in out.rglob("*.tmp")], sorted(out.rglob("*"))
