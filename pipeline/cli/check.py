"""``check``: verify a run or sweep directory without changing it (and compare two runs' logs)."""

from __future__ import annotations

import argparse
from pathlib import Path

from pipeline.cli.options import path_arg
from pipeline.errors import PipelineError

NAME = "check"
ALIASES: tuple[str, ...] = ()


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        NAME,
        help="verify a run directory: files readable, checksums, trial sequence, manifest",
        description="Verify RUN_DIR without changing it: the manifest, every log (all checksums, trials in "
        "sequence, as many as the manifest says, finished), and the derived files (tables, figures, run.rrd: "
        "of the right kind and schema, and made from these logs), the derived numbers (every design analysed "
        "afresh and compared cell for cell with the tables and the analysis caches), links, foreign files and "
        "temporaries a killed writer left in the directory. "
        "With --against OTHER_RUN, also compare the decoded logs of the two runs bit for bit (and warn when "
        "they were made in different environments).",
        epilog="Exit codes: 0 no problem (warnings allowed); 1 a problem found; 2 no such run directory.",
    )
    p.add_argument(
        "run_dir", metavar="RUN_DIR", type=path_arg, help="a run directory, or a sweep directory (each run checked)"
    )
    p.add_argument("--against", metavar="OTHER_RUN", type=path_arg, help="a run to compare the decoded logs with")
    p.add_argument("--quiet", "-q", action="store_true", help="print only warnings and problems")
    return p


def run(args: argparse.Namespace) -> int:
    from pipeline.audit.check import check, check_sweep, compare_runs
    from pipeline.store.sweeps import is_sweep

    if is_sweep(args.run_dir):
        if args.against is not None:
            from pipeline.errors import UserError

            raise UserError("check --against compares two runs, not sweep directories")
        findings = check_sweep(args.run_dir)
    else:
        findings = check(args.run_dir)
    if args.against is not None:
        if not Path(args.against).is_dir():
            from pipeline.errors import RunDirError

            raise RunDirError(f"{args.against}: run directory not found")
        try:
            findings += compare_runs(args.run_dir, args.against)
        except PipelineError as exc:
            from pipeline.audit.check import Finding

            findings.append(Finding("problem", f"cannot compare: {exc}"))
    for finding in findings:
        if finding.level != "ok" or not args.quiet:
            print(finding)
    problems = sum(f.level == "problem" for f in findings)
    warnings = sum(f.level == "warning" for f in findings)
    print(f"check: {problems} problem(s), {warnings} warning(s)")
    return 1 if problems else 0
