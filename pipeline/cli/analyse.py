"""``analyse`` (alias ``analyze``): the tables and bound checks of a run from its logs alone, or the
statistics of a sweep."""

from __future__ import annotations

import argparse
import json
import sys

from pipeline.cli.options import EPILOG, path_arg

NAME = "analyse"
ALIASES: tuple[str, ...] = ("analyze",)


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        NAME,
        aliases=list(ALIASES),
        help="metrics, modelling error and bound checks from the logs alone",
        description="Read RUN_DIR's logs (never the simulator), write RUN_DIR/metrics.parquet (design x trial), "
        "samples.parquet (design x trial x sample) and bounds.parquet (design x convergence-theorem check), "
        "and print a summary.  What it computed is kept in RUN_DIR/<design>.cache.npz, keyed by each logged "
        "trial's SHA-256: a log that has grown since (an extended run, a campaign's record) is analysed only where "
        "it is new; deleting the cache changes no result.  The bound checks form the products of spans of up to "
        "analysis.horizon trials (default 100) and bound longer ones above, saying so in the report.  Given a sweep "
        "directory, combine its runs' tables into per design x trial statistics "
        "(sweep_metrics/sweep_bounds/sweep_runs.parquet).",
        epilog=EPILOG,
    )
    p.add_argument("run_dir", metavar="RUN_DIR", type=path_arg, help="a run directory, or a sweep directory")
    p.add_argument(
        "--format",
        choices=("table", "json"),
        default="table",
        help="table (readable summary, default) or json (the per-trial rows as a JSON array on stdout, nothing else)",
    )
    p.add_argument(
        "--bounds",
        action="store_true",
        help="print the bound-check report of Theorems 4.1 and 4.2 (every hypothesis, holds or fails, with its margin)",
    )
    return p


def run(args: argparse.Namespace) -> int:
    from pipeline.analysis.report import bounds_report, json_rows, run_summary
    from pipeline.analysis.tables import analyse, write_tables
    from pipeline.store.rundir import writing_to
    from pipeline.store.sweeps import is_sweep

    if is_sweep(args.run_dir):
        return _analyse_sweep(args)
    with writing_to(args.run_dir):
        tables = analyse(args.run_dir)
        write_tables(args.run_dir, tables)
    if args.format == "json":
        json.dump(json_rows(tables.metrics), sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
        return 0
    if args.bounds:
        print(bounds_report(tables.bounds.to_dicts()))
        return 0
    print(run_summary(tables))
    print(
        f"\ntables written: {args.run_dir}/{{metrics,samples,bounds}}.parquet; "
        "`--bounds` prints the bound-check report, `--format json` every row"
    )
    return 0


def _analyse_sweep(args: argparse.Namespace) -> int:
    from pipeline.analysis.report import json_rows, sweep_summary
    from pipeline.analysis.sweep_stats import aggregate, write_sweep_tables
    from pipeline.store.sweeps import writing_to_sweep

    with writing_to_sweep(args.run_dir):
        tables = aggregate(args.run_dir)
        write_sweep_tables(args.run_dir, tables)
    if args.format == "json":
        json.dump(json_rows(tables.bounds if args.bounds else tables.metrics), sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
        return 0
    print(sweep_summary(tables))
    print(f"\ntables written: {args.run_dir}/{{sweep_metrics,sweep_bounds,sweep_runs}}.parquet")
    return 0
