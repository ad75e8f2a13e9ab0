"""Monte Carlo sweeps: one independent run per seed (and per grid point), on Dask distributed.

``python -m pipeline sweep --seeds N [--grid KEY=V1,V2 ...]`` plans the runs,
validates every one of their configurations before anything starts, and runs
each missing run as one Dask task: the run itself (``pipeline.execution.trials.run``)
and its analysis tables, in the run's own directory::

    SWEEP_DIR/sweep.json                       the plan and every run's status
    SWEEP_DIR/seed-0000/ ...                   without a grid
    SWEEP_DIR/poilc.gamma=0.9/seed-0000/ ...   one directory per grid point

Seeds: run ``i`` of every grid point has ``spawn_key: [i]`` below the root
``seed`` (:mod:`pipeline.seeds`), so the runs are independent child streams of
one ``SeedSequence`` and grid points are compared on the same draws (common
random numbers).  Each run records its seed and spawn key in its manifest.

Failures: a run that raises, one of whose designs fails, or whose worker dies
is recorded in ``sweep.json`` with its error; the other runs go on (and the
designs of a run that did complete still count in the statistics).  Running
the same sweep again skips the complete runs, resumes interrupted ones and
re-runs the failed and missing ones, and those whose input files changed.  A
sweep directory holding a sweep of other parameters is refused (``--force``
replaces it); a run directory holding a run of other parameters is reported as
failed and left alone.

The cluster: a local one sized to the machine (one single-threaded worker
process per core, ``--workers``) or the one at ``--scheduler ADDRESS``, whose
workers must have this package installed and see the sweep directory (and any
input files) at the same paths.
"""

from __future__ import annotations

import itertools
import json
import os
import re
import shutil
import signal
import tempfile
import threading
import time
import traceback
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pipeline.config import EXTERNAL
from pipeline.errors import ConfigError, PipelineError, RunDirError, UserError
from pipeline.resources import blas_policy_applies
from pipeline.store.sweeps import (
    SWEEP_FILE,
    SWEEP_FORMAT,
    clear_sweep_dir,
    foreign_keys,
    is_sweep,
    owned_sweep_dir,
    read_sweep,
    refuse_sweep_links,
    run_state,
)

#: keys of a run's configuration that the sweep sets itself
OWN_KEYS = ("out", "spawn_key")


def parse_grid(items: list[str]) -> dict[str, list[Any]]:
    """``["poilc.gamma=0.9,0.99", ...]`` as ``{"poilc.gamma": [0.9, 0.99]}`` (values are YAML)."""
    from pipeline.config import is_dotted_key, parse_yaml

    grid: dict[str, list[Any]] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not is_dotted_key(key):
            raise ConfigError(f"--grid {item!r}: expected KEY=V1,V2,... with a dotted KEY such as poilc.gamma=0.9,0.99")
        try:
            values = parse_yaml(f"[{raw}]")
        except Exception:  # noqa: BLE001 - yaml's errors: report the item
            raise ConfigError(f"--grid {item!r}: the values are not a comma-separated YAML list") from None
        if not values:
            raise ConfigError(f"--grid {item!r}: no values")
        if key in grid:
            raise ConfigError(f"--grid {item!r}: {key} is given twice")
        grid[key] = values
    return grid


def _assignment(key: str, value: Any) -> str:
    return f"{key}={json.dumps(value)}"  # JSON is YAML: the value comes back as it was


#: the longest grid-point directory name (file systems allow 255 bytes)
MAX_LABEL = 200


def point_label(point: dict[str, Any]) -> str:
    """The directory name of a grid point: ``key=value,key=value``, lists in parentheses without
    quotes (``designs=(poilc)``), any other character but letters, digits and ``._=,+-`` as ``_``
    (no glob or shell metacharacters)."""
    parts = []
    for key, value in point.items():
        text = value if isinstance(value, str) else json.dumps(value, separators=(",", ":"))
        text = text.replace("[", "(").replace("]", ")").replace('"', "")
        parts.append(f"{key}={text}")
    return re.sub(r"[^A-Za-z0-9._=,+\-()]", "_", ",".join(parts))


@dataclass(frozen=True)
class PlannedRun:
    """One run of the sweep: its directory (relative to the sweep's), grid point, seed index and parameters."""

    name: str
    point: str
    grid: dict[str, Any]
    seed_index: int
    params: dict[str, Any]
    source: str


@dataclass
class Plan:
    out: Path
    spec: dict[str, Any]
    seeds: int
    runs: list[PlannedRun] = field(default_factory=list)


#: the most runs one sweep may plan (seeds x grid points): its record, its plan and its directory grow with it
MAX_RUNS = 10_000


def plan_sweep(
    params_file: str | None, overrides: list[str], grid: dict[str, list[Any]], seeds: int, out: Path
) -> Plan:
    """Every run of the sweep with its validated configuration; a bad value names the grid point.

    Each run's configuration is resolved as a run resolves it (plant, reference,
    input files, designs: :func:`pipeline.execution.case.prepare`), so a value that only
    a run would reject is reported here, before anything is written."""
    from pipeline.config import load_config
    from pipeline.execution.case import prepare

    for key in grid:
        if key in (*OWN_KEYS, "seed"):
            raise ConfigError(f"grid key {key}: it is set by the sweep (use --set seed=S for another root seed)")
    count = 1  # grid points
    for values in grid.values():
        count *= max(1, len(values))
    if seeds * count > MAX_RUNS:
        raise ConfigError(
            f"--seeds {seeds} x {count} grid point(s) = {seeds * count} runs: a sweep holds at most "
            f"{MAX_RUNS} (each run of the case study writes about 7 MB and takes seconds; split it into "
            "several sweeps)"
        )
    base, source = load_config(params_file, overrides)
    base_params = {k: v for k, v in base.model_dump(mode="json", by_alias=True).items() if k not in OWN_KEYS}
    spec = {"params_source": source, "params": base_params, "grid": grid, "root_seed": base.seed}
    plan = Plan(out=Path(out), spec=spec, seeds=seeds)
    points = [dict(zip(grid, combo, strict=True)) for combo in itertools.product(*grid.values())] if grid else [{}]
    labels = [point_label(p) for p in points]
    twice = sorted({label for label in labels if labels.count(label) > 1})
    if twice:
        raise ConfigError(f"grid: different grid points would share the directory {twice[0]!r}; use distinct values")
    long = [label for label in labels if len(label.encode()) > MAX_LABEL]
    if long:
        raise ConfigError(
            f"grid: the directory name {long[0][:60]!r}... is longer than {MAX_LABEL} bytes; use fewer or shorter values"
        )
    for point, label in zip(points, labels, strict=True):
        assignments = [_assignment(k, v) for k, v in point.items()]
        for i in range(seeds):
            name = f"{label}/seed-{i:04d}" if label else f"seed-{i:04d}"
            run_dir = (plan.out / name).resolve()
            where = f"grid point {label}: " if label else ""
            try:
                config, _ = load_config(params_file, [*overrides, *assignments, f"out={run_dir}", f"spawn_key=[{i}]"])
                if config.plant.name == EXTERNAL:
                    raise ConfigError(
                        f"plant.name = {EXTERNAL!r}: a campaign's trials "
                        "are measured on the machine, not simulated; a sweep cannot run it (start a "
                        "campaign with python -m pipeline run, docs/rig.md)"
                    )
                prepare(config)  # what a run checks at its start (its draws depend on the seed too)
            except ConfigError as exc:
                raise ConfigError(f"{where}{exc}") from None
            plan.runs.append(
                PlannedRun(
                    name=name,
                    point=label,
                    grid=point,
                    seed_index=i,
                    params=config.model_dump(mode="json", by_alias=True),
                    source=f"{source}; sweep {plan.out}, run {name}",
                )
            )
    return plan


# --- the state of one run directory -----------------------------------------------------------


def run_one(params: dict[str, Any], source: str, blas_policy: bool = False) -> dict[str, Any]:
    """One run of the sweep (a Dask task): run it (resume it when interrupted) and write its tables.
    ``blas_policy``: the command that submitted it computes with the BLAS thread policy
    (:func:`pipeline.resources.blas_policy_applies`), so this run does too, whatever its worker's
    environment (a remote worker's nanny sets ``OPENBLAS_NUM_THREADS=1``, and no variable of the
    command's reaches it).

    Never raises: the outcome is ``{"status": "complete" | "failed", "error", "seconds", ...}``.
    """
    from pipeline.resources import BLAS_AUTO_ENV, WORKERS_ENV

    os.environ[WORKERS_ENV] = "1"  # a Dask worker is a daemon process: no process pools inside it
    if blas_policy:
        os.environ[BLAS_AUTO_ENV] = "1"
    t0 = time.perf_counter()
    outcome: dict[str, Any] = {"status": "failed", "error": None, "host": os.uname().nodename, "pid": os.getpid()}
    try:
        from pipeline.analysis.tables import analyse, write_tables
        from pipeline.config import config_from_params
        from pipeline.execution.trials import run
        from pipeline.store.manifest import Status, read_manifest

        config = config_from_params(params, source)
        out = Path(config.out)
        state = run_state(out, params)
        outcome["was"] = state
        if state == "foreign":
            keys = foreign_keys(read_manifest(out).params, params)
            outcome["error"] = (
                f"{out}: holds a run with other parameters ({', '.join(keys[:5])}); "
                "delete it, or replace the whole sweep with --force"
            )
            return outcome
        manifest = None
        if state == "incomplete":
            try:
                manifest = run(config, source, resume=True, show_progress=False)
            except UserError:
                manifest = None  # not resumable (e.g. a damaged log): start the run again
        if manifest is None and state in ("missing", "failed", "incomplete", "stale"):
            manifest = run(config, source, force=True, show_progress=False)
        if manifest is None:
            manifest = read_manifest(out)
        write_tables(out, analyse(out))  # also of a run where a design failed: its other designs count
        outcome["designs_complete"] = [d for d, v in manifest.designs.items() if v.status == Status.COMPLETE]
        errors = [f"{d}: {v.error}" for d, v in manifest.designs.items() if v.error]
        if manifest.status != Status.COMPLETE:
            outcome["error"] = "; ".join(errors) or f"run status {manifest.status.value}"
            return outcome
        outcome["status"] = "complete"
    except PipelineError as exc:
        outcome["error"] = str(exc)
    except Exception as exc:  # noqa: BLE001 - one run's crash must not end the sweep: recorded with its traceback
        outcome["error"] = f"{type(exc).__name__}: {exc}"
        outcome["traceback"] = traceback.format_exc()
    finally:
        outcome["seconds"] = round(time.perf_counter() - t0, 3)
    return outcome


# --- the sweep directory ---------------------------------------------------------------------


def prepare_sweep_dir(plan: Plan, force: bool) -> dict[str, Any]:
    """The sweep record to continue (a new one when the directory is new or ``force``); refuses a
    directory that holds something else or a sweep of other parameters.  Changes nothing but ``force``'s clearing."""
    from pipeline.config import differing_keys, with_defaults
    from pipeline.store.rundir import LOCK

    out = plan.out
    if out.exists() and not out.is_dir():
        raise RunDirError(f"{out}: exists and is not a directory")
    if out.is_dir():  # no run of the plan, nor the record, tables or figures, behind a link
        refuse_sweep_links(out, [r.name for r in plan.runs])
    record = {"format": SWEEP_FORMAT, "spec": plan.spec, "runs": {}}
    if out.is_dir() and any(p.name != LOCK for p in out.iterdir()):
        if not is_sweep(out):
            raise RunDirError(f"{out}: not empty and not a sweep directory (no {SWEEP_FILE}); choose another --out")
        if force:
            owned_sweep_dir(out)  # --force replaces only a directory that holds nothing but the sweep
            return record
        old = read_sweep(out)
        old_spec = old.get("spec", {})
        keys = (
            differing_keys(with_defaults(old_spec["params"]), with_defaults(plan.spec["params"]), "")
            if isinstance(old_spec.get("params"), dict)
            else ["the record has no parameters"]
        )
        if old_spec.get("grid") != plan.spec["grid"]:
            keys.append("--grid")
        if keys:
            raise RunDirError(
                f"{out}: holds a sweep with other parameters ({', '.join(keys[:5])}"
                f"{' ...' if len(keys) > 5 else ''}); use --force to replace it or choose another --out"
            )
        record["runs"] = old["runs"]
    return record


def write_record(out: Path, record: dict[str, Any]) -> None:
    from pipeline.store.manifest import write_json_atomic

    write_json_atomic(Path(out) / SWEEP_FILE, record)


# --- running it ------------------------------------------------------------------------------


@dataclass
class SweepResult:
    out: Path
    total: int
    skipped: int
    complete: list[str]
    failed: dict[str, str]
    seconds: float
    workers: int


def _client(scheduler: str | None, workers: int | None):
    """A Dask client on the cluster at ``scheduler``, or on a new local cluster (closed with the client)."""
    import logging

    from dask.distributed import Client, LocalCluster

    if scheduler:
        try:
            return Client(scheduler, timeout="10s"), None
        except (OSError, TimeoutError, ValueError, TypeError) as exc:
            raise UserError(f"--scheduler {scheduler}: cannot connect to a Dask scheduler there ({exc})") from None
    import dask

    from pipeline.resources import cores

    # One task per worker at a time (a run is long; Dask's default queues 1.1 per thread), and the
    # dashboard on a free port, so that two sweeps side by side do not collide.  The workers are
    # started with SIGINT ignored (Python keeps an ignored SIGINT at start-up), so that Ctrl-C
    # reaches only this process, which then closes the cluster, instead of every worker printing
    # its own KeyboardInterrupt.
    previous = (
        signal.signal(signal.SIGINT, signal.SIG_IGN) if threading.current_thread() is threading.main_thread() else None
    )
    try:
        # Dask's scratch space (worker directories, their lock files) in a directory of this sweep's
        # own, removed when the cluster closes: nothing is left in the system's temporary directory
        scratch = tempfile.mkdtemp(prefix="poilc-dask-")
        with dask.config.set({"distributed.scheduler.worker-saturation": 1.0, "temporary-directory": scratch}):
            cluster = LocalCluster(
                n_workers=workers or cores(),
                threads_per_worker=1,
                processes=True,
                dashboard_address=":0",
                silence_logs=logging.ERROR,
                local_directory=scratch,
            )
        cluster.poilc_scratch = scratch  # type: ignore[attr-defined]  # ours, read back by getattr in close()
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    return Client(cluster), cluster


def run_sweep(
    plan: Plan,
    scheduler: str | None = None,
    workers: int | None = None,
    force: bool = False,
    show_progress: bool = True,
) -> SweepResult:
    """Run every run of ``plan`` that is not complete yet; record each outcome in ``sweep.json``.

    A scheduler that cannot be reached is reported before anything is written;
    a local cluster is started only when some run is to be done."""
    from pipeline.store.rundir import RunLock

    prepare_sweep_dir(plan, force)  # refuse early, before connecting; checked again under the lock
    connection = _Connection(scheduler, workers)
    try:
        if scheduler:
            connection.client()
        created = not plan.out.exists()
        plan.out.mkdir(parents=True, exist_ok=True)
        with RunLock(plan.out):
            try:
                record = prepare_sweep_dir(plan, force)
            except RunDirError:
                if created:
                    shutil.rmtree(plan.out, ignore_errors=True)
                raise
            if force:
                clear_sweep_dir(plan.out)  # the sweep's own files and runs, nothing else
            return _run_locked(plan, record, connection, show_progress)
    finally:
        connection.close()


class _Connection:
    """The Dask client, made on first use (:func:`_client`), and its local cluster if it made one."""

    def __init__(self, scheduler: str | None, workers: int | None):
        from pipeline.resources import BLAS_THREAD_VARIABLES

        self.scheduler, self.workers = scheduler, workers
        self._client = self._cluster = None
        # decided before a local cluster exists: Dask's nannies set OPENBLAS_NUM_THREADS=1 (and
        # OMP_, MKL_) in this process, for good, which would read as a setting of the user's
        self.blas_policy = blas_policy_applies()
        self._environ = {v: os.environ.get(v) for v in BLAS_THREAD_VARIABLES}

    def client(self):
        if self._client is None:
            self._client, self._cluster = _client(self.scheduler, self.workers)
        return self._client

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()
            shutil.rmtree(getattr(self._cluster, "poilc_scratch", ""), ignore_errors=True)
            for variable, value in self._environ.items():  # this process's environment as it was
                if value is None:
                    os.environ.pop(variable, None)
                else:
                    os.environ[variable] = value


def _run_locked(plan: Plan, record: dict, connection: _Connection, show_progress: bool) -> SweepResult:
    from pipeline.store.manifest import utc_now

    t0 = time.perf_counter()
    record.update(spec=plan.spec, seeds=plan.seeds, scheduler=connection.scheduler or "local", updated=utc_now())
    old_runs = record["runs"]
    planned = {r.name for r in plan.runs}
    # runs of an earlier, larger plan (more seeds) stay on disk but out of this sweep's record
    record.setdefault("outside_plan", {}).update({n: e for n, e in old_runs.items() if n not in planned})
    for name in planned:
        record["outside_plan"].pop(name, None)
    runs = record["runs"] = {}
    todo: list[PlannedRun] = []
    for r in plan.runs:
        entry = runs[r.name] = old_runs.get(r.name, {})
        entry.update(point=r.point, grid=r.grid, seed_index=r.seed_index, spawn_key=[r.seed_index])
        if run_state(plan.out / r.name, r.params) == "complete":
            entry.update(status="complete", error=None, designs_complete=list(r.params["designs"]))
        else:
            entry.update(status="pending", error=None)
            entry.pop("designs_complete", None)
            todo.append(r)
    write_record(plan.out, record)
    done: list[str] = [r.name for r in plan.runs if runs[r.name]["status"] == "complete"]
    skipped = len(done)
    failed: dict[str, str] = {}
    n_workers = 0
    if todo:
        client = connection.client()
        n_workers = len(client.scheduler_info().get("workers", {}))
        record["workers"] = n_workers
        _dispatch(client, plan, record, todo, done, failed, show_progress, connection.blas_policy)
    record["updated"] = utc_now()
    write_record(plan.out, record)
    return SweepResult(
        out=plan.out,
        total=len(plan.runs),
        skipped=skipped,
        complete=done,
        failed=failed,
        seconds=time.perf_counter() - t0,
        workers=n_workers,
    )


def _dispatch(
    client,
    plan: Plan,
    record: dict,
    todo: list[PlannedRun],
    done: list[str],
    failed: dict[str, str],
    show_progress: bool,
    policy: bool,
) -> None:
    from dask.distributed import wait
    from tqdm import tqdm

    tag = uuid.uuid4().hex[:8]  # task keys unique on a shared cluster
    futures = {
        client.submit(run_one, r.params, r.source, policy, key=f"poilc-run-{tag}-{i}", pure=False): r
        for i, r in enumerate(todo)
    }
    keys = {f.key for f in futures}
    pending = set(futures)
    recorded: set = set()
    runs = record["runs"]
    with tqdm(total=len(todo), unit="run", disable=None if show_progress else True, leave=False) as bar:
        try:
            while pending:
                try:
                    finished, pending = wait(pending, timeout=0.5, return_when="FIRST_COMPLETED")
                except TimeoutError:  # nothing finished in the last half second: refresh the bar
                    finished = set()
                for future in finished:
                    r = futures[future]
                    if future.status == "finished":
                        outcome = future.result()
                    else:  # the task itself failed: the worker died or the result could not come back
                        exc = future.exception()
                        outcome = {"status": "failed", "error": f"{type(exc).__name__}: {exc}"}
                    runs[r.name].update(outcome)
                    if outcome["status"] == "complete":
                        done.append(r.name)
                    else:
                        failed[r.name] = outcome.get("error") or "unknown error"
                    recorded.add(future)
                    bar.update(1)
                if finished:
                    write_record(plan.out, record)
                processing = client.processing()
                running = sum(1 for tasks in processing.values() for k in tasks if k in keys)
                bar.set_postfix_str(f"done {len(done)}, running {running}, failed {len(failed)}", refresh=True)
        except KeyboardInterrupt:
            client.cancel(list(pending))
            for future in set(futures) - recorded:  # finished but not recorded yet, running, or queued
                r = futures[future]
                if run_state(plan.out / r.name, r.params) == "complete":  # finished before its result came back
                    runs[r.name].update(status="complete", designs_complete=list(r.params["designs"]))
                else:
                    runs[r.name].update(status="interrupted")
            write_record(plan.out, record)
            raise
