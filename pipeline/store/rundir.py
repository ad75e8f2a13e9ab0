"""A run directory: reading it (the manifest and the logs it lists, checked against each
other), locking it while a run writes there, and clearing it for a new run.

A run directory holds ``manifest.json``, one ``<design>.mcap`` per design, the
derived tables (:data:`TABLES`), ``figures/`` and ``run.rrd``; while a run writes
there, its lock (:data:`LOCK`) and temporary files (``.<name>.<pid>.<random>.tmp``).
Reading a POILC log whose gains were logged as digests only
(``poilc.gain_storage: digest``) restores ``P`` and ``L`` by running the design
stage on the logged model (:func:`restore_gains`), checked against the digests.
"""

from __future__ import annotations

import copy
import fcntl
import os
import shutil
import tempfile
from pathlib import Path
from typing import Sequence

from pipeline.config import config_from_params, load_array
from pipeline.cores import blas_limits, lifted_size
from pipeline.errors import ConfigError, LogError, ReplayError, RunDirError
from pipeline.seeds import Streams
from pipeline.store.inputs import check_inputs
from pipeline.store.log import DesignLog, read_log
from pipeline.store.manifest import MANIFEST, Manifest, read_manifest
from stages.artifacts import Artifact
from stages.errors import ParameterError
from stages.laws import DESIGNS, Design, Setup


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


TABLES = ("metrics", "samples", "bounds")


def read_run(run_dir: Path, restore: bool = False) -> tuple[Manifest, dict[str, DesignLog]]:
    """The manifest and the decoded log of every design it lists.

    ``restore``: recompute the matrices a digest-only gain leaves out (POILC's ``P``,
    ``L`` with ``poilc.gain_storage: digest``), checked against their digests.
    """
    manifest = read_manifest(run_dir)
    logs = {name: read_design(run_dir, name, manifest, restore) for name in finished_designs(run_dir, manifest)}
    return manifest, logs


def finished_designs(run_dir: Path, manifest: Manifest) -> list[str]:
    """The designs of the manifest; raises :class:`LogError` if one has not finished (an interrupted run)."""
    for name, entry in manifest.designs.items():
        if not entry.ended:
            raise LogError(f"{Path(run_dir) / MANIFEST}: design {name!r} did not finish (status "
                           f"{entry.status.value!r}): the run was interrupted or is still running; "
                           "`python -m pipeline run --resume` completes it")
    return list(manifest.designs)


def read_design(run_dir: Path, name: str, manifest: Manifest, restore: bool = False) -> DesignLog:
    """The decoded, complete log of design ``name``, checked against the manifest."""
    entry = manifest.designs[name]
    log = read_log(Path(run_dir) / entry.log, name)
    belongs(log, name, manifest)
    if log.incomplete:
        last = log.trials[-1].trial.trial if log.trials else None
        raise LogError(f"{log.path}: design {name!r}: {log.incomplete} "
                       f"({'last complete trial ' + str(last) if last is not None else 'no complete trial'}); "
                       "the run was interrupted: `python -m pipeline run --resume` completes it")
    if restore:
        restore_gains(manifest, {name: log})
    return log


def belongs(log: DesignLog, name: str, manifest: Manifest) -> None:
    """Raise :class:`LogError` unless ``log`` is design ``name``'s log of the run the manifest describes
    (and, when the manifest says the design ended, holds the trials it says)."""
    params = manifest.params
    expected = {"design": name, "seed": str(params.get("seed")), "trials": str(params.get("trials")), "N": str(params.get("N"))}
    wrong = [f"{k} {log.metadata.get(k)!r} (the run's: {v!r})" for k, v in expected.items() if log.metadata.get(k) != v]
    if wrong:
        raise LogError(f"{log.path}: not the log of design {name!r} of this run: its metadata has {', '.join(wrong)}")
    entry = manifest.designs.get(name)
    if entry is not None and entry.ended and not log.incomplete and len(log.trials) != entry.trials_completed:
        raise LogError(f"{log.path}: design {name!r}: {len(log.trials)} complete trials, the manifest says "
                       f"{entry.trials_completed}")


def table_path(run_dir: Path, name: str) -> Path:
    return Path(run_dir) / f"{name}.parquet"


def tables_current(run_dir: Path) -> bool:
    """Whether every table of the run exists and is newer than its logs and manifest."""
    paths = [table_path(run_dir, name) for name in TABLES]
    return all(p.is_file() for p in paths) and not _stale(Path(run_dir), paths)


def _stale(run_dir: Path, tables) -> bool:
    oldest = min(p.stat().st_mtime_ns for p in tables)
    sources = [run_dir / MANIFEST, *run_dir.glob("*.mcap")]
    return any(p.stat().st_mtime_ns > oldest for p in sources if p.is_file())


def rebuild_design(manifest: Manifest, name: str, log: DesignLog, overrides: Sequence[str] = (),
                   source: str = MANIFEST) -> Design:
    """The design ``name`` built from the manifest's parameters (plus overrides) and the log's dimensions."""
    inputs = {key: info.model_dump() for key, info in manifest.inputs.items()}
    changed = check_inputs(inputs)
    if changed:
        raise ConfigError(f"{source}: the run's input files are not as they were: {', '.join(changed)}")
    params = copy.deepcopy(manifest.params)
    for key, info in inputs.items():  # the files the run read, wherever replay is run from
        *parents, last = key.split(".")
        node = params
        for part in parents:
            node = node[part]
        node[last] = info["path"]
    config = config_from_params(params, source if not overrides else f"{source} with --set {' '.join(overrides)}", list(overrides))
    if not log.trials:
        raise ReplayError(f"{log.path}: design {name!r} has no complete trial to replay")
    first = log.trials[0].trial
    N, l = first.u.shape  # noqa: E741
    setup = Setup(N=N, n=first.x.shape[1], l=l, m=first.y.shape[1], x0=first.x[0], rng=Streams(config.seed, config.spawn_key), load_array=load_array)
    try:
        return DESIGNS[name].build(getattr(config, name), setup)
    except ParameterError as exc:
        raise ConfigError(str(exc)) from None


def restored_gain(design: Design, rec, log: DesignLog) -> Artifact:
    """The gain of ``rec`` with every matrix: a digest-only logged gain (``P``, ``L`` as SHA-256
    digests) is recomputed by the design stage from the logged model and must match its digests."""
    gain = rec.gain
    if not gain.digest_only:
        return gain
    new = design.design(rec.model)
    if new.for_log() != gain:
        raise LogError(f"{log.path}: design {log.design!r}: trial {rec.trial.trial}: the design stage does not give "
                       "back the logged P and L bit for bit (their digests differ); the environment differs from the "
                       "run's, or the log was altered")
    return new


def restore_gains(manifest: Manifest, logs: dict[str, DesignLog]) -> None:
    """Replace every digest-only logged gain by the full one (see :func:`restored_gain`), in place."""
    for name, log in logs.items():
        if not any(rec.gain.digest_only for rec in log.trials):
            continue
        built = rebuild_design(manifest, name, log)
        first = log.trials[0].trial
        with blas_limits(lifted_size(*first.u.shape, first.y.shape[1])):
            for rec in log.trials:
                rec.gain = restored_gain(built, rec, log)
