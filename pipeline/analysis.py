"""Analysis from the logs alone: polars tables per design and trial.

Nothing here imports the simulator: every number is computed from the artifacts
in the design logs listed by the run's manifest.

Columns of :func:`metrics`: ``design``, ``trial``, ``rmse`` (eq. 70 over the
``N*m`` entries of ``e_k``), ``J`` (eq. 34, ``e_k^T P_k e_k``; null for designs
whose gain has no ``P``), then every scalar field of the design's model and gain
artifacts (for POILC ``spectral_radius``, ``condition_number``, ``kept_previous``,
``residual``, ``iterations``, ...).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.errors import LogError
from pipeline.log import DesignLog, log_path, read_log
from pipeline.manifest import read_manifest
from stages.artifacts import field_kinds

#: trials shown in the run summary, where they exist
SUMMARY_TRIALS = (0, 5, 10, 20, 50, 99)


def read_run(run_dir: Path) -> tuple[dict, dict[str, DesignLog]]:
    """The manifest and the decoded log of every design it lists."""
    manifest = read_manifest(run_dir)
    designs = manifest.get("designs")
    if not isinstance(designs, dict):
        raise LogError(f"{Path(run_dir) / 'manifest.json'}: no 'designs' entry")
    logs = {}
    for name, entry in designs.items():
        logs[name] = read_log(Path(run_dir) / entry.get("log", log_path(run_dir, name).name), name)
    return manifest, logs


def design_rows(name: str, log: DesignLog) -> list[dict]:
    rows = []
    for rec in log.trials:
        e = rec.trial.e.reshape(-1)
        row = {"design": name, "trial": rec.trial.trial, "rmse": float(np.sqrt(np.mean(e**2)))}
        P = getattr(rec.gain, "P", None)
        row["J"] = float(e @ P @ e) if P is not None else None
        for art in (rec.model, rec.gain):
            for field, kind in field_kinds(type(art)).items():
                if field != "trial" and kind is not np.ndarray:
                    row[field] = getattr(art, field)
        rows.append(row)
    return rows


def metrics(run_dir: Path):
    """One row per design x trial (see the module docstring), as a polars DataFrame."""
    import polars as pl

    _, logs = read_run(run_dir)
    frames = [pl.DataFrame(design_rows(name, log), infer_schema_length=None) for name, log in logs.items() if log.trials]
    if not frames:
        return pl.DataFrame(schema={"design": pl.String, "trial": pl.Int64, "rmse": pl.Float64, "J": pl.Float64})
    frame = pl.concat(frames, how="diagonal_relaxed")
    return frame.with_columns(pl.col("J").cast(pl.Float64))


def json_rows(frame) -> list[dict]:
    """Rows as JSON-safe dicts: non-finite floats become null."""
    out = []
    for row in frame.to_dicts():
        out.append({k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in row.items()})
    return out


def rmse_summary(frame, trials=SUMMARY_TRIALS) -> str:
    """A small text table: RMSE per design (rows) at the given trials (columns)."""
    present = [t for t in trials if t in set(frame["trial"].to_list())]
    designs = list(dict.fromkeys(frame["design"].to_list()))
    header = f"{'RMSE':<8}" + "".join(f"{'k=' + str(t):>11}" for t in present)
    lines = [header]
    for d in designs:
        sub = dict(zip(*frame.filter(frame["design"] == d).select("trial", "rmse").to_dict(as_series=False).values()))
        lines.append(f"{d:<8}" + "".join(f"{sub[t]:>11.3e}" if t in sub else f"{'-':>11}" for t in present))
    return "\n".join(lines)
