"""At which horizon do the bound checks' verdicts stop changing?  (``analysis.horizon``, docs/performance.md)

    python benchmarks/horizon.py [RUN_DIR] [--trials 400] [--horizons 5,10,20,50,100,200] [--designs ptype,ddoilc]

Beyond the horizon ``H`` the bound checks do not form the products of conditions (42) and (50);
they bound them above by a sub-multiplicative chain of the exact worst blocks of at most ``H``
trials, each the worst of its span from its group of start trials on
(:func:`pipeline.analysis.spans.chain_bound`), and the fitted ``(C, lambda)`` and the
theorems' bounds are computed from that upper bound.  For each design and condition of a run (by
default a fresh run of the four designs with ``--trials`` trials), this prints the exact all-pairs
fit beside the fit at each horizon, and whether every verdict of the design's bound report
(``holds`` of each row) is the one of the exact fit: the span norms at each horizon are
:func:`pipeline.analysis.spans.span_norms`'s, as ``analyse`` computes them.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

from pipeline.analysis import bounds as bc
from pipeline.analysis import spans as sp
from pipeline.analysis import tables as analysis
from pipeline.analysis.restore import read_restored_run

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", nargs="?", type=Path)
    ap.add_argument("--trials", type=int, default=400)
    ap.add_argument("--horizons", default="5,10,20,50,100,200")
    ap.add_argument("--designs", default="poilc,ptype,ddoilc,ddpilc", help="designs of the run made (no RUN_DIR)")
    args = ap.parse_args()
    horizons = [int(h) for h in args.horizons.split(",")]
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = args.run_dir
        if run_dir is None:
            run_dir = Path(tmp) / "run"
            subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "pipeline",
                    "run",
                    "--out",
                    str(run_dir),
                    "--no-progress",
                    "--log-only",
                    "--set",
                    f"trials={args.trials}",
                    "--set",
                    f"designs=[{args.designs}]",
                ],
                check=True,
                cwd=ROOT,
                capture_output=True,
            )
        report(run_dir, horizons)


def report(run_dir: Path, horizons: list[int]) -> None:
    _, logs = read_restored_run(run_dir)
    print("| design | condition | exact: lambda, C | " + " | ".join(f"H = {h}: lambda, C" for h in horizons) + " |")
    print("|---|---|---|" + "---|" * len(horizons))
    changed: dict[str, list[str]] = {}
    for name, log in logs.items():
        lifted = analysis.lifted_trials(name, log.trials)
        if not lifted:
            continue
        K = len(lifted)
        M42, M50 = bc.contraction_matrices(lifted)
        exact = {"42": sp.span_norms(M42)}
        exact["50"] = exact["42"] if M50 is M42 else sp.span_norms(M50)
        cols = bc.per_trial(lifted, M42, M50)
        cols["product_42"], cols["product_50"] = exact["42"].first, exact["50"].first
        r, x0, u0 = log.trials[0].trial.r, log.trials[0].trial.x[0], lifted[0].u

        def verdicts(spans, name=name, K=K, u0=u0, cols=cols, r=r, x0=x0):  # this design's, bound (B023)
            return [(row["check"].split(":")[0], row["holds"]) for row in bc.checks(name, K, u0, cols, spans, r, x0)]

        reference = verdicts(exact)
        at = {}
        for H in horizons:
            at[H] = {"42": sp.span_norms(M42, H)}
            at[H]["50"] = at[H]["42"] if M50 is M42 else sp.span_norms(M50, H)
        for label in ("42", "50"):
            if label == "50" and exact["50"] is exact["42"]:
                continue
            env = bc.fit_envelope(exact[label].worst)
            cells = []
            for H in horizons:
                e = bc.fit_envelope(at[H][label].worst)
                cells.append(f"{e.lam:.4f}, {e.C:.3g}" + (" (**fails**)" if e.lam >= 1 > env.lam else ""))
            print(f"| {name} | ({label}) | {env.lam:.4f}, {env.C:.3g} | " + " | ".join(cells) + " |")
        for H in horizons:
            got = verdicts(at[H])
            if got != reference:
                changed.setdefault(name, []).append(
                    f"H = {H}: "
                    + ", ".join(
                        f"{c} {'holds' if a else 'fails' if a is False else 'n/a'} -> "
                        f"{'holds' if b else 'fails' if b is False else 'absent'}"
                        for (c, a), (_, b) in zip(reference, got + [(None, None)] * len(reference), strict=False)
                        if a != b
                    )
                )
    print(f"\n{len(next(iter(logs.values())).trials)} trials. Verdicts that differ from the exact all-pairs fit's:")
    for name in logs:
        print(f"- {name}: " + ("; ".join(changed[name]) if name in changed else "none, at every horizon"))


if __name__ == "__main__":
    main()
