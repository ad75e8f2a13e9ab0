"""Figures from synthetic analysis tables: files, PNG validity, skipping, atomicity, content."""

from __future__ import annotations

import os

import numpy as np
import polars as pl
import pytest

from pipeline.analysis.report import DESIGN_ORDER
from pipeline.outputs import figures
from pipeline.outputs.figures import FILES, draw_figures, make_figures

DESIGNS = DESIGN_ORDER
LIFTED = ("poilc", "ddoilc", "ddpilc")
BOUND_COLUMNS = (
    "contraction_model",
    "contraction_model_rho",
    "contraction_plant",
    "contraction_plant_input",
    "model_error_jacobian",
    "product_42",
    "product_50",
)


def reference(n: int) -> np.ndarray:
    t = np.arange(1, n + 1)
    return 0.8 * np.sin(2 * np.pi * t / 50) + 2 * np.sin(2 * np.pi * t / 25) + np.sin(2 * np.pi * t / 10)


def make_metrics(designs=DESIGNS, trials=6, *, nan_design="ddoilc", null_bounds_design="ddoilc") -> pl.DataFrame:
    """One row per design x trial, following the analysis schema.

    ``nan_design`` gets NaN/inf RMSE at some trials; ``null_bounds_design`` has all
    bound columns null.  ptype has no lifted model: null modelling error and bounds.
    """
    rows = []
    for j, d in enumerate(designs):
        for k in range(trials):
            rate = 0.6 + 0.08 * j
            rmse = 2.0 * rate**k
            if d == nan_design and k in (2, trials - 1):
                rmse = np.nan if k == 2 else np.inf
            lifted = d in LIFTED
            row = {
                "design": d,
                "trial": k,
                "rmse": rmse,
                "modelling_error": (0.3 * 0.8**k if lifted and (d == "poilc" or k > 0) else None),
                "modelling_error_ahead": (0.4 * 0.8**k if lifted and k > 0 else None),
                "J": (10.0 * 0.5**k if d == "poilc" else None),
                "norm_e": rmse * np.sqrt(10),
                "norm_u": 1.0 + 0.1 * k,
                "spectral_radius": 0.9,
            }
            has_bounds = lifted and d != null_bounds_design
            values = {
                "contraction_model": 0.7 + 0.01 * k,
                "contraction_model_rho": 0.6,
                "contraction_plant": 0.8 - 0.01 * k,
                "contraction_plant_input": 0.9,
                "model_error_jacobian": 0.2 * 0.9**k,
                "product_42": 0.9 ** (k + 1),
                "product_50": 0.85 ** (k + 1),
            }
            row.update({c: (values[c] if has_bounds else None) for c in BOUND_COLUMNS})
            rows.append(row)
    schema = {"design": pl.String, "trial": pl.Int64, "spectral_radius": pl.Float64}
    schema.update(
        {c: pl.Float64 for c in ("rmse", "modelling_error", "modelling_error_ahead", "J", "norm_e", "norm_u")}
    )
    schema.update({c: pl.Float64 for c in BOUND_COLUMNS})
    return pl.DataFrame(rows, schema=schema)


def make_samples(designs=DESIGNS, trials=6, n=10, channels=1) -> pl.DataFrame:
    r = reference(n)
    design, trial, t, channel, rr, yy, ee, uu = ([] for _ in range(8))
    rng = np.random.default_rng(0)
    for d in designs:
        for k in range(trials):
            for ch in range(channels):
                y = r * (1 - 0.7 ** (k + 1)) + 0.01 * rng.standard_normal(n)
                design += [d] * n
                trial += [k] * n
                t += list(range(1, n + 1))
                channel += [ch] * n
                rr += list(r)
                yy += list(y)
                ee += list(r - y)
                uu += list(0.1 * y)
    return pl.DataFrame(
        {"design": design, "trial": trial, "t": t, "channel": channel, "r": rr, "y": yy, "e": ee, "u": uu},
        schema={
            "design": pl.String,
            "trial": pl.Int64,
            "t": pl.Int64,
            "channel": pl.Int64,
            "r": pl.Float64,
            "y": pl.Float64,
            "e": pl.Float64,
            "u": pl.Float64,
        },
    )


def make_bounds(designs=("poilc", "ddpilc")) -> pl.DataFrame:
    rows = []
    for d in designs:
        rows += [
            {
                "design": d,
                "check": "Remark 1: ||I - L_k J_k|| < 1",
                "observed": 0.9,
                "limit": 1.0,
                "holds": True,
                "margin": 0.1,
                "C": None,
                "note": "",
            },
            {
                "design": d,
                "check": "(42) fitted",
                "observed": 0.9,
                "limit": 1.0,
                "holds": True,
                "margin": 0.1,
                "C": 0.95,
                "note": "least squares",
            },
            {
                "design": d,
                "check": "(50) fitted",
                "observed": 0.85,
                "limit": 1.0,
                "holds": True,
                "margin": 0.15,
                "C": 0.9,
                "note": "least squares",
            },
        ]
    return pl.DataFrame(
        rows,
        schema={
            "design": pl.String,
            "check": pl.String,
            "observed": pl.Float64,
            "limit": pl.Float64,
            "holds": pl.Boolean,
            "margin": pl.Float64,
            "C": pl.Float64,
            "note": pl.String,
        },
    )


@pytest.fixture
def tables():
    return make_metrics(), make_samples(), make_bounds()


def assert_png(path):
    from matplotlib.image import imread

    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = imread(path)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200
    flat = img.reshape(-1, img.shape[2])
    assert not np.all(flat == flat[0]), f"{path.name} is blank"


def test_all_figures_written_as_valid_pngs(tmp_path, tables):
    out = tmp_path / "figures" / "nested"
    paths = draw_figures(*tables, out)
    assert [p.name for p in paths] == list(FILES)
    assert all(p.parent == out for p in paths)
    for p in paths:
        assert_png(p)
    # nothing else left behind (no temporary files)
    assert sorted(p.name for p in out.iterdir()) == sorted(FILES)


def test_only_ptype_draws_rmse_only(tmp_path):
    metrics = make_metrics(designs=("ptype",))
    samples = make_samples(designs=("ptype",))
    bounds = make_bounds(designs=())
    paths = draw_figures(metrics, samples, bounds, tmp_path)
    assert [p.name for p in paths] == ["fig6_rmse.png"]
    assert_png(paths[0])


def test_missing_columns_and_empty_tables_skip(tmp_path):
    metrics = make_metrics().drop("J", "modelling_error", "modelling_error_ahead", *BOUND_COLUMNS)
    samples = make_samples().drop("y")
    # draw_figures writes exactly the figures make_figures returns (checked above)
    assert list(make_figures(metrics, samples, make_bounds())) == ["fig3_error.png", "fig6_rmse.png"]
    assert list(make_figures(metrics, samples.drop("e"), make_bounds().drop("C"))) == ["fig6_rmse.png"]
    assert list(make_figures(metrics.drop("rmse"), samples, make_bounds())) == ["fig3_error.png"]

    empty_metrics = make_metrics().clear()
    empty_samples = make_samples().clear()
    empty_bounds = make_bounds().clear()
    assert draw_figures(empty_metrics, empty_samples, empty_bounds, tmp_path / "empty") == []
    assert list((tmp_path / "empty").iterdir()) == []


def test_all_null_columns_skip():
    metrics = make_metrics().with_columns(
        pl.lit(None, dtype=pl.Float64).alias(c)
        for c in ("J", "modelling_error", "modelling_error_ahead", *BOUND_COLUMNS)
    )
    samples = make_samples().with_columns(pl.lit(None, dtype=pl.Float64).alias("e"))
    assert list(make_figures(metrics, samples, make_bounds())) == ["fig2_output.png", "fig6_rmse.png"]


def test_no_bounds_table_still_draws_fig7(tmp_path, tables):
    metrics, samples, _ = tables
    figs = make_figures(metrics, samples, make_bounds(designs=()))
    assert "fig7_bounds.png" in figs
    fig = figs["fig7_bounds.png"]
    labels = [l.get_label() for ax in fig.axes for l in ax.get_lines()]
    assert not any("fit" in lab for lab in labels)


def test_atomic_write_leaves_nothing_on_failure(tmp_path, tables, monkeypatch):
    from matplotlib.figure import Figure

    def broken(self, fname, *args, **kwargs):
        fname.write(b"\x89PNG partial")
        raise RuntimeError("disk full")

    monkeypatch.setattr(Figure, "savefig", broken)
    out = tmp_path / "figs"
    with pytest.raises(RuntimeError, match="disk full"):
        draw_figures(*tables, out)
    assert list(out.iterdir()) == []


def test_atomic_write_replaces_existing_file(tmp_path):
    path = tmp_path / "fig6_rmse.png"
    path.write_bytes(b"old")
    fig, _ = figures._figure()
    fig.axes[0].plot([0, 1], [1, 0])
    figures.save_png_atomic(fig, path)
    assert_png(path)
    assert [p.name for p in tmp_path.iterdir()] == ["fig6_rmse.png"]
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask  # not mkstemp's 0o600


def test_fig6_content(tables):
    metrics, samples, bounds = tables
    fig = make_figures(metrics, samples, bounds)["fig6_rmse.png"]
    (ax,) = fig.axes
    assert ax.get_yscale() == "log"
    assert ax.get_xlabel() == "trial k" and "RMSE" in ax.get_ylabel()
    assert "Fig. 6" in fig.axes[0].get_title()
    lines = ax.get_lines()
    assert len(lines) == len(DESIGNS)
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    for line, design, text in zip(lines, DESIGNS, legend, strict=True):
        frame = metrics.filter(pl.col("design") == design).sort("trial")
        rmse = frame["rmse"].to_numpy()
        ok = np.isfinite(rmse)
        np.testing.assert_array_equal(line.get_xdata(), frame["trial"].to_numpy()[ok])
        np.testing.assert_array_equal(line.get_ydata(), rmse[ok])
        assert text.startswith(design.upper())
        assert line.get_label() == text
        assert (design == "ddoilc") == ("2 non-finite" in text)
    # fixed colours in the paper's order
    from matplotlib.colors import to_hex

    assert [to_hex(l.get_color()) for l in lines] == [to_hex(figures.DESIGN_COLOURS[d]) for d in DESIGNS]


def test_fig6_design_order_and_extra_colours():
    metrics = make_metrics(designs=("zeta", "ddpilc", "alpha", "poilc"), nan_design=None)
    fig = make_figures(metrics, make_samples().clear(), make_bounds())["fig6_rmse.png"]
    lines = fig.axes[0].get_lines()
    assert [l.get_label() for l in lines] == ["POILC", "DDPILC", "zeta", "alpha"]
    colours = {l.get_color() for l in lines}
    assert len(colours) == 4


def test_fig2_fig3_content(tables):
    from matplotlib.collections import LineCollection

    metrics, samples, bounds = tables
    figs = make_figures(metrics, samples, bounds)
    for name, col in (("fig2_output.png", "y"), ("fig3_error.png", "e")):
        fig = figs[name]
        ax = fig.axes[0]
        (lc,) = [c for c in ax.collections if isinstance(c, LineCollection)]
        segments = lc.get_segments()
        assert len(segments) == 6
        poilc = samples.filter(pl.col("design") == "poilc", pl.col("trial") == 3).sort("t")
        np.testing.assert_allclose(segments[3][:, 1], poilc[col].to_numpy())
        np.testing.assert_allclose(segments[3][:, 0], poilc["t"].to_numpy())
        np.testing.assert_array_equal(lc.get_array(), np.arange(6))
        assert ax.get_xlabel() == "sample t"
        assert fig.axes[-1].get_ylabel() == "trial k"  # the colorbar
    ref = [l for l in figs["fig2_output.png"].axes[0].get_lines() if l.get_label() == "reference r(t)"]
    assert len(ref) == 1 and ref[0].get_linestyle() == "--"
    np.testing.assert_allclose(ref[0].get_ydata(), reference(10))


def test_fig2_one_panel_per_output_channel():
    samples = make_samples(channels=2)
    # an input-only channel: u exists, y/e/r null
    extra = make_samples().with_columns(
        pl.lit(2, dtype=pl.Int64).alias("channel"), *(pl.lit(None, dtype=pl.Float64).alias(c) for c in ("r", "y", "e"))
    )
    fig = figures.fig_trials(pl.concat([samples, extra]), "y", reference=True)
    panels = [ax for ax in fig.axes if ax.get_ylabel().startswith("y(t)")]
    assert len(panels) == 2


def test_fig2_nan_samples_are_tolerated(tmp_path):
    samples = make_samples().with_columns(
        pl.when(pl.col("trial") == 1, pl.col("t") == 4).then(float("nan")).otherwise(pl.col("y")).alias("y")
    )
    fig = figures.fig_trials(samples, "y", reference=True)
    assert np.all(np.isfinite(fig.axes[0].get_ylim()))
    figures.save_png_atomic(fig, tmp_path / "fig2_output.png")
    assert_png(tmp_path / "fig2_output.png")


def test_fig4_fig5_content(tables):
    metrics, samples, bounds = tables
    figs = make_figures(metrics, samples, bounds)
    ax = figs["fig4_cost.png"].axes[0]
    assert ax.get_yscale() == "log"
    (line,) = ax.get_lines()
    np.testing.assert_allclose(line.get_ydata(), 10.0 * 0.5 ** np.arange(6))

    ax = figs["fig5_modelling_error.png"].axes[0]
    assert ax.get_yscale() == "log"
    lines = {l.get_label(): l for l in ax.get_lines()}
    assert set(lines) == {"POILC, in sample", "POILC, one trial ahead", "DDPILC, in sample", "DDPILC, one trial ahead"}
    assert lines["POILC, one trial ahead"].get_linestyle() == "--"
    assert lines["POILC, in sample"].get_linestyle() == "-"
    np.testing.assert_array_equal(lines["DDPILC, in sample"].get_xdata(), np.arange(1, 6))


def test_fig4_linear_when_not_positive(tables):
    metrics, samples, bounds = tables
    metrics = metrics.with_columns(pl.when(pl.col("trial") == 5).then(0.0).otherwise(pl.col("J")).alias("J"))
    ax = make_figures(metrics, samples, bounds)["fig4_cost.png"].axes[0]
    assert ax.get_yscale() == "linear"
    assert len(ax.get_lines()[0].get_ydata()) == 6


def test_fig7_content(tables):
    metrics, samples, bounds = tables
    fig = make_figures(metrics, samples, bounds)["fig7_bounds.png"]
    # ddoilc has all-null bound columns and ptype no lifted model: poilc and ddpilc rows only
    assert len(fig.axes) == 6
    titles = [ax.get_title() for ax in fig.axes]
    assert titles[0].startswith("POILC: (a)") and titles[3].startswith("DDPILC: (a)")
    a, b, c = fig.axes[:3]
    a_labels = [l.get_label() for l in a.get_lines()]
    assert len(a_labels) == 4 and a_labels[-1] == "Remark 1/2 threshold"
    np.testing.assert_array_equal(a.get_lines()[-1].get_ydata(), [1, 1])
    assert b.get_yscale() == "log" and c.get_yscale() == "log"
    fits = [l for l in b.get_lines() if "fit" in l.get_label()]
    assert len(fits) == 2
    k = np.arange(6)
    np.testing.assert_allclose(fits[0].get_ydata(), 0.95 * 0.9**k)
    np.testing.assert_allclose(fits[1].get_ydata(), 0.9 * 0.85**k)
    assert len(c.get_lines()) == 2


def test_fig7_partial_columns(tables):
    metrics, samples, bounds = tables
    metrics = metrics.with_columns(
        pl.when(pl.col("design") == "ddpilc").then(None).otherwise(pl.col(c)).alias(c)
        for c in ("product_42", "product_50", "model_error_jacobian")
    )
    fig = make_figures(metrics, samples, bounds)["fig7_bounds.png"]
    assert len(fig.axes) == 6
    ddpilc_b = fig.axes[4]
    assert ddpilc_b.get_lines() == [] and any(t.get_text() == "no data" for t in ddpilc_b.texts)


def test_a_subset_of_the_figures_is_drawn_alone(tmp_path, tables):
    paths = draw_figures(*tables, tmp_path, ["fig7_bounds.png", "fig2_output.png"])
    assert [p.name for p in paths] == ["fig2_output.png", "fig7_bounds.png"]  # in figure order
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig2_output.png", "fig7_bounds.png"]
    with pytest.raises(ValueError, match="no figure named fig9.png"):
        make_figures(*tables, ["fig9.png"])


@pytest.mark.parametrize(
    "label, text",
    [
        ("$\\mathdefault{10^{-3}}$", "10⁻³"),
        ("$\\mathdefault{10^{12}}$", "10¹²"),
        ("$\\mathdefault{2\\times10^{-1}}$", "2×10⁻¹"),
        ("$\\mathdefault{10^{0}}$", "10⁰"),
        ("$\\mathdefault{0.5}$", "0.5"),
        ("", ""),
        ("plain", "plain"),
    ],
)
def test_log_tick_labels_become_plain_text(label, text):
    assert figures.mathtext_to_unicode(label) == text


def test_log_axes_keep_matplotlibs_ticks_and_numbers_without_mathtext():
    """The Unicode formatter labels the same ticks with the same numbers as matplotlib's own."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import LogFormatterSciNotation

    for lo, hi in ((1e-9, 10.0), (0.3, 4.0), (2.0, 30.0)):
        labels = {}
        for own in (False, True):
            fig = Figure()
            FigureCanvasAgg(fig)
            ax = fig.add_subplot()
            ax.plot([0, 1], [lo, hi])
            if own:
                figures._log_y(ax)
            else:
                ax.set_yscale("log")
                if hi / lo > 1e3:
                    from matplotlib.ticker import NullLocator

                    ax.yaxis.set_minor_locator(NullLocator())
                assert isinstance(ax.yaxis.get_major_formatter(), LogFormatterSciNotation)
            fig.canvas.draw()
            labels[own] = [
                (t.get_position()[1], t.get_text())
                for t in ax.yaxis.get_ticklabels() + ax.yaxis.get_ticklabels(minor=True)
                if t.get_text()
            ]
        assert labels[False], (lo, hi)
        assert [(y, figures.mathtext_to_unicode(s)) for y, s in labels[False]] == labels[True]
        assert not any("$" in s for _, s in labels[True])
