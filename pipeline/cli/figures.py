"""``figures``: the PNG figures of a run (fig2-fig6 of the paper and the bound checks) or of a sweep."""

from __future__ import annotations

import argparse
from pathlib import Path

from pipeline.cli.options import EPILOG, path_arg

NAME = "figures"
ALIASES: tuple[str, ...] = ()


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        NAME,
        help="draw fig2-fig6 of the paper and the bound-check figure",
        description="Draw PNG figures under RUN_DIR/figures/ from the analysis tables (built from the logs if missing); "
        "for a sweep directory, fig6 and fig5 with median lines and inter-quartile bands, and for a one-parameter "
        "grid fig_grid_rmse.png (the RMSE at trials 20 and the last against the parameter).",
        epilog=EPILOG,
    )
    p.add_argument("run_dir", metavar="RUN_DIR", type=path_arg, help="a run directory, or a sweep directory")
    p.add_argument(
        "--out",
        metavar="DIR",
        type=path_arg,
        help="directory for the PNG files (default RUN_DIR/figures); a file there by a figure's name "
        "is replaced only when it is a PNG",
    )
    return p


def run(args: argparse.Namespace) -> int:
    from pipeline.analysis.tables import load_tables
    from pipeline.outputs.figures import draw_figures
    from pipeline.store.reading import sources_digest
    from pipeline.store.rundir import (
        FIGURE_FILES,
        FIGURES_DIR,
        PNG_MAGIC,
        refuse_output_inside_a_run,
        refuse_replacing_other_files,
        writing_to,
    )
    from pipeline.store.sweeps import SWEEP_FIGURES, is_sweep

    if is_sweep(args.run_dir):
        from pipeline.analysis.sweep_stats import load_sweep_tables
        from pipeline.outputs.figures import draw_sweep_figures
        from pipeline.store.sweeps import writing_to_sweep

        if args.out is not None:
            refuse_output_inside_a_run(args.out, Path(args.run_dir) / FIGURES_DIR)
            refuse_replacing_other_files([Path(args.out) / name for name in SWEEP_FIGURES], PNG_MAGIC, "a PNG image")
        with writing_to_sweep(args.run_dir):
            paths = draw_sweep_figures(
                load_sweep_tables(args.run_dir).metrics,
                args.out or Path(args.run_dir) / "figures",
                sweep_grid(args.run_dir),
            )
        for path in paths:
            print(path)
        return 0
    if args.out is not None:
        refuse_output_inside_a_run(args.out, Path(args.run_dir) / FIGURES_DIR)
        refuse_replacing_other_files([Path(args.out) / name for name in FIGURE_FILES], PNG_MAGIC, "a PNG image")
    with writing_to(args.run_dir):
        tables = load_tables(args.run_dir)
        out = args.out or Path(args.run_dir) / FIGURES_DIR
        paths = draw_figures(tables.metrics, tables.samples, tables.bounds, out, sources=sources_digest(args.run_dir))
    for path in paths:
        print(path)
    return 0


def sweep_grid(sweep_dir: Path) -> dict[str, dict]:
    """Each grid point's parameter values, ``{point: {key: value}}``, from the sweep's record (the
    sweep figures' labels; ``sweep`` draws them too)."""
    from pipeline.store.sweeps import read_sweep

    return {e.get("point", ""): e.get("grid") or {} for e in read_sweep(sweep_dir)["runs"].values()}
