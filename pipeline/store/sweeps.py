"""A sweep directory's record (``sweep.json``: the plan and each run's outcome) and the state
of each run directory in it, as the sweep, its statistics and ``check`` read them."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pipeline.config import LOCATION_KEYS, differing_keys
from pipeline.errors import LogError, RunDirError
from pipeline.store.inputs import check_inputs
from pipeline.store.manifest import MANIFEST, Status, read_manifest
from pipeline.store.rundir import tables_current


SWEEP_FILE = "sweep.json"


SWEEP_FORMAT = 1


def run_state(run_dir: Path, params: dict[str, Any] | None = None) -> str:
    """``complete`` (finished, tables written and current), ``analyse`` (finished, tables missing or
    stale), ``incomplete`` (interrupted: resumable), ``failed`` (a design failed), ``missing``; when
    ``params`` are given: ``foreign`` if the run's differ (but for ``out``), ``stale`` if it is
    complete but one of its input files changed since."""
    path = Path(run_dir) / MANIFEST
    if not path.is_file():
        return "missing"
    try:
        manifest = read_manifest(run_dir)
    except LogError:
        return "missing"
    status = manifest.status
    if params is not None and foreign_keys(manifest.params, params):
        return "foreign"
    if status == Status.COMPLETE and params is not None:
        if check_inputs({k: v.model_dump() for k, v in manifest.inputs.items()}):
            return "stale"  # an input file changed since: the run is re-done
    if status == Status.COMPLETE:
        return "complete" if tables_current(run_dir) else "analyse"
    return {Status.RUNNING: "incomplete", Status.FAILED: "failed"}.get(status, "missing")


def foreign_keys(recorded: Any, params: dict[str, Any]) -> list[str]:
    """The keys in which a run's recorded parameters differ from the planned ones (``out`` aside:
    a sweep directory may have been moved)."""

    if not isinstance(recorded, dict):
        return ["params"]
    strip = lambda d: {k: v for k, v in d.items() if k not in LOCATION_KEYS}  # noqa: E731
    return differing_keys(strip(recorded), strip(params), "")


def read_sweep(out: Path) -> dict[str, Any]:
    """``SWEEP_DIR/sweep.json``; :class:`RunDirError` when missing or unreadable."""
    path = Path(out) / SWEEP_FILE
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise RunDirError(f"{out}: not a sweep directory ({SWEEP_FILE} not found)") from None
    except (OSError, ValueError) as exc:
        raise RunDirError(f"{path}: cannot read the sweep record ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != SWEEP_FORMAT or not isinstance(data.get("runs"), dict):
        raise RunDirError(f"{path}: not a sweep record of format {SWEEP_FORMAT}")
    return data


def is_sweep(path: Path) -> bool:
    return (Path(path) / SWEEP_FILE).is_file()
