"""Figures of section 5 (fig2-fig6) and the bound checks (fig7), as PNG files.

Everything is drawn from the analysis tables alone (``metrics``, ``samples``,
``bounds``; see :mod:`pipeline.analysis.tables`), with matplotlib's object API: each
figure is a :class:`matplotlib.figure.Figure` on its own
:class:`~matplotlib.backends.backend_agg.FigureCanvasAgg`, so nothing here
depends on, or changes, the pyplot backend or the global rc settings.
matplotlib and polars are imported inside the functions, so importing this
module is cheap.  Labels are plain Unicode text, not mathtext, whose parser
cost most of the drawing time, and titles are placed at a fixed height
(``y=1.0``): matplotlib's automatic title placement measures every tick label
of the axes again, a third of the drawing time of the twelve panels of fig7.

* ``fig2_output.png``  -- POILC output ``y_k(t)`` for all trials, with ``r(t)``
* ``fig3_error.png``   -- POILC error ``e_k(t)`` for all trials
* ``fig4_cost.png``    -- POILC performance index ``J_k`` against trial
* ``fig5_modelling_error.png`` -- modelling error (eq. 69), POILC and DDPILC
* ``fig6_rmse.png``    -- RMSE (eq. 70) against trial, every design
* ``fig7_bounds.png``  -- beyond the paper: contraction norms (Remarks 1-2),
  running products (42)/(50) with their fitted envelopes ``C lambda^k``, and
  ``||J_k - G_k||`` with ``||e_k||``; one row per design with a lifted model

A figure whose data are missing (design absent, column absent or all null) is
not drawn; non-finite values (and non-positive ones on a log axis) are left out
of a curve, and its legend entry says how many trials were left out.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from pipeline.analysis.report import DESIGN_ORDER, ordered_designs
from pipeline.outputs.palette import DESIGN_COLOURS, design_colours
from pipeline.store.reading import SOURCES_KEY
from pipeline.store.rundir import FIGURE_FILES
from pipeline.store.sweeps import SWEEP_FIGURES

if TYPE_CHECKING:  # pragma: no cover
    import polars as pl
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure


#: designs of fig5, as in the paper
MODELLING_ERROR_DESIGNS = ("poilc", "ddpilc")
#: metrics columns that make a design a row of fig7
BOUND_COLUMNS = (
    "contraction_model",
    "contraction_plant",
    "contraction_plant_input",
    "product_42",
    "product_50",
    "model_error_jacobian",
)
#: bounds.check of the fitted envelopes of fig7 (b)
FITTED_CHECKS = {"product_42": "(42) fitted", "product_50": "(50) fitted"}

FIGSIZE = (6.4, 4.0)
DPI = 150
TRIAL_CMAP = "viridis"

FILES = FIGURE_FILES


# ----------------------------------------------------------------------------- public


def draw_figures(
    metrics: pl.DataFrame,
    samples: pl.DataFrame,
    bounds: pl.DataFrame,
    out_dir: Path,
    names: Sequence[str] | None = None,
    sources: str | None = None,
) -> list[Path]:
    """Draw every figure that the tables have data for into ``out_dir`` (of ``names`` only, when
    given: file names of :data:`FILES`).

    ``out_dir`` is created if missing.  Each PNG is written atomically (a temporary
    file in ``out_dir``, then a rename), so a failure never leaves a partial file;
    the error propagates.  Returns the paths written, in figure order.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name, fig in make_figures(metrics, samples, bounds, names).items():
        path = out_dir / name
        save_png_atomic(fig, path, sources)
        written.append(path)
    return written


def make_figures(
    metrics: pl.DataFrame, samples: pl.DataFrame, bounds: pl.DataFrame, names: Sequence[str] | None = None
) -> dict[str, Figure]:
    """The figures the tables have data for, keyed by file name (see :data:`FILES`); of ``names``
    only, when given."""
    builders = {
        "fig2_output.png": lambda: fig_trials(samples, "y", reference=True),
        "fig3_error.png": lambda: fig_trials(samples, "e", reference=False),
        "fig4_cost.png": lambda: fig_cost(metrics),
        "fig5_modelling_error.png": lambda: fig_modelling_error(metrics),
        "fig6_rmse.png": lambda: fig_rmse(metrics),
        "fig7_bounds.png": lambda: fig_bounds(metrics, bounds),
    }
    unknown = sorted(set(names or ()) - set(builders))
    if unknown:
        raise ValueError(f"no figure named {', '.join(unknown)} (figures: {', '.join(FILES)})")
    figures = {name: build() for name, build in builders.items() if names is None or name in names}
    return {name: fig for name, fig in figures.items() if fig is not None}


def save_png_atomic(fig: Figure, path: Path, sources: str | None = None) -> None:
    """Save ``fig`` as PNG to ``path`` through a temporary file and a rename
    (:func:`pipeline.store.atomic.atomic_path`: nothing is left behind if it fails); ``sources``
    (the identity of the run's logs) is written in a text chunk."""
    from pipeline.store.atomic import atomic_path

    metadata = {SOURCES_KEY: sources} if sources else None
    with atomic_path(Path(path)) as tmp:
        with open(tmp, "xb") as f:
            fig.savefig(f, format="png", dpi=fig.dpi, metadata=metadata, pil_kwargs={"compress_level": 3})


# ----------------------------------------------------------------------------- figures


def fig_trials(samples: pl.DataFrame, column: str, *, reference: bool) -> Figure | None:
    """fig2 (``column="y"``, with the reference) or fig3 (``"e"``): POILC, every trial."""
    import polars as pl

    _import_matplotlib()
    from matplotlib.collections import LineCollection
    from matplotlib.colors import Normalize
    from matplotlib.ticker import MaxNLocator

    need = {"design", "trial", "t", "channel", column}
    if samples is None or not need <= set(samples.columns):
        return None
    cols = ["trial", "t", "channel", column] + (["r"] if reference and "r" in samples.columns else [])
    data = (
        samples.filter(pl.col("design") == "poilc")
        .select(cols)
        .with_columns(pl.col(column).cast(pl.Float64, strict=False))
        .filter(pl.col(column).is_not_null())
        .sort("channel", "trial", "t")
    )
    if data.height == 0:
        return None
    channels = data.get_column("channel").unique().sort().to_list()
    trials = data.get_column("trial").to_numpy()
    norm = Normalize(vmin=trials.min(), vmax=max(trials.max(), trials.min() + 1))

    height = FIGSIZE[1] if len(channels) == 1 else 2.4 * len(channels) + 0.8
    fig, axes = _figure((FIGSIZE[0], height), len(channels), 1, right=0.8, hgap=0.3, sharex=True)
    axes = axes[:, 0]
    what = "output" if column == "y" else "tracking error"
    number = 2 if column == "y" else 3
    fig.suptitle(f"Fig. {number}: POILC {what} for all trials")
    lc = None
    for ax, ch in zip(axes, channels, strict=True):
        sub = data.filter(pl.col("channel") == ch)
        tri = sub.get_column("trial").to_numpy()
        t = sub.get_column("t").to_numpy().astype(float)
        v = sub.get_column(column).to_numpy().astype(float)
        v = np.where(np.isfinite(v), v, np.nan)
        starts = np.flatnonzero(np.r_[True, tri[1:] != tri[:-1]])
        ends = np.r_[starts[1:], tri.size]
        segments = [np.column_stack((t[a:b], v[a:b])) for a, b in zip(starts, ends, strict=True)]
        lc = LineCollection(segments, cmap=TRIAL_CMAP, norm=norm, linewidths=0.9, alpha=0.85)
        lc.set_array(tri[starts].astype(float))
        ax.add_collection(lc, autolim=False)
        ys = [v[np.isfinite(v)]]
        if reference and "r" in sub.columns:
            first = sub.filter(pl.col("trial") == tri[0])
            r = first.get_column("r").cast(pl.Float64, strict=False).to_numpy().astype(float)
            tr = first.get_column("t").to_numpy().astype(float)
            ok = np.isfinite(r)
            if ok.any():
                ax.plot(tr[ok], r[ok], "k--", linewidth=2.2, label="reference r(t)", zorder=3)
                ys.append(r[ok])
                ax.legend(loc="upper right", fontsize="small")
        if column == "e":
            ax.axhline(0.0, color="0.4", linewidth=0.8, zorder=0)
        _set_limits(ax, t, np.concatenate(ys))
        label = f"{column}(t) (-)" if len(channels) == 1 else f"{column}(t), channel {ch} (-)"
        ax.set_ylabel(label)
        _grid(ax)
    axes[-1].set_xlabel("sample t")
    cbar = fig.colorbar(lc, ax=list(axes), label="trial k", fraction=0.05, pad=0.02)
    cbar.locator = MaxNLocator(integer=True)
    cbar.update_ticks()
    return fig


def fig_cost(metrics: pl.DataFrame) -> Figure | None:
    """fig4: POILC ``J_k`` against trial (log axis when every value is positive)."""
    frame = _design_frame(metrics, "poilc")
    if frame is None or not _has_data(frame, "J"):
        return None
    _, y, _ = _series(frame, "J")
    if y.size == 0:
        return None
    log = bool(np.all(y > 0))
    fig, ((ax,),) = _figure()
    _line(ax, frame, "J", log=log, color=DESIGN_COLOURS["poilc"], label="POILC", marker=".", markersize=4)
    return _finish(fig, ax, "Fig. 4: convergence of the performance index J (eq. 34)", "J_k = e_kᵀ P_k e_k (-)", log)


def fig_modelling_error(metrics: pl.DataFrame) -> Figure | None:
    """fig5: modelling error (eq. 69), in-sample and one trial ahead, POILC and DDPILC."""
    frames = {d: _design_frame(metrics, d) for d in MODELLING_ERROR_DESIGNS}
    present = {
        d: f for d, f in frames.items() if _has_data(f, "modelling_error") or _has_data(f, "modelling_error_ahead")
    }
    if "poilc" not in present:
        return None
    fig, ((ax,),) = _figure()
    colours = design_colours(present)
    drawn = False
    for d, frame in present.items():
        name = d.upper()
        drawn |= _line(ax, frame, "modelling_error", log=True, color=colours[d], label=f"{name}, in sample")
        drawn |= _line(
            ax,
            frame,
            "modelling_error_ahead",
            log=True,
            color=colours[d],
            linestyle="--",
            label=f"{name}, one trial ahead",
        )
    if not drawn:
        return None
    return _finish(fig, ax, "Fig. 5: modelling error against trial (eq. 69)", "‖y − y_m‖ / ‖y‖ (-)", True)


def fig_rmse(metrics: pl.DataFrame) -> Figure | None:
    """fig6: RMSE (eq. 70) against trial for every design, log axis."""
    if metrics is None or not {"design", "trial", "rmse"} <= set(metrics.columns):
        return None
    designs = [
        d
        for d in ordered_designs(metrics.get_column("design").to_list())
        if _has_data(_design_frame(metrics, d), "rmse")
    ]
    if not designs:
        return None
    fig, ((ax,),) = _figure()
    colours = design_colours(designs)
    drawn = False
    for d in designs:
        drawn |= _line(ax, _design_frame(metrics, d), "rmse", log=True, color=colours[d], label=_label(d))
    if not drawn:
        return None
    return _finish(fig, ax, "Fig. 6: RMSE of the tracking error against trial (eq. 70)", "RMSE (-)", True)


def _finish(fig: Figure, ax: Axes, title: str, ylabel: str, log: bool) -> Figure:
    """Title, trial axis, y label (log scale when ``log``), legend and grid of a one-panel figure against trial."""
    if log:
        _log_y(ax)
    ax.set_title(title, y=1.0)
    _trial_axis(ax)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize="small")
    _grid(ax)
    return fig


def fig_bounds(metrics: pl.DataFrame, bounds: pl.DataFrame | None) -> Figure | None:
    """fig7: bound checks per design with a lifted model (one row of three panels each)."""
    if metrics is None or not {"design", "trial"} <= set(metrics.columns):
        return None
    designs = [
        d
        for d in ordered_designs(metrics.get_column("design").to_list())
        if any(_has_data(_design_frame(metrics, d), c) for c in BOUND_COLUMNS)
    ]
    if not designs:
        return None
    # one trial axis for every panel, numbered on the bottom row only (fewer labels to lay out)
    fig, axes = _figure((12.0, 3.0 * len(designs) + 0.8), len(designs), 3, top=0.8, hgap=0.55, sharex=True)
    fig.suptitle("Beyond the paper: bound checks against trial (Remarks 1-2, eqs. 42 and 50)")
    for i, (row, d) in enumerate(zip(axes, designs, strict=True)):
        frame = _design_frame(metrics, d)
        _panel_contraction(row[0], frame, d)
        _panel_products(row[1], frame, d, _fitted(bounds, d))
        _panel_jacobian(row[2], frame, d)
        for ax in row:
            _trial_axis(ax)
            if i < len(designs) - 1:
                ax.set_xlabel("")
                ax.tick_params(axis="x", labelbottom=False)
    return fig


# ----------------------------------------------------------------------------- fig7 panels


def _panel_contraction(ax: Axes, frame, design: str) -> None:
    curves = (
        ("contraction_model", "‖I − G_k L_k‖₂", "tab:blue"),
        ("contraction_plant", "‖I − J_k L_k‖₂", "tab:orange"),
        ("contraction_plant_input", "‖I − L_k J_k‖₂", "tab:green"),
    )
    drawn = False
    for col, label, colour in curves:
        drawn |= _line(ax, frame, col, log=False, color=colour, label=label)
    ax.set_title(f"{_label(design)}: (a) contraction norms", fontsize="medium", y=1.0)
    if not drawn:
        _no_data(ax)
        return
    ax.axhline(1.0, color="k", linestyle=":", linewidth=1.2, label="Remark 1/2 threshold")
    ax.set_ylabel("norm (-)")
    ax.legend(fontsize="x-small")
    _grid(ax)


def _panel_products(ax: Axes, frame, design: str, fitted: dict[str, tuple[float, float]]) -> None:
    curves = (
        ("product_42", "‖∏_{i≤k} (I − L_i J_i)‖₂ (42)", "tab:purple"),
        ("product_50", "‖∏_{i≤k} (I − J_i L_i)‖₂ (50)", "tab:brown"),
    )
    drawn = False
    for col, label, colour in curves:
        if not _line(ax, frame, col, log=True, color=colour, label=label):
            continue
        drawn = True
        if col in fitted:
            lam, c = fitted[col]
            k = frame.get_column("trial").to_numpy().astype(float)
            with np.errstate(all="ignore"):
                env = c * lam**k
            ok = np.isfinite(env) & (env > 0)
            if ok.any():
                eq = col.split("_")[1]
                ax.plot(
                    k[ok],
                    env[ok],
                    color=colour,
                    linestyle="--",
                    linewidth=1.0,
                    label=f"({eq}) fit C λ^k, λ = {lam:.3g}, C = {c:.3g}",
                )
    _finish_panel(ax, f"{_label(design)}: (b) running products", drawn)


def _panel_jacobian(ax: Axes, frame, design: str) -> None:
    drawn = _line(ax, frame, "model_error_jacobian", log=True, color="tab:red", label="‖J_k − G_k‖₂")
    drawn |= _line(ax, frame, "norm_e", log=True, color="tab:gray", label="‖e_k‖₂")
    _finish_panel(ax, f"{_label(design)}: (c) model error and error norm", drawn)


def _finish_panel(ax: Axes, title: str, drawn: bool) -> None:
    """Title, log-scale norm axis, legend and grid of a fig7 panel ("no data" when nothing was drawn)."""
    ax.set_title(title, fontsize="medium", y=1.0)
    if not drawn:
        _no_data(ax)
        return
    _log_y(ax)
    ax.set_ylabel("norm (-)")
    ax.legend(fontsize="x-small")
    _grid(ax)


def _fitted(bounds, design: str) -> dict[str, tuple[float, float]]:
    """``{metrics column: (lambda, C)}`` for the design's finite fitted envelopes."""
    out: dict[str, tuple[float, float]] = {}
    if bounds is None or not {"design", "check", "observed", "C"} <= set(bounds.columns):
        return out
    import polars as pl

    rows = bounds.filter(pl.col("design") == design)
    checks = [str(c).strip() if c is not None else "" for c in rows.get_column("check").to_list()]
    lams = rows.get_column("observed").cast(pl.Float64, strict=False).to_numpy()
    cs = rows.get_column("C").cast(pl.Float64, strict=False).to_numpy()
    for col, check in FITTED_CHECKS.items():
        for name, lam, c in zip(checks, lams, cs, strict=True):
            if name.startswith(check) and np.isfinite(lam) and np.isfinite(c):
                out[col] = (float(lam), float(c))
                break
    return out


# ----------------------------------------------------------------------------- helpers


def _figure(
    size=FIGSIZE,
    nrows: int = 1,
    ncols: int = 1,
    *,
    left: float = 0.9,
    top: float = 0.45,
    right: float = 0.25,
    hgap: float = 0.75,
    wgap: float = 1.1,
    **subplot_kw,
):
    """A figure on an Agg canvas and its ``nrows x ncols`` axes (a 2-D array).

    Fixed margins in inches (``top``: above the first row; ``hgap``/``wgap``:
    between rows/columns, room for a title or tick labels and an axis label)
    instead of a layout engine, which would lay every figure out twice when saved.
    """
    _import_matplotlib()
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, dpi=DPI)
    FigureCanvasAgg(fig)
    width, height = size
    bottom = 0.55
    ax_w = (width - left - right - wgap * (ncols - 1)) / ncols
    ax_h = (height - top - bottom - hgap * (nrows - 1)) / nrows
    fig.subplots_adjust(
        left=left / width,
        right=1 - right / width,
        bottom=bottom / height,
        top=1 - top / height,
        wspace=wgap / ax_w,
        hspace=hgap / ax_h,
    )
    return fig, fig.subplots(nrows, ncols, squeeze=False, **subplot_kw)


def _import_matplotlib() -> None:
    """Import matplotlib without reading ``MPLBACKEND``: the figures are drawn on the Agg canvas
    itself (pyplot, whose backend that variable chooses, is never used), so a value matplotlib does
    not know (``MPLBACKEND=garbage``, which makes ``import matplotlib`` raise) is ignored, and the
    environment is left as it was."""
    import importlib
    import os
    import sys

    if "matplotlib" in sys.modules:
        return
    value = os.environ.pop("MPLBACKEND", None)
    try:
        importlib.import_module("matplotlib")
    finally:
        if value is not None:
            os.environ["MPLBACKEND"] = value


def _design_frame(metrics, design: str):
    """The design's rows of ``metrics`` sorted by trial, or None."""
    if metrics is None or not {"design", "trial"} <= set(metrics.columns):
        return None
    import polars as pl

    frame = metrics.filter(pl.col("design") == design)
    return frame.sort("trial") if frame.height else None


def _has_data(frame, column: str) -> bool:
    return frame is not None and column in frame.columns and frame.get_column(column).null_count() < frame.height


def _series(frame, column: str, *, log: bool = False) -> tuple[np.ndarray, np.ndarray, int]:
    """Trials and plottable values of ``column``, and the number of non-null values left out.

    Plottable means finite, and positive too when ``log``.
    """
    import polars as pl

    s = frame.get_column(column).cast(pl.Float64, strict=False)
    null = s.is_null().to_numpy()
    y = s.to_numpy().astype(float)
    x = frame.get_column("trial").to_numpy()
    ok = np.isfinite(y) & ~null
    if log:
        ok &= y > 0
    return x[ok], y[ok], int(np.count_nonzero(~ok & ~null))


def _line(ax: Axes, frame, column: str, *, log: bool, label: str, **kwargs) -> bool:
    """Plot the design's ``column`` against trial; False when there is nothing to plot."""
    if not _has_data(frame, column):
        return False
    x, y, left_out = _series(frame, column, log=log)
    if y.size == 0:
        return False
    if left_out:
        what = "non-finite/non-positive" if log else "non-finite"
        label = f"{label} ({left_out} {what} not shown)"
    kwargs.setdefault("linewidth", 1.4)
    if y.size == 1:
        kwargs.setdefault("marker", "o")
    ax.plot(x, y, label=label, **kwargs)
    return True


def _label(design: str) -> str:
    return design.upper() if design in DESIGN_ORDER else design


def _set_limits(ax: Axes, x: np.ndarray, y: np.ndarray) -> None:
    x = x[np.isfinite(x)]
    y = y[np.isfinite(y)]
    if x.size:
        lo, hi = float(x.min()), float(x.max())
        ax.set_xlim(lo, hi if hi > lo else lo + 1)
    if y.size:
        lo, hi = float(y.min()), float(y.max())
        pad = 0.05 * (hi - lo) if hi > lo else max(abs(lo), 1.0) * 0.05
        ax.set_ylim(lo - pad, hi + pad)


def _log_y(ax: Axes) -> None:
    """A log y axis with plain-text tick labels (:func:`unicode_log_formatter`); minor ticks only
    when it spans few decades (where they carry labels).

    Over many decades the unlabelled minor ticks add clutter, and most of the
    drawing time.
    """
    from matplotlib.ticker import NullLocator

    ax.set_yscale("log")
    ax.yaxis.set_major_formatter(unicode_log_formatter())
    ax.yaxis.set_minor_formatter(unicode_log_formatter())
    lo, hi = ax.get_ylim()
    if lo > 0 and hi / lo > 1e3:
        ax.yaxis.set_minor_locator(NullLocator())


_SUPERSCRIPT = str.maketrans("0123456789-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻")


def mathtext_to_unicode(label: str) -> str:
    """A log-axis tick label of matplotlib's (``$\\mathdefault{2\\times10^{-3}}$``) as plain text
    (``2×10⁻³``); any other label unchanged."""
    import re

    match = re.fullmatch(r"\$\\mathdefault\{(.*)\}\$", label)
    if match is None:
        return label
    text = match.group(1).replace("\\times", "×")
    return re.sub(r"\^\{(-?\d+)\}", lambda m: m.group(1).translate(_SUPERSCRIPT), text).replace("-", "−")


def unicode_log_formatter():
    """The formatter matplotlib gives a log axis (``LogFormatterSciNotation``, base 10, for major and
    minor ticks), its labels as plain Unicode text: the same ticks and numbers without the
    mathtext parser, which took about a third of the drawing time of the figures."""
    from matplotlib.ticker import LogFormatterSciNotation

    class UnicodeLogFormatter(LogFormatterSciNotation):
        def __call__(self, x, pos=None):
            return mathtext_to_unicode(super().__call__(x, pos))

    return UnicodeLogFormatter(10.0)


def _trial_axis(ax: Axes) -> None:
    from matplotlib.ticker import MaxNLocator

    ax.set_xlabel("trial k")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))


def _grid(ax: Axes) -> None:
    ax.grid(True, which="major", alpha=0.3)


def _no_data(ax: Axes) -> None:
    ax.text(0.5, 0.5, "no data", transform=ax.transAxes, ha="center", va="center", color="0.5")
    ax.set_xticks([])
    ax.set_yticks([])


# ----------------------------------------------------------------------------- sweeps

#: the figures of a sweep directory (``figures SWEEP_DIR``), from ``sweep_metrics.parquet``
SWEEP_FILES = SWEEP_FIGURES


def draw_sweep_figures(stats: pl.DataFrame, out_dir: Path, grid: dict[str, dict] | None = None) -> list[Path]:
    """fig6 and fig5 of a sweep (median lines, inter-quartile bands) into ``out_dir``, and for a
    one-parameter grid (``grid``: each point's ``{key: value}``, see :func:`grid_axis`) the RMSE against
    that parameter (:func:`fig_grid`); the paths written."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    figures = {
        "fig5_modelling_error_sweep.png": fig_sweep(
            stats,
            "modelling_error",
            MODELLING_ERROR_DESIGNS,
            "Fig. 5 over seeds: modelling error (eq. 69), in sample",
            "‖y − y_m‖ / ‖y‖ (-)",
        ),
        "fig6_rmse_sweep.png": fig_sweep(stats, "rmse", None, "Fig. 6 over seeds: RMSE (eq. 70)", "RMSE (-)"),
        GRID_FIGURE: fig_grid(stats, grid_axis(grid)),
    }
    written = []
    for name, fig in figures.items():
        if fig is not None:
            save_png_atomic(fig, out_dir / name)
            written.append(out_dir / name)
    return written


def fig_sweep(stats: pl.DataFrame, metric: str, designs, title: str, ylabel: str) -> Figure | None:
    """The median of ``metric`` against trial per design with its inter-quartile band (log axis);
    one panel per grid point.  ``designs`` None: every design with data."""
    import polars as pl

    if stats is None or not stats.height or f"{metric}_median" not in stats.columns:
        return None
    points = list(dict.fromkeys(stats.get_column("point").to_list()))
    available = ordered_designs(stats.get_column("design").to_list())
    chosen = [d for d in available if designs is None or d in designs]
    frames = {
        (p, d): stats.filter((pl.col("point") == p) & (pl.col("design") == d)).sort("trial")
        for p in points
        for d in chosen
    }
    frames = {k: f for k, f in frames.items() if f.height and f.get_column(f"{metric}_median").null_count() < f.height}
    if not frames:
        return None
    colours = design_colours(chosen)
    ncols = len(points)
    fig, axes = _figure((FIGSIZE[0] * min(ncols, 6) ** 0.8 if ncols > 1 else FIGSIZE[0], FIGSIZE[1]), 1, ncols)
    for ax, p in zip(axes[0], points, strict=True):
        drawn = False
        for d in chosen:
            f = frames.get((p, d))
            if f is None:
                continue
            x = f.get_column("trial").to_numpy()
            med, lo, hi = (
                f.get_column(f"{metric}_{s}").cast(pl.Float64).to_numpy().astype(float)
                for s in ("median", "q25", "q75")
            )
            ok = np.isfinite(med) & (med > 0)
            band = ok & np.isfinite(lo) & np.isfinite(hi) & (lo > 0)
            if not ok.any():
                continue
            runs = int(cast(int, f.get_column("runs").max()))  # f has rows: a number
            ax.fill_between(x[band], lo[band], hi[band], color=colours[d], alpha=0.25, linewidth=0)
            ax.plot(x[ok], med[ok], color=colours[d], linewidth=1.4, label=f"{_label(d)} (median, {runs} runs)")
            drawn = True
        if not drawn:
            _no_data(ax)
            continue
        _log_y(ax)
        _trial_axis(ax)
        ax.set_ylabel(ylabel)
        ax.set_title(p if ncols > 1 else title, fontsize="small" if ncols > 1 else None, y=1.0)
        ax.legend(fontsize="x-small", title="bands: interquartile range", title_fontsize="x-small")
        _grid(ax)
    if ncols > 1:
        fig.suptitle(title)
    return fig


#: the figure of a one-parameter grid: RMSE at trial 20 and at the last trial against the parameter
GRID_FIGURE = "fig_grid_rmse.png"
#: the earlier trial the grid figure shows beside the last one (0-based: the 21st trial)
GRID_EARLY_TRIAL = 20


def grid_axis(grid: dict[str, dict] | None) -> tuple[str, list[tuple[str, Any]]] | None:
    """``(key, [(point, value), ...])`` ordered by value when the sweep's grid varies exactly one key over
    at least two values (``grid``: point label -> ``{key: value}``, as ``sweep.json`` records it), else None."""
    if not grid:
        return None
    keys = {k for values in grid.values() for k in values}
    if len(keys) != 1:
        return None
    key = keys.pop()
    # the grid's order (the sweep record's)
    pairs: list[tuple[str, Any]] = list({p: v.get(key) for p, v in grid.items()}.items())
    if len(pairs) < 2:
        return None
    if all(_is_number(v) for _, v in pairs):
        pairs.sort(key=lambda pv: pv[1])
    return key, pairs


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def fig_grid(stats: pl.DataFrame, axis: tuple[str, list[tuple[str, Any]]] | None) -> Figure | None:
    """The RMSE (true output, ``rmse``) at trial :data:`GRID_EARLY_TRIAL` and at the last trial against the
    grid's one parameter: per design the median over the runs with its inter-quartile band; log RMSE axis,
    the parameter's values on a linear axis (categories, evenly spaced, when they are not all numbers)."""
    import polars as pl

    if axis is None or stats is None or not stats.height or "rmse_median" not in stats.columns:
        return None
    key, pairs = axis
    numeric = all(_is_number(v) for _, v in pairs)
    xs = [float(v) if numeric else float(i) for i, (_, v) in enumerate(pairs)]
    designs = ordered_designs(stats.get_column("design").to_list())
    colours = design_colours(designs)
    last = int(cast(int, stats.get_column("trial").max()))  # stats has rows: a number
    panels = sorted({t for t in (GRID_EARLY_TRIAL, last) if t <= last})
    fig, axes = _figure((FIGSIZE[0] * 1.6, FIGSIZE[1]), 1, len(panels))
    drawn_any = False
    x: float | np.ndarray  # a point's parameter value, then a design's values as an array
    for ax, trial in zip(axes[0], panels, strict=True):
        drawn = False
        have: set[float] = set()  # the parameter values some design has a value at
        for d in designs:
            rows = []
            for x, (point, _) in zip(xs, pairs, strict=True):
                f = stats.filter((pl.col("point") == point) & (pl.col("design") == d) & (pl.col("trial") == trial))
                if f.height:
                    rows.append(
                        (
                            x,
                            *(f.get_column(f"rmse_{s}").cast(pl.Float64).item() for s in ("median", "q25", "q75")),
                            int(f.get_column("runs").item()),
                        )
                    )
            rows = [r for r in rows if r[1] is not None and np.isfinite(r[1]) and r[1] > 0]
            if not rows:
                continue
            have.update(r[0] for r in rows)
            x, med, lo, hi, runs = (np.array(c, dtype=float) for c in zip(*rows, strict=True))
            band = np.isfinite(lo) & np.isfinite(hi) & (lo > 0)
            ax.fill_between(x[band], lo[band], hi[band], color=colours[d], alpha=0.25, linewidth=0)
            ax.plot(
                x,
                med,
                color=colours[d],
                linewidth=1.4,
                marker="o",
                markersize=3,
                label=f"{_label(d)} (median, {int(runs.min())} runs)",
            )
            drawn = True
        if not drawn:
            _no_data(ax)
            continue
        drawn_any = True
        _log_y(ax)
        # a value where no run reached this trial (every run diverged or failed) is marked, not left out
        for x in (x for x in xs if x not in have):
            ax.axvline(x, color="0.5", linestyle=":", linewidth=1)
            ax.annotate(
                "no run reached this trial",
                (x, 0.5),
                xycoords=("data", "axes fraction"),
                rotation=90,
                fontsize="x-small",
                color="0.35",
                ha="right",
                va="center",
            )
        ax.set_xlim(min(xs) - 0.05 * (max(xs) - min(xs)), max(xs) + 0.05 * (max(xs) - min(xs)))
        if not numeric:
            ax.set_xticks(xs, [json.dumps(v) for _, v in pairs], fontsize="small")
        ax.set_xlabel(key)
        ax.set_ylabel("RMSE of the true output (-)")
        ax.set_title(f"trial {trial}" + (" (the last)" if trial == last else ""), fontsize="medium", y=1.0)
        ax.legend(fontsize="x-small", title="bands: interquartile range", title_fontsize="x-small")
        _grid(ax)
    if not drawn_any:
        return None
    fig.suptitle(f"RMSE against {key}")
    return fig
