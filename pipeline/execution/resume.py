"""Planning the resume of an interrupted run: which trials of which design are on disk and
complete, checked against the manifest and against the parameters of the resuming command."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pipeline.config import LOCATION_KEYS, differing_keys, with_defaults
from pipeline.errors import ConfigError, LogError, RunDirError
from pipeline.store.inputs import input_files, input_problems
from pipeline.store.log import TrialRecord, log_path, read_log
from pipeline.store.manifest import MANIFEST, Manifest, Status, blas_threads_difference, read_manifest
from pipeline.store.reading import refuse_foreign_log


def plan_resume(config, out: Path) -> tuple[Manifest, dict[str, list[TrialRecord]], dict[str, list[TrialRecord]]]:
    """The manifest of the interrupted run at ``out``, the complete trials of each design to resume,
    and the finished designs whose log lost only its summary (to be rewritten whole).

    ``trials`` is the one parameter that may differ, and only upwards: the run is then extended
    (its complete designs go on to the new number of trials, the failed ones stay as they
    ended, and the manifest's parameters become the new ones).

    Raises, having changed nothing: :class:`RunDirError` (no run there),
    :class:`ConfigError` (parameters differ from the manifest's, naming the
    keys), :class:`LogError` (a damaged log, naming the file, design and last
    complete trial).
    """
    if not (out / MANIFEST).is_file():
        raise RunDirError(f"{out}: no run to resume ({MANIFEST} not found); run without --resume")
    manifest = read_manifest(out)
    params = config.model_dump(mode="json", by_alias=True)
    logged = with_defaults(manifest.params)
    differ = [k for k in differing_keys(logged, params) if k.split(".")[0] not in LOCATION_KEYS]
    recorded = {k: v.model_dump() for k, v in manifest.inputs.items()}
    changed = input_problems(recorded)
    now = input_files(params)  # the files this configuration reads, from here
    changed += [
        f"{k} (now {v['path']}, the run read {recorded.get(k, {}).get('path')})"
        for k, v in now.items()
        if v["path"] != recorded.get(k, {}).get("path")
    ]
    if changed:
        raise ConfigError(f"{out}: --resume with input files that differ from the run's: {', '.join(changed)}")
    extend = differ == ["trials"]
    if extend and params["trials"] < logged["trials"]:
        raise ConfigError(
            f"{out}: --resume with trials = {params['trials']}: a run can only be extended (it has "
            f"trials = {logged['trials']}); start a new run for fewer trials"
        )
    if differ and not extend:
        shown = ", ".join(f"{k} (run: {_lookup(logged, k)!r}, now: {_lookup(params, k)!r})" for k in differ[:5])
        more = f" and {len(differ) - 5} more" if len(differ) > 5 else ""
        raise ConfigError(
            f"{out}: --resume with parameters that differ from the run's: {shown}{more}; "
            "resume with the run's parameters or start a new run"
        )
    done: dict[str, list[TrialRecord]] = {}
    repair: dict[str, list[TrialRecord]] = {}
    for name in config.designs:
        entry = manifest.designs.get(name)
        path = out / (entry.log if entry is not None else log_path(out, name).name)
        if entry is not None and entry.ended:
            log = read_log(path, name)
            refuse_foreign_log(log, name, manifest)
            if len(log.trials) != entry.trials_completed:
                raise LogError(
                    f"{path}: design {name!r}: the manifest says {entry.trials_completed} complete "
                    f"trials, the log holds {len(log.trials)}" + (f" ({log.incomplete})" if log.incomplete else "")
                )
            if entry.status == Status.COMPLETE and len(log.trials) < params["trials"]:
                done[name] = (
                    log.trials
                )  # it goes on to the new number of trials (also after an extension was cut short)
            elif log.incomplete or extend:  # rewritten whole: only the summary lost, or the new trials in its metadata
                repair[name] = log.trials
            continue
        if path.is_file():
            log = read_log(path, name)
            if log.metadata or log.trials:  # (a log cut before its metadata holds nothing: start over)
                refuse_foreign_log(log, name, manifest)
            done[name] = log.trials
        else:
            done[name] = []
    refuse_other_blas_threads(out, manifest, done)
    if extend:  # the manifest and the logs' metadata are the extended run's from here on
        manifest.params = params
    return manifest, done, repair


def refuse_other_blas_threads(out: Path, manifest: Manifest, done: dict[str, list[TrialRecord]]) -> None:
    """A run whose digest-only gains are restored by computing them again (bit for bit only with the
    BLAS threads they were made with) is not resumed with other threads: its log would hold trials
    of both, and no single environment could restore them all (nor analyse or replay the run).  The
    same for a campaign's ``record``."""
    compact = sorted(name for name, records in done.items() if any(rec.gain.digest_only for rec in records))
    difference = blas_threads_difference(manifest) if compact else ""
    if difference:
        raise RunDirError(
            f"{out}: nothing done: the logged gains of {', '.join(compact)} are digests, restored by "
            f"computing them again, bit for bit only with the run's BLAS threads{difference}"
        )


def _lookup(data: Any, key: str) -> Any:
    for part in key.split("."):
        if not isinstance(data, dict) or part not in data:
            return "<absent>"
        data = data[part]
    return data
