"""``stage``: re-run one stage of one trial from its logged inputs and compare it with its log."""

from __future__ import annotations

import argparse

from pipeline.cli.options import STAGE_NAMES, add_overrides, not_for_sweeps, path_arg

NAME = "stage"
ALIASES: tuple[str, ...] = ()


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        NAME,
        help="re-run one stage of one trial from its logged inputs and compare",
        description="Decode the logged inputs of STAGE for trial --trial of design --design, run the stage again "
        "with the run's parameters (and --set overrides) and report whether the output equals the logged one bit "
        "for bit, or how far it is from it.",
        epilog="Exit codes: 0 identical (or, with --set, replayed and compared); 1 differs without --set; 2 bad input.",
    )
    p.add_argument("stage", choices=STAGE_NAMES, metavar="STAGE", help="identify, design or update")
    p.add_argument("run_dir", metavar="RUN_DIR", type=path_arg)
    p.add_argument("--design", required=True, help="design name, e.g. poilc")
    p.add_argument("--trial", required=True, type=int, help="trial index k")
    add_overrides(p, " for the replayed stage (e.g. --set poilc.solver=iteration)")
    return p


def run(args: argparse.Namespace) -> int:
    from pipeline.audit.replay import stage

    not_for_sweeps(args.run_dir, "stage")
    result = stage(args.run_dir, args.stage, args.design, args.trial, args.overrides)
    print(result.describe())
    if not result.equal and not result.error:
        for f in result.fields:
            mark = "=" if f.equal else "≠"
            detail = f"max |diff| {f.max_abs:.3g}, relative {f.max_rel:.3g}" if f.max_abs is not None else f.note
            print(f"  {mark} {f.field}" + (f": {detail}" if not f.equal else ""))
    if result.error:
        return 1
    return 0 if result.equal or args.overrides else 1
