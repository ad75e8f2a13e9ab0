"""Command line: ``python -m pipeline {run,analyse} ...`` (see ``--help``).

Exit codes: 0 success; 1 a design failed during the run (the run directory holds
its trials up to the failure and the manifest says why); 2 bad input (parameters,
files, run directory, damaged logs), reported in one line with nothing written.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from pipeline import __version__
from pipeline.errors import PipelineError
from stages.errors import StageError

EPILOG = "Exit codes: 0 success, 1 a design failed during the run, 2 bad input."


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m pipeline",
        description="Koopman-based predictive optimal ILC (POILC): run the case study, log it to MCAP, analyse the logs.",
        epilog=EPILOG,
    )
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    run = sub.add_parser(
        "run", help="run every design of params.yaml and log it",
        description="Run the designs listed in the parameters for `trials` trials each, logging every "
        "artifact to RUN_DIR/<design>.mcap and writing RUN_DIR/manifest.json; then print RMSE per design.",
        epilog=EPILOG,
    )
    run.add_argument("--params", metavar="FILE", help="parameter file (default: ./params.yaml, else the built-in defaults)")
    run.add_argument("--set", metavar="KEY=VALUE", action="append", default=[], dest="overrides",
                     help="override one parameter; dotted KEY, YAML VALUE (repeatable), e.g. --set poilc.gamma=0.9")
    run.add_argument("--out", metavar="DIR", help="run directory (same as --set out=DIR; default data/runs/paper)")
    run.add_argument("--force", action="store_true", help="replace an existing run directory")
    run.add_argument("--no-progress", action="store_true", help="no progress bar (it is off anyway when stderr is not a terminal)")

    an = sub.add_parser(
        "analyse", aliases=["analyze"], help="per-trial metrics computed from the logs alone",
        description="Read RUN_DIR's logs (never the simulator) and print one row per design and trial: "
        "design, trial, rmse, J (null where a design has none) and each design's scalar diagnostics.",
        epilog=EPILOG,
    )
    an.add_argument("run_dir", metavar="RUN_DIR", type=Path)
    an.add_argument("--format", choices=("table", "json"), default="table",
                    help="table (readable, default) or json (an array of row objects on stdout, nothing else)")
    return p


def cmd_run(args) -> int:
    from pipeline.analysis import metrics, rmse_summary
    from pipeline.config import load_config
    from pipeline.runner import run

    overrides = list(args.overrides) + ([f"out={args.out}"] if args.out else [])
    config, source = load_config(args.params, overrides)
    manifest = run(config, source, force=args.force, show_progress=not args.no_progress)
    out = Path(config.out)
    frame = metrics(out)
    print(f"run directory: {out}  ({source})")
    if len(frame):
        print(rmse_summary(frame))
    errors = [v["error"] for v in manifest["designs"].values() if v["error"]]
    for message in errors:
        print(f"error: {message}", file=sys.stderr)
    return 1 if errors else 0


def cmd_analyse(args) -> int:
    from pipeline.analysis import json_rows, metrics

    frame = metrics(args.run_dir)
    if args.format == "json":
        json.dump(json_rows(frame), sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
        return 0
    import polars as pl

    shown = [c for c in ("design", "trial", "rmse", "J", "spectral_radius", "condition_number", "residual", "iterations") if c in frame.columns]
    with pl.Config(tbl_rows=-1, tbl_cols=-1, tbl_hide_dataframe_shape=True, float_precision=4, tbl_width_chars=200):
        print(frame.select(shown))
    return 0


COMMANDS = {"run": cmd_run, "analyse": cmd_analyse, "analyze": cmd_analyse}


BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def single_threaded_blas_by_default() -> None:
    """BLAS single-threaded unless the user chose a thread count.

    The case study's matrices are 50 x 50, where OpenBLAS's thread wake-ups cost
    more than they save (the gain design ran 10 times slower with two threads on
    the 2-core development machine), and thread counts can change the last bits of
    results.  Takes effect only before numpy is first imported, which is why the
    commands import it lazily; the manifest's ``blas`` entry records the setting.
    """
    if "numpy" not in sys.modules and not any(v in os.environ for v in BLAS_THREAD_VARIABLES):
        os.environ["OPENBLAS_NUM_THREADS"] = "1"


def main(argv: list[str] | None = None) -> int:
    single_threaded_blas_by_default()
    args = _parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except (PipelineError, StageError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return getattr(exc, "exit_code", 1)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
