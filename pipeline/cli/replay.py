"""``replay``: the reproducibility audit, every stage of every trial replayed and compared bit for bit."""

from __future__ import annotations

import argparse

from pipeline.cli.options import EPILOG, STAGE_NAMES, not_for_sweeps, path_arg

NAME = "replay"
ALIASES: tuple[str, ...] = ()


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        NAME,
        help="reproducibility audit: replay every stage of every trial and compare bit for bit",
        description="Replay every stage of every trial of every design of RUN_DIR from its logged inputs; "
        "print one line per design and a verdict; exit 1 on any mismatch.",
        epilog=EPILOG,
    )
    p.add_argument("run_dir", metavar="RUN_DIR", type=path_arg)
    p.add_argument("--design", action="append", dest="designs", metavar="D", help="only this design (repeatable)")
    return p


def run(args: argparse.Namespace) -> int:
    from pipeline.audit.replay import replay

    not_for_sweeps(args.run_dir, "replay")
    results = replay(args.run_dir, args.designs)
    bad = [r for r in results if not r.equal]
    for design in dict.fromkeys(r.design for r in results):
        mine = [r for r in results if r.design == design]
        wrong = [r for r in mine if not r.equal]
        trials = len({r.trial for r in mine})
        print(
            f"{design}: {trials} trials x {len(STAGE_NAMES)} stages: "
            + ("identical bit for bit" if not wrong else f"{len(wrong)} differ")
        )
    for r in bad[:20]:
        print(f"  {r.describe()}")
    if len(bad) > 20:
        print(f"  ... and {len(bad) - 20} more")
    if bad:
        print(f"replay: MISMATCH in {len(bad)} of {len(results)} stage outputs")
        return 1
    if not results:
        print("replay: no complete trial to replay")
        return 0
    print(f"replay: all {len(results)} stage outputs identical bit for bit")
    return 0
