"""A sweep directory's record (``sweep.json``: the plan and each run's outcome) and the state
of each run directory in it, as the sweep, its statistics and ``check`` read them."""

from __future__ import annotations

import json
import re
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from pipeline.config import LOCATION_KEYS, differing_keys, nesting_problem, with_defaults
from pipeline.errors import ManifestError, RunDirError
from pipeline.store.inputs import input_problems
from pipeline.store.manifest import MANIFEST, Status, read_manifest
from pipeline.store.reading import tables_current
from pipeline.store.rundir import (
    FIGURES_DIR,
    LOCK,
    RunLock,
    clear_run_dir,
    entry_kind,
    owned_run_dir,
    remove_figures,
    temporary_of,
)

SWEEP_FILE = "sweep.json"
SWEEP_FORMAT = 1
#: a sweep's statistics tables (``<name>.parquet``) and figures (in ``figures/``)
SWEEP_TABLES = ("sweep_metrics", "sweep_bounds", "sweep_runs")
SWEEP_FIGURES = ("fig5_modelling_error_sweep.png", "fig6_rmse_sweep.png", "fig_grid_rmse.png")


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
    except ManifestError:
        return "missing"
    status = manifest.status
    if params is not None and foreign_keys(manifest.params, params):
        return "foreign"
    if status == Status.COMPLETE and params is not None:
        if input_problems({k: v.model_dump() for k, v in manifest.inputs.items()}):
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
    return differing_keys(strip(with_defaults(recorded)), strip(with_defaults(params)), "")


#: the statuses a sweep records for a run (``pipeline.execution.sweep``)
RUN_STATUSES = ("complete", "pending", "failed", "interrupted")
#: a grid point's directory name (``pipeline.execution.sweep.point_label``) and a run's (``seed-NNNN``)
_POINT_NAME = re.compile(r"[A-Za-z0-9._=,+\-()]+")
_SEED_NAME = re.compile(r"seed-[0-9]{4,}")


def _run_name_problem(name: str, grid: bool) -> str | None:
    """Why ``name`` is not the name of a run of a sweep (with or without ``grid`` points), or None.

    A sweep names its runs ``seed-NNNN``, or ``POINT/seed-NNNN`` with a grid: plain names, never
    ``..``, ``.``, an absolute path, an empty part or a NUL, so a run is always a directory of the sweep's."""
    parts = name.split("/")
    expected = "POINT/seed-NNNN" if grid else "seed-NNNN"
    if len(parts) != (2 if grid else 1) or not _SEED_NAME.fullmatch(parts[-1]):
        return f"not a run name of this sweep (expected {expected})"
    if grid and (parts[0] in (".", "..") or not _POINT_NAME.fullmatch(parts[0])):
        return f"{parts[0]!r} is not a grid point's directory name (expected {expected})"
    return None


def _entry_problem(entry: Any) -> str | None:
    """Why a run's entry of the sweep record is not one the sweep writes, or None."""
    if not isinstance(entry, dict):
        return f"a JSON {_json_type(entry)}, expected an object"
    is_int = lambda v: isinstance(v, int) and not isinstance(v, bool)  # noqa: E731
    status = entry.get("status")
    if not isinstance(status, str) or status not in RUN_STATUSES:
        return f"status {status!r}, expected one of {', '.join(RUN_STATUSES)}"
    checks = {
        "point": (lambda v: isinstance(v, str), "a string"),
        "grid": (lambda v: isinstance(v, dict), "an object"),
        "seed_index": (lambda v: is_int(v) and v >= 0, "an integer >= 0"),
        "spawn_key": (
            lambda v: isinstance(v, list) and all(is_int(k) and k >= 0 for k in v),
            "a list of integers >= 0",
        ),
        "designs_complete": (
            lambda v: v is None or (isinstance(v, list) and all(isinstance(d, str) for d in v)),
            "null or a list of design names",
        ),
        "error": (lambda v: v is None or isinstance(v, str), "null or a string"),
        "seconds": (
            lambda v: v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)),
            "null or a number",
        ),
    }
    for key, (valid, what) in checks.items():
        if key in entry and not valid(entry[key]):
            return f"{key} {entry[key]!r}, expected {what}"
    return None


def _json_type(value: Any) -> str:
    return {
        dict: "object",
        list: "array",
        str: "string",
        bool: "boolean",
        int: "number",
        float: "number",
        type(None): "null",
    }.get(type(value), type(value).__name__)


def read_sweep(out: Path) -> dict[str, Any]:
    """``SWEEP_DIR/sweep.json``, validated; :class:`RunDirError` naming the file (and the run) when it
    is missing, not a regular file, unreadable, or not a record the sweep writes: every run named
    as the sweep names them (:func:`_run_name_problem`), every entry an object of the right fields."""
    from pipeline.errors import NotRegularFile
    from pipeline.store.regular_files import read_regular

    path = Path(out) / SWEEP_FILE
    try:
        data = json.loads(read_regular(path))  # a FIFO or a device there is refused, never opened
    except FileNotFoundError:
        raise RunDirError(f"{out}: not a sweep directory ({SWEEP_FILE} not found)") from None
    except NotRegularFile as exc:
        raise RunDirError(f"{path}: the sweep record is {exc.kind}, not a regular file") from None
    except RecursionError:
        raise RunDirError(f"{path}: not a sweep record (nested too deep to read)") from None
    except (OSError, ValueError) as exc:
        raise RunDirError(f"{path}: cannot read the sweep record ({exc})") from None
    problem = nesting_problem(data)
    if problem:
        raise RunDirError(f"{path}: not a sweep record ({problem})")
    if not isinstance(data, dict):
        raise RunDirError(f"{path}: a JSON {_json_type(data)}, expected an object (not a sweep record)")
    if data.get("format") != SWEEP_FORMAT:
        raise RunDirError(f"{path}: not a sweep record of format {SWEEP_FORMAT} (format {data.get('format')!r})")
    spec = data.get("spec")
    grid = bool(spec.get("grid")) if isinstance(spec, dict) else False
    for section in ("runs", "outside_plan"):
        runs = data.get(section)
        if section == "outside_plan" and runs is None:
            continue
        if not isinstance(runs, dict):
            raise RunDirError(
                f"{path}: {section!r} is a JSON {_json_type(runs)}, expected an object of runs "
                f"(not a sweep record of format {SWEEP_FORMAT})"
            )
        for name, entry in runs.items():
            problem = _run_name_problem(name, grid) or _entry_problem(entry)
            if problem:
                raise RunDirError(f"{path}: {'run' if section == 'runs' else 'outside_plan run'} {name!r}: {problem}")
    return data


def is_sweep(path: Path) -> bool:
    return (Path(path) / SWEEP_FILE).is_file()


def sweep_links(out: Path, runs: Sequence[str] = ()) -> list[str]:
    """Our names in the sweep directory ``out`` that are symbolic links or of the wrong kind: the record,
    the statistics tables, ``figures/`` and its figures, the lock, and each run's directory (and its
    grid point's) named in ``runs``."""
    out = Path(out)
    wrong = []
    for name in (SWEEP_FILE, LOCK, *(f"{t}.parquet" for t in SWEEP_TABLES)):
        kind = entry_kind(out / name)
        if kind not in ("missing", "file"):
            wrong.append(f"{name} (a {kind})")
    kind = entry_kind(out / FIGURES_DIR)
    if kind not in ("missing", "directory"):
        wrong.append(f"{FIGURES_DIR} (a {kind})")
    elif kind == "directory":
        wrong += [
            f"{FIGURES_DIR}/{n} (a {entry_kind(out / FIGURES_DIR / n)})"
            for n in SWEEP_FIGURES
            if entry_kind(out / FIGURES_DIR / n) not in ("missing", "file")
        ]
    for name in runs:
        parts = Path(name).parts
        for i in range(1, len(parts) + 1):
            part = Path(*parts[:i])
            kind = entry_kind(out / part)
            if kind not in ("missing", "directory"):
                wrong.append(f"{part} (a {kind})")
                break
    return sorted(set(wrong))


def refuse_sweep_links(out: Path, runs: Sequence[str] = ()) -> None:
    """Raise :class:`RunDirError` when a name of ours in the sweep directory is a link or of the wrong kind
    (nothing of a sweep is written through a link: a run directory that is one would put a run outside)."""
    wrong = sweep_links(out, runs)
    if wrong:
        raise RunDirError(
            f"{out}: {', '.join(wrong[:5])}{' ...' if len(wrong) > 5 else ''} where the sweep writes "
            "its own; refusing to write through it (remove it)"
        )


@contextmanager
def writing_to_sweep(out: Path) -> Iterator[None]:
    """For a command that writes a sweep's statistics or figures: the sweep's lock (refused while the
    sweep runs) and none of its names a link."""
    out = Path(out)
    with RunLock(out):
        refuse_sweep_links(out)
        yield


def owned_sweep_dir(out: Path) -> dict[str, Any]:
    """The record of the sweep directory ``out`` when everything in it is ours: ``sweep.json``, the
    statistics tables and figures, the lock, temporaries, and the run directories the record names,
    each of them all ours (:func:`pipeline.store.rundir.owned_run_dir`); :class:`RunDirError` naming
    what is not, otherwise.  Nothing is changed."""
    record = read_sweep(out)
    runs = [Path(name) for name in [*record["runs"], *(record.get("outside_plan") or {})]]
    top = {r.parts[0] for r in runs}
    files = {SWEEP_FILE, *(f"{t}.parquet" for t in SWEEP_TABLES)}
    foreign = []
    for p in sorted(Path(out).iterdir()):
        name, kind = p.name, entry_kind(p)
        if name == FIGURES_DIR and kind == "directory":
            foreign += [
                f"{name}/{q.name}"
                for q in sorted(p.iterdir())
                if (temporary_of(q.name) or q.name) not in SWEEP_FIGURES or entry_kind(q) != "file"
            ]
        elif name in top and kind == "directory":
            continue
        elif (name in files or name == LOCK or temporary_of(name) in files) and kind == "file":
            continue
        else:
            foreign.append(name if kind in ("file", "directory") else f"{name} (a {kind})")
    for run in runs:  # grid points: POINT/seed-NNNN; the POINT directory holds only its runs
        if len(run.parts) == 2:
            point = Path(out) / run.parts[0]
            if entry_kind(point) == "directory":
                own = {r.parts[1] for r in runs if r.parts[0] == run.parts[0]}
                foreign += [
                    f"{run.parts[0]}/{q.name}"
                    for q in sorted(point.iterdir())
                    if q.name not in own or entry_kind(q) != "directory"
                ]
    if foreign:
        foreign = sorted(set(foreign))
        raise RunDirError(
            f"{out}: holds what a sweep does not write: {', '.join(foreign[:5])}"
            f"{f' and {len(foreign) - 5} more' if len(foreign) > 5 else ''}; refusing to delete anything"
        )
    for run in runs:
        run_dir = Path(out) / run
        if entry_kind(run_dir) == "directory" and any(run_dir.iterdir()):
            owned_run_dir(run_dir)
    return record


def clear_sweep_dir(out: Path) -> None:
    """Delete the sweep in ``out`` (its lock excepted), after checking that everything there is ours
    (:func:`owned_sweep_dir`); each run directory is cleared under its own lock."""
    record = owned_sweep_dir(out)
    for name in [*record["runs"], *(record.get("outside_plan") or {})]:
        run_dir = Path(out) / name
        if entry_kind(run_dir) == "directory":
            with RunLock(run_dir):
                clear_run_dir(run_dir)
            run_dir.rmdir()
    for p in sorted(Path(out).iterdir(), key=lambda q: q.name):
        if p.name == LOCK:
            continue
        if p.name == FIGURES_DIR:
            remove_figures(p)
        elif entry_kind(p) == "directory":
            p.rmdir()  # a grid point's directory, empty now
        else:
            p.unlink()
