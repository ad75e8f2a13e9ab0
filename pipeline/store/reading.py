"""Reading a run: the manifest and the logs it lists, checked against each other; the run's
configuration as the manifest recorded it; the identity of the logs a derived file is made from.

Nothing here runs a stage: the matrices a digest-only gain leaves out are recomputed by
:mod:`pipeline.analysis.restore`.  Locking, ownership and clearing of the directory are
:mod:`pipeline.store.rundir`'s.
"""

from __future__ import annotations

import copy
import hashlib
from collections.abc import Sequence
from pathlib import Path

from pipeline.config import config_from_params
from pipeline.errors import ConfigError, LogError
from pipeline.store.inputs import input_problems
from pipeline.store.log import DesignLog, read_log
from pipeline.store.manifest import MANIFEST, PARAMS_DIGEST, Manifest, Status, params_digest, read_manifest
from pipeline.store.rundir import TABLES, entry_kind, table_path


def read_run(run_dir: Path) -> tuple[Manifest, dict[str, DesignLog]]:
    """The manifest and the decoded log of every design it lists, as logged (a digest-only gain
    stays so: :func:`pipeline.analysis.restore.read_restored_run` recomputes its matrices)."""
    manifest = read_manifest(run_dir)
    logs = {name: read_design(run_dir, name, manifest) for name in finished_designs(run_dir, manifest)}
    return manifest, logs


def finished_designs(run_dir: Path, manifest: Manifest) -> list[str]:
    """The designs of the manifest; raises :class:`LogError` if one has not finished (an interrupted run)."""
    for name, entry in manifest.designs.items():
        if not entry.ended:
            raise LogError(
                f"{Path(run_dir) / MANIFEST}: design {name!r} did not finish (status "
                f"{entry.status.value!r}): the run was interrupted or is still running; "
                "`python -m pipeline run --resume` completes it"
            )
    return list(manifest.designs)


def read_design(run_dir: Path, name: str, manifest: Manifest, decode_from: int = 0) -> DesignLog:
    """The decoded, complete log of design ``name``, checked against the manifest (its trials from
    ``decode_from`` on decoded: :func:`pipeline.store.log.read_log`)."""
    entry = manifest.designs[name]
    log = read_log(Path(run_dir) / entry.log, name, decode_from)
    refuse_foreign_log(log, name, manifest)
    if log.incomplete:
        last = len(log.trials) - 1 if log.trials else None
        raise LogError(
            f"{log.path}: design {name!r}: {log.incomplete} "
            f"({'last complete trial ' + str(last) if last is not None else 'no complete trial'}); "
            "the run was interrupted: `python -m pipeline run --resume` completes it"
        )
    return log


def _extension_of(manifest: Manifest, trials: str | None) -> bool:
    """Whether ``trials`` is a number of trials the run had before or during an extension (recorded
    in its manifest's ``resumed`` entries)."""
    numbers = {str(t) for r in manifest.resumed if r.trials for t in r.trials}
    return trials is not None and trials in numbers


def refuse_foreign_log(log: DesignLog, name: str, manifest: Manifest) -> None:
    """Raise :class:`LogError` unless ``log`` is design ``name``'s log of the run the manifest describes
    (and, when the manifest says the design ended, holds the trials it says)."""
    params = manifest.params
    logged_trials = log.metadata.get("trials")
    if (
        logged_trials is not None
        and logged_trials != str(params.get("trials"))
        and _extension_of(manifest, logged_trials)
    ):
        # a log written before the run was extended (run --resume --set trials=K2), or while it was:
        # the same run's, with the other number of trials
        params = {**params, "trials": int(logged_trials)}
    expected = {
        "design": name,
        "seed": str(params.get("seed")),
        "trials": str(params.get("trials")),
        "N": str(params.get("N")),
    }
    wrong = [f"{k} {log.metadata.get(k)!r} (the run's: {v!r})" for k, v in expected.items() if log.metadata.get(k) != v]
    if not wrong and log.metadata.get(PARAMS_DIGEST) != params_digest(params):
        wrong = [
            f"the digest of other parameters ({PARAMS_DIGEST} {str(log.metadata.get(PARAMS_DIGEST))[:12]}..., "
            f"the run's {params_digest(params)[:12]}...)"
        ]
    if wrong:
        raise LogError(f"{log.path}: not the log of design {name!r} of this run: its metadata has {', '.join(wrong)}")
    entry = manifest.designs.get(name)
    if entry is not None and entry.ended and not log.incomplete and len(log.trials) != entry.trials_completed:
        hint = ""
        if entry.status == Status.WAITING and len(log.trials) == entry.trials_completed + 1:
            hint = (
                "; a record was interrupted after its trial was logged: record the same file again "
                "(python -m pipeline record) to complete it"
            )
        raise LogError(
            f"{log.path}: design {name!r}: {len(log.trials)} complete trials, the manifest says "
            f"{entry.trials_completed}{hint}"
        )


#: key of the sources stamp in a derived file (parquet key-value metadata, a PNG text chunk, the
#: timeline's ``run/sources`` document)
SOURCES_KEY = "poilc.sources"


#: the timeline's static document holding the identity of the logs it was made from
SOURCES_ENTITY = "run/sources"


def sources_digest(run_dir: Path, manifest: Manifest | None = None) -> str:
    """The identity of the logs a derived file is made from: SHA-256 over each design's log file (name
    and content, in the manifest's order).  Every table, figure and timeline records it, and ``check``
    compares it with the logs in the directory: a derived file of other logs is reported."""
    run_dir = Path(run_dir)
    manifest = manifest if manifest is not None else read_manifest(run_dir)
    h = hashlib.sha256()
    for name, entry in manifest.designs.items():
        h.update(f"{name}\0{entry.log}\0".encode())
        path = run_dir / entry.log
        if entry_kind(path) != "file":  # missing, a link, a FIFO: never opened (check reports it)
            h.update(entry_kind(path).encode())
            continue
        with open(path, "rb") as f:
            h.update(hashlib.file_digest(f, "sha256").digest())
    return h.hexdigest()


def tables_current(run_dir: Path) -> bool:
    """Whether every table of the run exists and is newer than its logs and manifest."""
    paths = [table_path(run_dir, name) for name in TABLES]
    return all(p.is_file() for p in paths) and not _stale(Path(run_dir), paths)


def _stale(run_dir: Path, tables) -> bool:
    oldest = min(p.stat().st_mtime_ns for p in tables)
    sources = [run_dir / MANIFEST, *run_dir.glob("*.mcap")]
    return any(p.stat().st_mtime_ns > oldest for p in sources if p.is_file())


def run_config(manifest: Manifest, overrides: Sequence[str] = (), source: str = MANIFEST):
    """The run's configuration (plus ``--set`` overrides) with the input files it read
    (``initial_input.file``, ...) at the absolute paths the manifest recorded, wherever the command runs
    from; :class:`ConfigError` when one of them is gone or changed since."""
    inputs = {key: info.model_dump() for key, info in manifest.inputs.items()}
    changed = input_problems(inputs)
    if changed:
        raise ConfigError(f"{source}: the run's input files are not as they were: {', '.join(changed)}")
    params = copy.deepcopy(manifest.params)
    for key, info in inputs.items():  # the files the run read, wherever replay is run from
        *parents, last = key.split(".")
        node = params
        for part in parents:
            node = node[part]
        node[last] = info["path"]
    return config_from_params(
        params, source if not overrides else f"{source} with --set {' '.join(overrides)}", list(overrides)
    )
