"""The statistics of a sweep: per design x trial over its runs, from the runs' own tables.

``python -m pipeline analyse SWEEP_DIR`` reads ``metrics.parquet`` and
``bounds.parquet`` of every complete run of the sweep (re-analysing a run from
its logs when its tables are missing or stale) and writes, in ``SWEEP_DIR``:

``sweep_metrics.parquet``
    one row per grid point x design x trial: ``runs`` (how many runs have the
    trial), and for each of ``rmse``, ``rmse_measured``, ``modelling_error`` and
    ``modelling_error_ahead`` its ``_median``, ``_q25``, ``_q75`` (quartiles,
    linear interpolation as ``numpy.quantile``), ``_min``, ``_max`` and ``_n``
    (runs with a value; the statistics ignore missing values).
``sweep_bounds.parquet``
    one row per grid point x design x bound check (``bounds.parquet``'s
    ``check``): ``runs``, ``held``, ``failed``, ``undetermined`` and
    ``share_held = held / (held + failed)`` (null when no run decided it).
``sweep_runs.parquet``
    one row per planned run: ``run``, ``point``, ``seed_index``, ``status``,
    ``designs_complete`` (comma-separated), ``error``, ``seconds`` (from ``sweep.json``).

Which runs count: the runs of the sweep's current plan (``sweep.json``), and of
each only the designs that completed all their trials (a run where one design
diverged still contributes its other designs; the summary and
``sweep_runs.parquet`` say which runs failed).  NaN values (e.g. a modelling
error of an all-zero output) are treated as missing, as nulls are.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from pipeline.errors import PipelineWarning, RunDirError, UserError
from pipeline.store.sweeps import SWEEP_TABLES

if TYPE_CHECKING:  # pragma: no cover
    import polars as pl

METRICS = ("rmse", "rmse_measured", "modelling_error", "modelling_error_ahead")
QUARTILES = {"q25": 0.25, "q75": 0.75}


@dataclass(frozen=True)
class SweepTables:
    metrics: pl.DataFrame
    bounds: pl.DataFrame
    runs: pl.DataFrame


def sweep_table_path(sweep_dir: Path, name: str) -> Path:
    return Path(sweep_dir) / f"{name}.parquet"


def run_tables(sweep_dir: Path) -> tuple[dict, pl.DataFrame, pl.DataFrame]:
    """The sweep record, and the stacked per-run metrics and bounds of its complete runs
    (columns ``point``, ``seed_index``, ``run`` added)."""
    import polars as pl

    from pipeline.analysis.tables import load_tables
    from pipeline.store.sweeps import read_sweep, run_state

    record = read_sweep(sweep_dir)
    metrics, bounds = [], []
    for name, entry in record["runs"].items():
        designs = entry.get("designs_complete")  # None: every design of the run, if it is complete
        if (designs is None and entry.get("status") != "complete") or designs == []:
            continue  # nothing of this run counts: not run (yet), foreign, or no design completed
        run_dir = Path(sweep_dir) / name
        parts = name.split("/")  # read_sweep checked the name: a run of the sweep is a directory in it
        link = next(
            (p for p in (Path(sweep_dir).joinpath(*parts[:i]) for i in range(1, len(parts) + 1)) if p.is_symlink()),
            None,
        )
        if link is not None:
            raise RunDirError(f"run {name} of the sweep: {link} is a symbolic link, not a directory of the sweep")
        if run_state(run_dir) not in ("complete", "analyse", "failed"):
            continue
        try:
            tables = load_tables(run_dir)
        except UserError as exc:  # a damaged log, a directory where a table belongs, ...: name the run
            raise type(exc)(f"run {name} of the sweep: {exc}") from None
        keep = pl.lit(True) if designs is None else pl.col("design").is_in(list(designs))
        tag = [
            pl.lit(entry.get("point", "")).alias("point"),
            pl.lit(int(entry.get("seed_index", 0))).alias("seed_index"),
            pl.lit(name).alias("run"),
        ]
        present = [c for c in METRICS if c in tables.metrics.columns]
        m = tables.metrics.filter(keep).select("design", "trial", *[pl.col(c).cast(pl.Float64) for c in present])
        m = m.with_columns([pl.lit(None, dtype=pl.Float64).alias(c) for c in METRICS if c not in present])
        metrics.append(m.select(*tag, "design", "trial", *METRICS))
        bounds.append(tables.bounds.filter(keep).select(*tag, "design", "check", pl.col("holds").cast(pl.Boolean)))
    empty_m = pl.DataFrame(
        schema={
            "point": pl.String,
            "seed_index": pl.Int64,
            "run": pl.String,
            "design": pl.String,
            "trial": pl.Int64,
            **{c: pl.Float64 for c in METRICS},
        }
    )
    empty_b = pl.DataFrame(
        schema={
            "point": pl.String,
            "seed_index": pl.Int64,
            "run": pl.String,
            "design": pl.String,
            "check": pl.String,
            "holds": pl.Boolean,
        }
    )
    cast = lambda frames, empty: pl.concat([empty, *[f.cast(empty.schema) for f in frames]], how="vertical")  # noqa: E731
    return record, cast(metrics, empty_m), cast(bounds, empty_b)


def metric_statistics(metrics: pl.DataFrame) -> pl.DataFrame:
    """Per point x design x trial statistics of :data:`METRICS` over the stacked per-run rows
    (NaN counts as missing)."""
    import polars as pl

    metrics = metrics.with_columns([pl.col(c).cast(pl.Float64).fill_nan(None) for c in METRICS])
    stats = []
    for c in METRICS:
        col = pl.col(c)
        stats += [
            col.median().alias(f"{c}_median"),
            *[col.quantile(q, interpolation="linear").alias(f"{c}_{name}") for name, q in QUARTILES.items()],
            col.min().alias(f"{c}_min"),
            col.max().alias(f"{c}_max"),
            col.count().alias(f"{c}_n"),
        ]
    return (
        metrics.group_by("point", "design", "trial", maintain_order=True)
        .agg(pl.len().alias("runs"), *stats)
        .sort("point", "design", "trial")
    )


def bound_shares(bounds: pl.DataFrame) -> pl.DataFrame:
    """Per point x design x check: how many runs held, failed, were undetermined, and the share held."""
    import polars as pl

    held = (pl.col("holds") == True).sum()  # noqa: E712 - null (undetermined) is neither
    failed = (pl.col("holds") == False).sum()  # noqa: E712
    return (
        bounds.group_by("point", "design", "check", maintain_order=True)
        .agg(
            pl.len().alias("runs"),
            held.alias("held"),
            failed.alias("failed"),
            pl.col("holds").is_null().sum().alias("undetermined"),
        )
        .with_columns(
            pl.when(pl.col("held") + pl.col("failed") > 0)
            .then(pl.col("held") / (pl.col("held") + pl.col("failed")))
            .otherwise(None)
            .alias("share_held")
        )
    )


def aggregate(sweep_dir: Path) -> SweepTables:
    """The three sweep tables (see the module docstring)."""
    import polars as pl

    record, metrics, bounds = run_tables(sweep_dir)
    m, b = metric_statistics(metrics), bound_shares(bounds)
    runs = pl.DataFrame(
        [
            {
                "run": name,
                "point": e.get("point", ""),
                "seed_index": int(e.get("seed_index", 0)),
                "status": e.get("status", "pending"),
                "designs_complete": None if e.get("designs_complete") is None else ",".join(e["designs_complete"]),
                "error": e.get("error"),
                "seconds": e.get("seconds"),
            }
            for name, e in record["runs"].items()
        ],
        schema={
            "run": pl.String,
            "point": pl.String,
            "seed_index": pl.Int64,
            "status": pl.String,
            "designs_complete": pl.String,
            "error": pl.String,
            "seconds": pl.Float64,
        },
    )
    return SweepTables(metrics=m, bounds=b, runs=runs)


def write_sweep_tables(sweep_dir: Path, tables: SweepTables) -> list[Path]:
    from pipeline.store.atomic import atomic_path

    paths = []
    for name in SWEEP_TABLES:
        path = sweep_table_path(sweep_dir, name)
        try:
            with atomic_path(path) as tmp:
                getattr(tables, name.removeprefix("sweep_")).write_parquet(tmp)
        except OSError as exc:  # e.g. a directory in its place
            raise RunDirError(f"{path}: cannot write the {name} table ({exc.strerror or exc})") from None
        paths.append(path)
    return paths


def sweep_schemas() -> dict[str, dict[str, str]]:
    """``{table: {column: dtype name}}`` of the three sweep tables, as :func:`aggregate` writes them."""
    import polars as pl

    tag = {"point": pl.String, "seed_index": pl.Int64, "run": pl.String, "design": pl.String}
    metrics = metric_statistics(pl.DataFrame(schema={**tag, "trial": pl.Int64, **{c: pl.Float64 for c in METRICS}}))
    bounds = bound_shares(pl.DataFrame(schema={**tag, "check": pl.String, "holds": pl.Boolean}))
    runs = {
        "run": "String",
        "point": "String",
        "seed_index": "Int64",
        "status": "String",
        "designs_complete": "String",
        "error": "String",
        "seconds": "Float64",
    }
    return {
        "sweep_metrics": {c: str(t) for c, t in metrics.schema.items()},
        "sweep_bounds": {c: str(t) for c, t in bounds.schema.items()},
        "sweep_runs": runs,
    }


def sweep_table_problem(name: str, frame, schemas: dict[str, dict[str, str]] | None = None) -> str | None:
    """What is wrong with the sweep table ``name`` (a column missing or of another type), or None."""
    schema = frame.schema
    for column, dtype in (schemas or sweep_schemas())[name].items():
        if column not in schema:
            return f"no column {column!r} (not a {name} table of this package)"
        if str(schema[column]) != dtype:
            return f"column {column!r} is {schema[column]}, expected {dtype}"
    return None


def load_sweep_tables(sweep_dir: Path) -> SweepTables:
    """The sweep tables from their files when present, newer than ``sweep.json`` and valid, else
    aggregated from the runs (and written): as :func:`pipeline.analysis.tables.load_tables` does
    for a run, a table that is not a regular file, not readable as parquet or not of its schema
    (:func:`sweep_table_problem`) is rebuilt, with a warning naming the file and why."""

    from pipeline.analysis.tables import read_table
    from pipeline.errors import TableError
    from pipeline.store.regular_files import regular_kind
    from pipeline.store.sweeps import SWEEP_FILE, read_sweep

    read_sweep(sweep_dir)  # the record is valid (one line naming the file and the run otherwise)
    paths = {name: sweep_table_path(sweep_dir, name) for name in SWEEP_TABLES}
    for name, path in paths.items():
        if regular_kind(path) == "a directory":
            raise RunDirError(f"{path}: a directory where the {name} table belongs; remove it")
    why = [f"{p}: {k}, not a regular file" for p in paths.values() if (k := regular_kind(p)) not in (None, "missing")]
    record = Path(sweep_dir) / SWEEP_FILE
    if not why and all(p.is_file() and p.stat().st_mtime_ns >= record.stat().st_mtime_ns for p in paths.values()):
        frames, schemas = {}, sweep_schemas()
        for name, path in paths.items():
            try:
                frames[name.removeprefix("sweep_")] = frame = read_table(path)
            except TableError as exc:
                why.append(str(exc))
                continue
            problem = sweep_table_problem(name, frame, schemas)
            if problem:
                why.append(f"{path}: {problem}")
        if not why:
            return SweepTables(**frames)
    if why:
        warnings.warn(
            f"{why[0]}{f' (and {len(why) - 1} more)' if len(why) > 1 else ''}; rebuilding the sweep tables from its runs",
            PipelineWarning,
            stacklevel=2,
        )
    tables = aggregate(sweep_dir)
    write_sweep_tables(sweep_dir, tables)
    return tables
