"""Parallel work gives the same results as sequential work."""

from __future__ import annotations

import os
import threading
from pathlib import Path

import pytest

from pipeline import resources as cores
from pipeline.analysis.tables import analyse
from pipeline.errors import PipelineWarning
from pipeline.execution import helper_processes as hp
from tests.helpers import ROOT, cli_env


def square(x):
    return x * x, os.getpid()


def test_map_ordered_keeps_the_order_and_uses_other_processes(monkeypatch):
    monkeypatch.setenv(cores.WORKERS_ENV, "2")
    results = cores.map_ordered(square, [(i,) for i in range(6)])
    assert [r for r, _ in results] == [i * i for i in range(6)]
    if cores.workers(6) > 1:
        assert {pid for _, pid in results} != {os.getpid()}


def test_one_worker_runs_here(monkeypatch):
    monkeypatch.setenv(cores.WORKERS_ENV, "1")
    assert {pid for _, pid in cores.map_ordered(square, [(1,), (2,)])} == {os.getpid()}


def test_analysis_tables_are_the_same_in_parallel(small_run, monkeypatch):
    monkeypatch.setenv(cores.WORKERS_ENV, "1")
    one = analyse(small_run)
    monkeypatch.setenv(cores.WORKERS_ENV, "2")
    two = analyse(small_run)
    for name in ("metrics", "samples", "bounds"):
        assert getattr(one, name).equals(getattr(two, name)), name


def test_errors_in_a_worker_reach_the_caller(monkeypatch):
    monkeypatch.setenv(cores.WORKERS_ENV, "2")
    with pytest.raises(ZeroDivisionError):
        cores.map_ordered(divmod, [(1, 1), (1, 0)])


def test_blas_threads_policy(monkeypatch):
    monkeypatch.delenv(cores.BLAS_AUTO_ENV, raising=False)
    for variable in cores.BLAS_THREAD_VARIABLES:
        monkeypatch.delenv(variable, raising=False)
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    assert cores.blas_threads(5000) is None  # the user's (or the environment's) setting is kept
    assert cores.blas_threads(50) is None
    monkeypatch.setenv(cores.BLAS_AUTO_ENV, "1")  # the command line chose (and set a variable itself)
    assert cores.blas_threads(50) == 1
    assert cores.blas_threads(cores.BLAS_THREADS_FROM) == cores.cores()
    monkeypatch.delenv(cores.BLAS_AUTO_ENV)
    monkeypatch.delenv("OMP_NUM_THREADS")  # the Python API in a program that set nothing: the commands' policy
    assert cores.blas_threads(50) == 1
    assert cores.blas_threads(cores.BLAS_THREADS_FROM - 1) == 1
    assert cores.blas_threads(cores.BLAS_THREADS_FROM) == cores.cores()


# ----------------------------------------------------------------------------- helpers (pipeline.execution.helper_processes, postrun)


class Unpicklable(Exception):
    def __init__(self, a, b):  # pickling rebuilds it from one argument: fails
        super().__init__(f"{a} {b}")
        # and a lock, which no pickler takes: tblib's (which distributed installs for every exception
        # class when it is imported, e.g. by a sweep run earlier in this worker, and which a forked
        # helper inherits) rebuilds an exception without calling __init__, but pickles its attributes
        self.lock = threading.Lock()


def raise_unpicklable():
    raise Unpicklable(1, 2)


def interrupt_myself():
    import signal

    os.kill(os.getpid(), signal.SIGINT)
    return "still here"


def test_a_helper_runs_jobs_in_order_in_another_process():
    helper = hp.Helper("test helper")
    try:
        helper.submit(os.getpid)
        helper.submit(divmod, 7, 2)
        assert helper.pending == 2
        assert helper.result() != os.getpid()
        assert helper.result() == (3, 1)
        assert helper.pending == 0
    finally:
        helper.close()


def test_a_helpers_errors_reach_the_caller_and_it_goes_on():
    helper = hp.Helper("test helper")
    try:
        helper.submit(divmod, 1, 0)
        helper.submit(raise_unpicklable)
        helper.submit(interrupt_myself)  # Ctrl-C is for the parent: the helper ignores SIGINT
        helper.submit(divmod, 4, 2)
        with pytest.raises(ZeroDivisionError):
            helper.result()
        with pytest.raises(RuntimeError, match="Unpicklable: 1 2"):
            helper.result()
        assert helper.result() == "still here"
        assert helper.result() == (2, 0)
    finally:
        helper.close()


def test_a_helper_that_dies_is_reported_not_waited_for():
    helper = hp.Helper("test helper")
    try:
        helper.submit(os._exit, 3)
        with pytest.raises(hp.HelperDied, match="test helper process ended \\(exit code 3\\)"):
            helper.result()
        with pytest.raises(hp.HelperDied):  # and again, not a hang
            helper.result()
    finally:
        helper.close()


def test_closing_a_busy_helper_stops_it():
    import time

    helper = hp.Helper("test helper")
    helper.submit(time.sleep, 60)
    start = time.monotonic()
    helper.close()
    assert time.monotonic() - start < 10
    assert not helper._process.is_alive()


class BreaksWhenRebuilt:
    def __reduce__(self):
        return (_raise_oserror, ())


def _raise_oserror():
    raise OSError("cannot rebuild")


def give_breaks_when_rebuilt():
    return BreaksWhenRebuilt()


def fail_deep_inside():
    def inner():
        raise ValueError("from inside the helper")

    inner()


def write_slowly(path):
    import time

    from pipeline.store.atomic import atomic_path

    with atomic_path(Path(path)) as tmp:
        tmp.write_text("partial")
        time.sleep(60)


def test_a_helpers_exception_carries_its_traceback():
    helper = hp.Helper("test helper")
    try:
        helper.submit(fail_deep_inside)
        with pytest.raises(ValueError, match="from inside the helper") as err:
            helper.result()
        assert isinstance(err.value.__cause__, hp.RemoteTraceback)
        assert "in inner" in str(err.value.__cause__) and "fail_deep_inside" in str(err.value.__cause__)
    finally:
        helper.close()


def test_a_result_that_cannot_be_rebuilt_here_does_not_stop_the_helper():
    helper = hp.Helper("test helper")
    try:
        helper.submit(give_breaks_when_rebuilt)
        helper.submit(divmod, 9, 4)
        with pytest.raises(RuntimeError, match="result: OSError: cannot rebuild"):
            helper.result()
        assert helper.result() == (2, 1)
    finally:
        helper.close()


def test_closing_removes_what_a_job_cut_short_was_writing(tmp_path):
    import time

    helper = hp.Helper("test helper")
    target = tmp_path / "out.txt"
    helper.submit(write_slowly, str(target))
    deadline = time.monotonic() + 30
    while not list(tmp_path.iterdir()) and time.monotonic() < deadline:  # the temporary file appears
        time.sleep(0.05)
    assert list(tmp_path.iterdir())
    helper.close()
    assert list(tmp_path.iterdir()) == []  # SIGTERM ran the job's clean-up


def test_a_helper_never_given_a_job_is_closed_at_once():
    import time

    helper = hp.Helper("test helper", warm=("tests.support.slow_module",))  # importing for a minute
    start = time.monotonic()
    helper.close()
    assert time.monotonic() - start < 2 and not helper._process.is_alive()


def test_fork_is_safe_only_before_polars_or_threads():
    import subprocess
    import sys

    code = (
        "import threading\nfrom pipeline.execution.helper_processes import fork_is_safe\nprint(fork_is_safe())\n"
        "e = threading.Event(); t = threading.Thread(target=e.wait); t.start()\n"
        "print(fork_is_safe()); e.set(); t.join()\n"
        "print(fork_is_safe())\nimport polars\nprint(fork_is_safe())\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert done.stdout.split() == ["True", "False", "True", "False"], done.stderr


def test_analyses_in_helpers_give_the_tables_of_analyse(small_run):
    """The analysis jobs of a run's helpers (numpy only, so safe to fork here) assemble into the
    tables of ``analyse``."""
    from pipeline.execution.postrun import _Helpers

    helpers = _Helpers(small_run, hp.Helper("first"), hp.Helper("second"))
    try:
        helpers.analyse("ptype")  # as the runner reports designs; the others are started by tables()
        tables = helpers.tables(small_run)
    finally:
        helpers.close()
    reference = analyse(small_run)
    for name in ("metrics", "samples", "bounds"):
        assert getattr(tables, name).equals(getattr(reference, name)), name


@pytest.mark.slow
def test_a_run_whose_helper_died_is_finished_here_with_a_warning(small_run, tmp_path):
    """derive_outputs with a helper killed (say, out of memory): a warning, then the tables, figures
    and timeline are made in this process, the same as without helpers."""
    import shutil

    from pipeline.execution.postrun import _Helpers, derive_outputs

    run_dir = tmp_path / "run"
    shutil.copytree(small_run, run_dir, ignore=shutil.ignore_patterns("*.parquet", "figures", "run.rrd"))
    helpers = _Helpers(run_dir, hp.Helper("first helper"), hp.Helper("second helper"))
    try:
        helpers.first.submit(os._exit, 9)
        with pytest.raises(hp.HelperDied):
            helpers.first.result()
        helpers.analyse("poilc")  # goes to the second, still alive
        helpers.analyse("ptype")  # to the dead one: noticed here or when its result is asked for
        with pytest.warns(PipelineWarning) as warned:
            tables = derive_outputs(run_dir, helpers=helpers)
    finally:
        helpers.close()
    messages = [str(w.message) for w in warned if w.category is PipelineWarning]
    assert any(
        m.startswith("the first helper process ended (exit code 9)") and "in this process instead" in m
        for m in messages
    ), messages
    reference = analyse(small_run)
    for name in ("metrics", "samples", "bounds"):
        assert getattr(tables, name).equals(getattr(reference, name)), name
    assert len(list((run_dir / "figures").glob("*.png"))) == 6 and (run_dir / "run.rrd").is_file()


# ----------------------------------------------------------------------------- BLAS threads of large lifted matrices


needs_two_cores = pytest.mark.skipif(cores.cores() < 2, reason="one core: every BLAS runs on one thread anyway")


@needs_two_cores
def test_scipy_first_imported_inside_the_limits_runs_on_every_core_too():
    """scipy's own OpenBLAS, loaded by its first import, gets the large matrices' thread count too:
    loaded inside the limits it kept the environment's single thread (a run imports scipy first in
    its trial loop), and the Riccati residual's last bits then depended on where scipy was first
    imported (a replay of a large run differed)."""
    import json
    import subprocess
    import sys

    code = (
        "import json\n"
        "import numpy\n"
        "from pipeline import resources as cores\n"
        "from threadpoolctl import threadpool_info\n"
        "with cores.blas_limits(cores.BLAS_THREADS_FROM):\n"
        "    import scipy.linalg\n"
        "    print(json.dumps({i['filepath']: i['num_threads'] for i in threadpool_info() if i['user_api'] == 'blas'}))\n"
    )
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", cores.BLAS_AUTO_ENV: "1", "PYTHONPATH": str(ROOT)}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    threads = json.loads(done.stdout)
    assert any("scipy" in path for path in threads), threads  # scipy's own BLAS is among them
    assert set(threads.values()) == {cores.cores()}, threads


@pytest.mark.slow
@needs_two_cores
def test_a_large_run_replays_bit_for_bit(tmp_path):
    """A run whose lifted matrices use every core (N = BLAS_THREADS_FROM, the smallest that does), then
    its replay, each a command in its own process, as a user runs them."""
    import subprocess
    import sys

    out = tmp_path / "large"
    env = cli_env(unset=cores.BLAS_THREAD_VARIABLES)
    command = [sys.executable, "-m", "pipeline"]
    done = subprocess.run(
        [
            *command,
            "run",
            "--params",
            str(ROOT / "benchmarks" / "long_trial.yaml"),
            "--set",
            f"N={cores.BLAS_THREADS_FROM}",  # the smallest trial length whose lifted matrices use every core
            "--set",
            "trials=3",
            "--out",
            str(out),
            "--no-progress",
            "--log-only",
        ],
        env=env,
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert done.returncode == 0, done.stderr
    done = subprocess.run([*command, "replay", str(out)], env=env, capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "all 9 stage outputs identical bit for bit" in done.stdout


@pytest.mark.slow
@needs_two_cores
def test_a_large_campaign_records_on_the_cores_a_run_would_use(tmp_path):
    """``record`` computes the stages of a large campaign with the policy's thread count (every core),
    as ``run``, ``analyse`` and ``replay`` do: recorded with one thread, its digest-only gains were not
    given back bit for bit by the analysis, and ``record`` itself failed writing the tables."""
    import subprocess
    import sys

    out, measured = tmp_path / "rig", tmp_path / "measured"
    env = cli_env(unset=cores.BLAS_THREAD_VARIABLES)
    command = [sys.executable, "-m", "pipeline"]

    def call(*args):
        done = subprocess.run([*map(str, args)], env=env, capture_output=True, text=True, cwd=ROOT, timeout=600)
        assert done.returncode == 0, f"{args}: {done.stdout}{done.stderr}"
        return done.stdout

    call(
        *command,
        "run",
        "--params",
        ROOT / "benchmarks" / "long_trial.yaml",
        "--set",
        "N=600",  # gains large enough to be logged as digests
        "--set",
        "trials=3",
        "--set",
        "plant.name=external",
        "--set",
        "plant.n=2",
        "--set",
        "plant.l=1",
        "--set",
        "plant.m=1",
        "--out",
        out,
    )
    for k in range(3):
        call(sys.executable, ROOT / "examples" / "rig_emulator.py", out, "--format", "csv", "--out-dir", measured)
        if k < 2:
            call(*command, "record", out, measured / f"poilc-trial{k:04d}.csv", "--no-figures", "--no-view")
    assert "all 6 stage outputs identical bit for bit" in call(*command, "replay", out)
    # the third trial recorded with other BLAS threads would make gains no single environment restores
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    done = subprocess.run(
        [*command, "record", str(out), str(measured / "poilc-trial0002.csv"), "--no-figures", "--no-view"],
        env={**env, "OPENBLAS_NUM_THREADS": "1"},
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )
    assert done.returncode == 2, done.stdout + done.stderr
    assert (
        "bit for bit only with the run's BLAS threads" in done.stderr and "set no BLAS thread variable" in done.stderr
    )
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before


@pytest.mark.slow
@needs_two_cores
def test_a_large_run_is_not_resumed_with_other_blas_threads(tmp_path):
    """Resuming (here: extending) a large run whose gains are digests, with other BLAS threads, is refused
    before anything is written: its log would hold trials no single environment restores."""
    import subprocess
    import sys

    out = tmp_path / "large"
    env = cli_env(unset=cores.BLAS_THREAD_VARIABLES)
    args = [
        sys.executable,
        "-m",
        "pipeline",
        "run",
        "--params",
        str(ROOT / "benchmarks" / "long_trial.yaml"),
        "--set",
        "N=600",  # gains large enough to be logged as digests
        "--out",
        str(out),
        "--no-progress",
        "--log-only",
    ]
    done = subprocess.run([*args, "--set", "trials=2"], env=env, capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    done = subprocess.run(
        [*args, "--set", "trials=3", "--resume"],
        env={**env, "OPENBLAS_NUM_THREADS": "1"},
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert done.returncode == 2, done.stdout + done.stderr
    assert "the logged gains of poilc are digests" in done.stderr and "Traceback" not in done.stderr
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    done = subprocess.run([*args, "--set", "trials=3", "--resume"], env=env, capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stderr  # with the run's threads it is extended


def test_a_digest_mismatch_names_the_blas_threads_when_they_differ_from_the_run(small_run, monkeypatch):
    """Restoring digest-only gains depends on the BLAS threads: when the run's (its manifest) differ
    from this process's, the error says so and what to set."""
    from pipeline.store.manifest import blas_fingerprint, blas_threads_difference, read_manifest

    for variable in (*cores.BLAS_THREAD_VARIABLES, cores.BLAS_AUTO_ENV):
        monkeypatch.delenv(variable, raising=False)
    manifest = read_manifest(small_run)
    manifest.blas["threads"] = blas_fingerprint()["threads"]
    assert blas_threads_difference(manifest) == ""
    manifest.blas["threads"], manifest.blas["env"] = "as the environment sets", {"OPENBLAS_NUM_THREADS": "3"}
    note = blas_threads_difference(manifest)
    assert "'as the environment sets'" in note and "set OPENBLAS_NUM_THREADS=3" in note, note
    manifest.blas["threads"] = "1, or 64 for lifted sizes from 500"
    manifest.blas["env"] = {"OPENBLAS_NUM_THREADS": "1", cores.BLAS_AUTO_ENV: "1"}
    assert "set no BLAS thread variable" in blas_threads_difference(manifest)


@pytest.mark.slow
def test_ctrl_c_reaches_the_command_not_its_background_process(tmp_path):
    """Ctrl-C (SIGINT to the whole process group) while a ``background`` job runs: the job finishes its
    file, prints nothing, and the command sees a KeyboardInterrupt (``record`` printed the job's own
    traceback and then a BrokenProcessPool, exit 1, instead of "interrupted")."""
    import subprocess
    import sys

    out = tmp_path / "written"
    code = (
        "import os, signal, sys, time\n"
        "from pipeline.execution.helper_processes import background\n"
        "from tests.support.slow_job import write_later\n"
        f"wait = background(write_later, {str(out)!r}, 1.5)\n"
        "time.sleep(0.8)\n"
        "try:\n"
        "    os.killpg(0, signal.SIGINT)\n"
        "    time.sleep(5)\n"
        "except KeyboardInterrupt:\n"
        "    print('interrupted here')\n"
        "    print(wait())\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
        env={**os.environ, "PYTHONPATH": str(ROOT), cores.WORKERS_ENV: "2"},
        start_new_session=True,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "Traceback" not in done.stderr and "KeyboardInterrupt" not in done.stderr, done.stderr
    assert done.stdout.split() == ["interrupted", "here", str(out)] and out.read_text() == "done"
