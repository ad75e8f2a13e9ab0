"""The runner: the only place that sequences the stages.

``prepare`` resolves everything a run needs (plant, reference, initial input, the
designs with their parameters) and raises :class:`~pipeline.errors.ConfigError`
before anything is written.  ``run`` then, for each design, loops over trials:

    simulate -> /trial -> identify -> /model -> design -> /gain -> update -> /input -> /trial_end

appending each artifact to the design's log before the next stage consumes it.
A stage error (divergence, a rejected model, a failed Riccati solve) ends that
design: its earlier trials stay in the log, the manifest records the failure, and
the other designs still run.

``run(..., resume=True)`` continues an interrupted run in the same directory:
the parameters must equal the manifest's; each design that did not finish
continues after the last complete trial of its log (:meth:`LogWriter.resume`),
from the logged state (the last model, the last trials, the next input), so
the logs end with the same decoded content as an uninterrupted run's.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from pipeline import config as cfg
from pipeline.analysis.tables import belongs
from pipeline.errors import ConfigError, LogError, RunDirError
from pipeline.store.log import LogWriter, TrialRecord, log_path, read_log
from pipeline.store.manifest import MANIFEST, fingerprint, new_manifest, read_manifest, utc_now, write_json_atomic
from pipeline.cores import blas_limits
from pipeline.seeds import Streams
from stages.laws import DESIGNS, Design, Setup
from stages.errors import ParameterError, StageError
from stages.simulate import Plant, resolve_plant, resolve_reference, simulate


@dataclass
class Case:
    """Everything a run needs, resolved and validated."""

    config: Any
    plant: Plant
    r: np.ndarray
    x0: np.ndarray
    u0: np.ndarray
    designs: dict[str, Design]
    streams: Streams


@dataclass
class DesignOutcome:
    design: str
    trials: int
    error: str | None = None
    seconds: float = 0.0
    stage_seconds: dict[str, float] = field(default_factory=dict)


def prepare(config) -> Case:
    """Resolve and check the whole configuration; raises :class:`ConfigError`."""
    try:
        return _prepare(config)
    except ParameterError as exc:
        raise ConfigError(str(exc)) from None


def _prepare(config) -> Case:
    plant = resolve_plant(config.plant.name)
    N, n, l, m = config.N, plant.n, plant.l, plant.m
    r = resolve_reference(config.reference.name, N, m)
    if config.plant.x0 is None:
        x0 = np.zeros(n)
    else:
        x0 = np.asarray(config.plant.x0, dtype=float)
        if x0.shape != (n,):
            raise ParameterError("plant.x0", f"{len(x0)} values", f"{n} values (the plant's state dimension n)")
    streams = Streams(config.seed, config.spawn_key)
    ii = config.initial_input
    if ii.file is not None:
        u0 = cfg.load_array("initial_input.file", ii.file)
        if u0.ndim == 1 and l == 1:
            u0 = u0[:, None]
        if u0.shape != (N, l):
            raise ParameterError("initial_input.file", f"{ii.file!r} of shape {u0.shape}", f"shape ({N},) or ({N}, {l}) for N={N}, l={l}")
    else:
        if not ii.low < ii.high:
            raise ParameterError("initial_input.high", repr(ii.high), f"a value above initial_input.low={ii.low}")
        u0 = streams("initial_input").uniform(ii.low, ii.high, size=(N, l))
    check_plant(plant, config.plant.name, x0, u0[0])
    setup = Setup(N=N, n=n, l=l, m=m, x0=x0, rng=streams, load_array=cfg.load_array)
    designs = {name: DESIGNS[name].build(getattr(config, name), setup) for name in config.designs}
    return Case(config=config, plant=plant, r=r, x0=x0, u0=u0, designs=designs, streams=streams)


def check_plant(plant: Plant, name: str, x0: np.ndarray, u: np.ndarray) -> None:
    """Call the plant once and check the shapes it returns against its declared n, m."""
    for method, args, size in (("step", (x0, u), plant.n), ("output", (x0,), plant.m)):
        try:
            value = np.asarray(getattr(plant, method)(*args), dtype=float)
        except Exception as exc:  # a user plant failing on its first call is a parameter problem
            raise ParameterError("plant.name", f"{name!r} whose {method}() raised {exc!r}", "a working plant") from None
        if value.shape != (size,):
            raise ParameterError("plant.name", f"{name!r} whose {method}() returns shape {value.shape}", f"shape ({size},)")


LOCK = ".lock"


class RunLock:
    """An exclusive ``flock`` on ``RUN_DIR/.lock`` while a run writes there: a second ``run``,
    ``--force`` or ``--resume`` on the same directory is refused instead of writing beside it."""

    def __init__(self, out: Path):
        self.path = Path(out) / LOCK
        self._f = None

    def __enter__(self):
        self._f = open(self.path, "a+")
        try:
            fcntl.flock(self._f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._f.seek(0)
            pid = self._f.read().strip() or "?"
            self._f.close()
            raise RunDirError(f"{self.path.parent}: another run or sweep is writing there now (pid {pid}); "
                              "wait for it or choose another --out") from None
        self._f.truncate(0)
        self._f.write(str(os.getpid()))
        self._f.flush()
        return self

    def __exit__(self, *exc):
        self.path.unlink(missing_ok=True)
        fcntl.flock(self._f, fcntl.LOCK_UN)
        self._f.close()


def _ours_and_temporary(p: Path) -> bool:
    """A temporary file this package writes (``.<name>.tmp``) or the lock: left by a killed run."""
    return p.name == LOCK or (p.name.startswith(".") and p.name.endswith(".tmp"))


def prepare_run_dir(out: Path, force: bool) -> None:
    """Check that ``out`` can take a new run, or raise :class:`RunDirError`; changes nothing
    (:func:`clear_run_dir` empties it, under the run's lock)."""
    if out.exists() and not out.is_dir():
        raise RunDirError(f"{out}: exists and is not a directory")
    if out.is_dir() and any(not _ours_and_temporary(p) for p in out.iterdir()):  # a run killed before its first manifest leaves only temporaries
        if not force:
            raise RunDirError(f"{out}: run directory exists; use --force to replace it or choose another with --out")
        if not (out / MANIFEST).is_file():
            raise RunDirError(f"{out}: not empty and not a run directory (no {MANIFEST}); refusing to delete it with --force")
    probe_parent = out if out.is_dir() else next((p for p in out.parents if p.exists()), Path("."))
    try:
        with tempfile.TemporaryFile(dir=probe_parent):
            pass
    except OSError as exc:
        raise RunDirError(f"{out}: cannot write there ({exc.strerror or exc})") from None
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunDirError(f"{out}: cannot create the run directory ({exc.strerror or exc})") from None


def clear_run_dir(out: Path) -> None:
    """Delete everything in ``out`` but the lock held by this run."""
    for p in out.iterdir():
        if p.name == LOCK:
            continue
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        else:
            p.unlink()


def run_design(case: Case, name: str, design: Design, writer: LogWriter, progress,
               done: list[TrialRecord] = ()) -> DesignOutcome:
    """Run the trials of one design after those in ``done``, logging every artifact; stage errors end the design."""
    cfgc = case.config
    outcome = DesignOutcome(design=name, trials=len(done), stage_seconds=dict.fromkeys(("simulate", "identify", "design", "update", "log"), 0.0))
    clock = outcome.stage_seconds
    memory = design.memory
    history: list = [rec.trial for rec in done]
    if memory is not None:
        del history[:-memory]
    model = done[-1].model if done else None
    u = done[-1].input.u if done else case.u0
    start = time.perf_counter()
    try:
        for k in range(len(done), cfgc.trials):
            t0 = time.perf_counter()
            trial = simulate(case.plant, u, case.x0, case.r, k, cfgc.plant.bound)
            t1 = time.perf_counter()
            writer.write("/trial", trial)
            t2 = time.perf_counter()
            history.append(trial)
            if memory is not None:
                del history[:-memory]
            model = design.identify(history, model)
            t3 = time.perf_counter()
            writer.write("/model", model)
            t4 = time.perf_counter()
            gain = design.design(model)
            t5 = time.perf_counter()
            writer.write("/gain", gain)
            t6 = time.perf_counter()
            nxt = design.update(trial, gain)
            t7 = time.perf_counter()
            writer.write("/input", nxt)
            writer.end_trial()
            t8 = time.perf_counter()
            clock["simulate"] += t1 - t0
            clock["identify"] += t3 - t2
            clock["design"] += t5 - t4
            clock["update"] += t7 - t6
            clock["log"] += (t2 - t1) + (t4 - t3) + (t6 - t5) + (t8 - t7)
            outcome.trials = k + 1
            u = nxt.u
            progress.update(1)
    except StageError as exc:
        outcome.error = f"design {name!r}: {exc}"
    outcome.seconds = time.perf_counter() - start
    return outcome


def differing_keys(a: Any, b: Any, prefix: str = "") -> list[str]:
    """The dotted keys where two parameter mappings differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for key in sorted(set(a) | set(b)):
            out += differing_keys(a.get(key, "<absent>"), b.get(key, "<absent>"), f"{prefix}{key}.")
        return out
    return [] if a == b else [prefix.rstrip(".")]


#: parameters that say where a run goes, not what it computes
LOCATION_KEYS = ("out",)


def input_files(params: dict, prefix: str = "") -> dict[str, dict[str, str]]:
    """Every file a run reads (parameters named ``file`` or ``*_file``): its absolute path and SHA-256."""
    out: dict[str, dict[str, str]] = {}
    for key, value in params.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(input_files(value, f"{dotted}."))
        elif (key == "file" or key.endswith("_file")) and isinstance(value, str):
            path = Path(value).resolve()
            try:
                digest = hashlib.sha256(path.read_bytes()).hexdigest()
            except OSError as exc:
                raise ConfigError(f"{dotted}: cannot read {value!r} ({exc.strerror or exc})") from None
            out[dotted] = {"path": str(path), "sha256": digest}
    return out


def check_inputs(recorded: dict) -> list[str]:
    """The input files of a run that are missing or changed since (``key: why``)."""
    changed = []
    for key, info in (recorded or {}).items():
        path = Path(info.get("path", ""))
        try:
            digest = hashlib.sha256(path.read_bytes()).hexdigest()
        except OSError:
            changed.append(f"{key} ({path} is gone)")
            continue
        if digest != info.get("sha256"):
            changed.append(f"{key} ({path} changed since the run)")
    return changed


def plan_resume(config, out: Path) -> tuple[dict[str, Any], dict[str, list[TrialRecord]], dict[str, list[TrialRecord]]]:
    """The manifest of the interrupted run at ``out``, the complete trials of each design to resume,
    and the finished designs whose log lost only its summary (to be rewritten whole).

    Raises, having changed nothing: :class:`RunDirError` (no run there),
    :class:`ConfigError` (parameters differ from the manifest's, naming the
    keys), :class:`LogError` (a damaged log, naming the file, design and last
    complete trial).
    """
    if not (out / MANIFEST).is_file():
        raise RunDirError(f"{out}: no run to resume ({MANIFEST} not found); run without --resume")
    manifest = read_manifest(out)
    params = config.model_dump(mode="json", by_alias=True)
    logged = manifest.get("params")
    if not isinstance(logged, dict):
        raise RunDirError(f"{out / MANIFEST}: no 'params' entry; cannot resume this run")
    differ = [k for k in differing_keys(logged, params) if k.split(".")[0] not in LOCATION_KEYS]
    changed = check_inputs(manifest.get("inputs", {}))
    now = input_files(params)  # the files this configuration reads, from here
    changed += [f"{k} (now {v['path']}, the run read {manifest.get('inputs', {}).get(k, {}).get('path')})"
                for k, v in now.items() if v["path"] != manifest.get("inputs", {}).get(k, {}).get("path")]
    if changed:
        raise ConfigError(f"{out}: --resume with input files that differ from the run's: {', '.join(changed)}")
    if differ:
        shown = ", ".join(f"{k} (run: {_lookup(logged, k)!r}, now: {_lookup(params, k)!r})" for k in differ[:5])
        more = f" and {len(differ) - 5} more" if len(differ) > 5 else ""
        raise ConfigError(f"{out}: --resume with parameters that differ from the run's: {shown}{more}; "
                          "resume with the run's parameters or start a new run")
    done: dict[str, list[TrialRecord]] = {}
    repair: dict[str, list[TrialRecord]] = {}
    for name in config.designs:
        entry = manifest.get("designs", {}).get(name, {})
        path = out / entry.get("log", log_path(out, name).name)
        if entry.get("status") in ("complete", "failed"):
            log = read_log(path, name)
            belongs(log, name, manifest, {})
            if len(log.trials) != entry.get("trials_completed"):
                raise LogError(f"{path}: design {name!r}: the manifest says {entry.get('trials_completed')} complete "
                               f"trials, the log holds {len(log.trials)}" + (f" ({log.incomplete})" if log.incomplete else ""))
            if log.incomplete:  # every trial there, only the summary lost: rewrite the file whole
                repair[name] = log.trials
            continue
        if path.is_file():
            log = read_log(path, name)
            if log.metadata or log.trials:  # (a log cut before its metadata holds nothing: start over)
                belongs(log, name, manifest, {})
            done[name] = log.trials
        else:
            done[name] = []
    return manifest, done, repair


def _lookup(data: Any, key: str) -> Any:
    for part in key.split("."):
        if not isinstance(data, dict) or part not in data:
            return "<absent>"
        data = data[part]
    return data


def run(config, source: str, force: bool = False, show_progress: bool = True, resume: bool = False,
        on_design_done: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run every design of ``config``; returns the manifest (also written to the run directory).

    With ``resume``, continue the interrupted run in ``config.out`` instead
    (designs already complete or failed are left as they are).  ``on_design_done(name)``
    is called when a design has finished (complete or failed), its log closed and the
    manifest saying so written (:mod:`pipeline.derive` starts its analysis then).
    """
    case = prepare(config)
    out = Path(config.out)
    if resume and not (out / MANIFEST).is_file():
        raise RunDirError(f"{out}: no run to resume ({MANIFEST} not found); run without --resume")
    if not resume:
        prepare_run_dir(out, force)
    with RunLock(out):  # held from here to the end: no second run writes beside this one
        return _start(case, config, source, out, resume, show_progress, on_design_done)


def _start(case: Case, config, source: str, out: Path, resume: bool, show_progress: bool,
           on_design_done: Callable[[str], None] | None) -> dict[str, Any]:
    if resume:
        manifest, done, repair = plan_resume(config, out)
        now = fingerprint()
        if manifest.get("fingerprint", {}).get("digest") != now["digest"]:
            print(f"warning: {out}: resuming in another environment than the run's (fingerprint {now['digest'][:12]}, "
                  f"run {manifest.get('fingerprint', {}).get('digest', '?')[:12]}): the resumed trials may differ "
                  "in the last bits from an uninterrupted run", file=sys.stderr)
        manifest.setdefault("resumed", []).append({"at": utc_now(), "fingerprint": now["digest"],
                                                   "from_trial": {d: len(r) for d, r in done.items()}})
        manifest["status"] = "running"
    else:
        params = config.model_dump(mode="json", by_alias=True)
        inputs = input_files(params)
        clear_run_dir(out)
        manifest = new_manifest(params, source, config.seed, config.spawn_key)
        manifest["inputs"] = inputs
        manifest["seeds"]["streams"] = case.streams.used
        for name in case.designs:
            manifest["designs"][name] = {"log": log_path(out, name).name, "trials_completed": 0,
                                         "trials_requested": config.trials, "status": "pending", "error": None}
        done, repair = {name: [] for name in case.designs}, {}
    return _run(case, config, out, manifest, done, repair, show_progress, on_design_done)


def _run(case: Case, config, out: Path, manifest: dict, done: dict, repair: dict, show_progress: bool,
         on_design_done: Callable[[str], None] | None) -> dict[str, Any]:
    meta = {"seed": str(config.seed), "trials": str(config.trials), "N": str(config.N)}
    for name, records in repair.items():
        LogWriter.resume(log_path(out, name), name, meta, records).close()
    write_json_atomic(out / MANIFEST, manifest)
    from tqdm import tqdm

    todo = {name: design for name, design in case.designs.items() if name in done}
    total = sum(config.trials - len(done[name]) for name in todo)
    with tqdm(total=total, unit="trial", disable=None if show_progress else True, leave=False) as bar:
        for name, design in todo.items():
            bar.set_description(name)
            path = log_path(out, name)
            entry = manifest["designs"].setdefault(name, {"log": path.name, "trials_requested": config.trials})
            entry.update(status="running", trials_completed=len(done[name]), error=None)
            write_json_atomic(out / MANIFEST, manifest)
            opened = LogWriter.resume(path, name, meta, done[name]) if done[name] else LogWriter(path, name, meta)
            with opened as writer, blas_limits(config.N * max(case.plant.l, case.plant.m)):
                outcome = run_design(case, name, design, writer, bar, done[name])
            bar.update(config.trials - outcome.trials)
            entry.update({  # after a resume, the seconds are those of the resumed trials
                "log": path.name, "trials_completed": outcome.trials, "trials_requested": config.trials,
                "status": "failed" if outcome.error else "complete", "error": outcome.error,
                "seconds": round(outcome.seconds, 4),
                "stage_seconds": {k: round(v, 4) for k, v in outcome.stage_seconds.items()},
            })
            write_json_atomic(out / MANIFEST, manifest)
            if on_design_done is not None:
                on_design_done(name)
    failed = [d for d, v in manifest["designs"].items() if v["status"] != "complete"]
    manifest["status"] = "failed" if failed else "complete"
    write_json_atomic(out / MANIFEST, manifest)
    return manifest
