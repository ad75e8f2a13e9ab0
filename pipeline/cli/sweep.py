"""``sweep``: one independent run per seed (and grid point) on Dask, then their statistics and figures."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pipeline.cli.options import EPILOG, add_no_figures, add_no_progress, add_overrides, add_params, path_arg

NAME = "sweep"
ALIASES: tuple[str, ...] = ()


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        NAME,
        help="one independent run per seed (and grid point) on Dask, then their statistics",
        description="Run the parameters (params.yaml's sweep section, overridden by these options) once per seed, "
        "and per point of the --grid product, each run in SWEEP_DIR/[POINT/]seed-NNNN with spawn_key [i] below the "
        "root seed, on a local Dask cluster (one worker per core) or the one at --scheduler.  A failed run is "
        "recorded in SWEEP_DIR/sweep.json and does not stop the others; running the same sweep again runs only what "
        "is missing.  Then write the statistics (sweep_*.parquet) and the figures (SWEEP_DIR/figures).",
        epilog=EPILOG,
    )
    p.add_argument("--seeds", type=int, metavar="N", help="runs per grid point (default: sweep.seeds)")
    add_params(p)
    add_overrides(p, " of every run")
    p.add_argument(
        "--grid",
        metavar="KEY=V1,V2,...",
        action="append",
        default=None,
        help="run every value of a parameter (repeatable: the Cartesian product); replaces sweep.grid",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="the Dask scheduler to use, e.g. tcp://10.0.0.5:8786 "
        "(its workers must see the sweep directory); default a local cluster",
    )
    p.add_argument(
        "--workers", type=int, metavar="N", help="size of the local cluster (default: sweep.workers, else one per core)"
    )
    p.add_argument(
        "--out", metavar="DIR", type=path_arg, help="sweep directory (default: sweep.out, data/sweeps/seeds)"
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="replace a sweep directory that holds another sweep (only one holding nothing but the sweep's own files)",
    )
    add_no_progress(p)
    add_no_figures(p, "the sweep figures")
    return p


def run(args: argparse.Namespace) -> int:
    from pipeline.config import load_sweep_params
    from pipeline.execution.sweep import parse_grid, plan_sweep, run_sweep

    defaults = load_sweep_params(args.params)
    grid = parse_grid(args.grid) if args.grid is not None else defaults.grid
    seeds = args.seeds if args.seeds is not None else defaults.seeds
    if seeds < 1:
        from pipeline.errors import ConfigError

        raise ConfigError(f"--seeds {seeds}: at least one seed is needed")
    workers = args.workers if args.workers is not None else defaults.workers
    if workers is not None and workers < 1:
        from pipeline.errors import ConfigError

        raise ConfigError(f"--workers {workers}: at least one worker is needed")
    if workers is not None and args.scheduler is None:
        from pipeline.errors import ConfigError
        from pipeline.resources import cores

        if workers > cores():
            raise ConfigError(
                f"--workers {workers}: a local cluster has at most {cores()} here (one single-threaded "
                "worker per core: more only compete for the cores and each takes memory)"
            )
    out = args.out if args.out is not None else Path(defaults.out)
    plan = plan_sweep(args.params, list(args.overrides), grid, seeds, out)
    _require_dask()
    result = run_sweep(
        plan, scheduler=args.scheduler, workers=workers, force=args.force, show_progress=not args.no_progress
    )
    ran = result.total - result.skipped
    print(
        f"sweep directory: {result.out}  ({result.total} runs: {result.skipped} already complete, {ran} run "
        f"on {result.workers or '-'} worker(s) in {result.seconds:.1f} s)"
    )
    for name, error in result.failed.items():
        print(f"failed: {name}: {error}", file=sys.stderr)
    _sweep_products(result.out, figures=not args.no_figures)
    return 1 if result.failed else 0


def _require_dask() -> None:
    import importlib.util

    if importlib.util.find_spec("distributed") is None:
        from pipeline.errors import UserError

        raise UserError(
            "sweep needs Dask distributed: pip install 'dask[distributed]' (it is a dependency of this "
            "package; reinstall it with pip install -e .)"
        )


def _sweep_products(sweep_dir: Path, figures: bool = True):
    from pipeline.analysis.report import sweep_summary
    from pipeline.analysis.sweep_stats import aggregate, write_sweep_tables
    from pipeline.cli.figures import sweep_grid
    from pipeline.store.sweeps import writing_to_sweep

    with writing_to_sweep(sweep_dir):
        tables = aggregate(sweep_dir)
        write_sweep_tables(sweep_dir, tables)
        print(f"tables: {sweep_dir}/{{sweep_metrics,sweep_bounds,sweep_runs}}.parquet")
        if figures and tables.metrics.height:
            from pipeline.outputs.figures import draw_sweep_figures

            paths = draw_sweep_figures(tables.metrics, Path(sweep_dir) / "figures", sweep_grid(sweep_dir))
            print(f"figures: {len(paths)} PNG files in {Path(sweep_dir) / 'figures'}")
    print(sweep_summary(tables))
    return tables
