"""The text reports of the analysis: the run summary, the RMSE table, the bound-check report,
a sweep's summary, and the order in which designs are shown."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, cast

import numpy as np

if TYPE_CHECKING:
    from pipeline.analysis.sweep_stats import SweepTables


def bounds_report(rows: Sequence[dict]) -> str:
    """The bound-check rows as readable text, grouped by design."""
    lines: list[str] = []
    current = None
    for r in rows:
        if r["design"] != current:
            current = r["design"]
            lines += [""] if lines else []
            lines.append(f"== {current} ==")
        verdict = "n/a" if r["holds"] is None else "holds" if r["holds"] else "FAILS"
        limit = "" if not np.isfinite(r["limit"]) else f" vs {r['limit']:.4g}"
        margin = "" if not np.isfinite(r["margin"]) else f" (margin {r['margin']:+.3g})"
        C = "" if r["C"] is None else f", C = {r['C']:.4g}"
        observed = "" if r["holds"] is None and not np.isfinite(r["observed"]) else f": {r['observed']:.4g}"
        lines.append(f"  {verdict:<6} {r['check']}{observed}{limit}{margin}{C}")
        if r["note"]:
            lines.append(f"         {r['note']}")
    return "\n".join(lines)


#: trials shown in the run summary, where they exist
SUMMARY_TRIALS = (0, 5, 10, 20, 50, 99)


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
        trial_rmse = frame.filter(frame["design"] == d).select("trial", "rmse").to_dict(as_series=False).values()
        sub = dict(zip(*trial_rmse, strict=True))
        lines.append(f"{d:<8}" + "".join(f"{sub[t]:>11.3e}" if t in sub else f"{'-':>11}" for t in present))
    return "\n".join(lines)


def run_summary(tables) -> str:
    """RMSE, modelling error, J and contraction norms at a few trials per design, and the bound-check verdicts."""
    import polars as pl

    from pipeline.analysis.report import SUMMARY_TRIALS

    frame = tables.metrics
    shown = [
        c
        for c in (
            "rmse",
            "modelling_error",
            "modelling_error_ahead",
            "J",
            "contraction_model",
            "contraction_plant",
            "product_42",
        )
        if c in frame.columns
    ]
    trials = set(SUMMARY_TRIALS)
    rows = frame.filter(pl.col("trial").is_in(list(trials))).select("design", "trial", *shown).rows()
    widths = [max(len(c), 10) + 2 for c in shown]
    header = f"{'design':<8}{'trial':>6}" + "".join(f"{c:>{w}}" for c, w in zip(shown, widths, strict=True))
    lines = [header]
    for design, trial, *values in rows:
        cells = "".join(f"{'-':>{w}}" if v is None else f"{v:>{w}.4e}" for v, w in zip(values, widths, strict=True))
        lines.append(f"{design:<8}{trial:>6}{cells}")
    bounds = tables.bounds
    lines.append("")
    for design in dict.fromkeys(bounds["design"].to_list()):
        sub = bounds.filter(pl.col("design") == design)
        failed = sub.filter(pl.col("holds") == False)["check"].to_list()  # noqa: E712 (null: undetermined)
        held = sub.filter(pl.col("holds") == True).height  # noqa: E712
        unavailable = sub.filter(pl.col("note").str.starts_with("not available")).height
        undetermined = sub.height - held - len(failed) - unavailable
        lines.append(
            f"{design}: {held} of {sub.height} bound checks hold"
            + (f", {undetermined} undetermined" if undetermined else "")
            + (f", {unavailable} not available (measured trials: no plant Jacobian)" if unavailable else "")
            + (f"; fails: {'; '.join(failed)}" if failed else "")
        )
    return "\n".join(lines)


def sweep_summary(tables: SweepTables, trials=(0, 5, 10, 20, 50, 99)) -> str:
    """Median RMSE [quartiles] at a few trials (and the last) per grid point and design, the share of
    runs where each bound check held, and the run counts."""
    import polars as pl

    from pipeline.analysis.report import ordered_designs

    counts = tables.runs.group_by("status").len().sort("status").rows()
    lines = ["runs: " + ", ".join(f"{n} {status}" for status, n in counts)]
    for (point,), frame in tables.metrics.group_by("point", maintain_order=True):
        if point:
            lines.append(f"\n== {point} ==")
        have = set(frame["trial"].to_list())
        shown = sorted({t for t in trials if t in have} | {max(have)})
        lines.append(f"{'RMSE median [q25, q75]':<24}" + "".join(f"{'k=' + str(t):>32}" for t in shown))
        for design in ordered_designs(frame["design"].to_list()):
            sub = frame.filter(pl.col("design") == design)
            cells = []
            for t in shown:
                row = sub.filter(pl.col("trial") == t)
                r = row.row(0, named=True) if row.height else None
                cells.append(
                    "-"
                    if r is None or r["rmse_median"] is None
                    else f"{r['rmse_median']:.3e} [{r['rmse_q25']:.2e}, {r['rmse_q75']:.2e}]"
                )
            runs = cast(int, sub["runs"].max())  # the design has rows: a number
            lines.append(f"{design} ({int(runs)} runs)".ljust(24) + "".join(f"{c:>32}" for c in cells))
    b = tables.bounds
    if b.height:
        lines.append("\nbound checks: share of the runs where the hypothesis held")
        for (point,), frame in b.group_by("point", maintain_order=True):
            for design in ordered_designs(frame["design"].to_list()):
                sub = frame.filter(pl.col("design") == design)
                shown = [
                    f"{short_check(r['check'])} {_share(r['share_held'])}"
                    for r in sub.iter_rows(named=True)
                    if not r["check"].startswith("Assumption 1")
                ]
                lines.append(f"  {(point + ' ') if point else ''}{design}: " + "; ".join(shown))
    return "\n".join(lines)


def short_check(check: str) -> str:
    """A bound check's name without its formula: ``Remark 1``, ``(42) fitted``, ``sup ||u_k|| <= beta_u``."""
    head, _, rest = check.partition(": ")
    return rest if head.startswith("Theorem") else head


def _share(value) -> str:
    return "n/a" if value is None or not np.isfinite(value) else f"{100 * value:.0f}%"


#: the paper's four designs, in legend order, with their fixed colours
DESIGN_ORDER = ("poilc", "ptype", "ddoilc", "ddpilc")


def ordered_designs(designs) -> list[str]:
    """The paper's designs in :data:`DESIGN_ORDER`, then any others in order of appearance."""
    seen = list(dict.fromkeys(designs))
    return [d for d in DESIGN_ORDER if d in seen] + [d for d in seen if d not in DESIGN_ORDER]
