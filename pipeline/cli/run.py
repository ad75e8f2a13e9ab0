"""``run``: simulate every design and log it, then analyse, draw and view it (or, with
``plant.name: external``, start a campaign on a machine)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pipeline.cli.options import (
    EPILOG,
    add_log_only,
    add_no_figures,
    add_no_progress,
    add_no_view,
    add_overrides,
    add_params,
    path_arg,
)

NAME = "run"
ALIASES: tuple[str, ...] = ()


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        NAME,
        help="run every design of params.yaml, log it, then analyse, draw and view it",
        description="Run the designs listed in the parameters for `trials` trials each, logging every "
        "artifact to RUN_DIR/<design>.mcap and writing RUN_DIR/manifest.json; then (unless told not to) "
        "write the analysis tables (metrics/samples/bounds.parquet), the figures (RUN_DIR/figures/*.png) "
        "and the rerun timeline (RUN_DIR/run.rrd), and print RMSE per design.  With --set plant.name=external "
        "(and plant.n, plant.l, plant.m) it starts a campaign on a machine instead: it writes the first input "
        "RUN_DIR/inputs/<design>/u_0000.csv and stops; `record` adds each measured trial (docs/rig.md).",
        epilog=EPILOG,
    )
    add_params(p)
    add_overrides(p)
    p.add_argument(
        "--out",
        metavar="DIR",
        type=lambda v: str(path_arg(v)),
        help="run directory (same as --set out=DIR; default data/runs/paper)",
    )
    again = p.add_mutually_exclusive_group()
    again.add_argument(
        "--force",
        action="store_true",
        help="replace an existing run directory (only one holding nothing but a run's own files)",
    )
    again.add_argument(
        "--resume",
        action="store_true",
        help="continue the interrupted run in the run directory after the last complete trial of each "
        "design (the parameters must be the run's, except trials, which may grow: --set trials=K2 "
        "extends a finished run)",
    )
    add_no_progress(p, " (it is off anyway when stderr is not a terminal)")
    add_no_figures(p)
    add_no_view(p)
    add_log_only(p, "the logs and the manifest")
    return p


def run(args: argparse.Namespace) -> int:
    from pipeline.analysis.report import rmse_summary
    from pipeline.config import EXTERNAL, load_config
    from pipeline.execution.postrun import run_and_derive

    # --out as a JSON string (valid YAML): the path exactly as given, never read as YAML (`#`, `~`, newlines)
    overrides = list(args.overrides) + ([f"out={json.dumps(args.out)}"] if args.out else [])
    config, source = load_config(args.params, overrides)
    if config.plant.name == EXTERNAL:
        return _start_campaign(args, config, source)
    manifest, tables = run_and_derive(
        config,
        source,
        force=args.force,
        resume=args.resume,
        show_progress=not args.no_progress,
        derive=not args.log_only,
        figures=not args.no_figures,
        view=not args.no_view,
        on_run_done=lambda: print(f"run directory: {config.out}  ({source})"),
    )
    if tables is not None and len(tables.metrics):
        print(rmse_summary(tables.metrics))
    errors = [entry.error for entry in manifest.designs.values() if entry.error]
    for message in errors:
        print(f"error: {message}", file=sys.stderr)
    return 1 if errors else 0


def _start_campaign(args: argparse.Namespace, config, source: str) -> int:
    from pipeline.errors import UserError
    from pipeline.execution.recording import next_steps, start

    if args.resume:
        raise UserError(
            f"{config.out}: --resume continues a simulated run; a campaign (plant.name: external) "
            "continues with python -m pipeline record"
        )
    manifest = start(config, source, force=args.force)
    names = list(manifest.designs)
    print(f"campaign directory: {config.out}  ({source})")
    print(
        f"  {', '.join(names)}: {config.trials} trials each of N = {config.N} samples (dt = {config.plant.dt:g} s), "
        f"n = {config.plant.n} measured states, l = {config.plant.l} inputs, m = {config.plant.m} outputs"
    )
    for name in names:
        print(next_steps(Path(config.out), name, 0, len(names) > 1))
    return 0
