"""Scaling of a run with the trial length: wall time and log size per trial, for each design.

    python benchmarks/scaling.py [--N 50 200 1000 2000] [--trials 3] [--designs poilc ptype ddoilc ddpilc]

Runs each design alone on the case study (the reference sampled with ``N``
points) for ``--trials`` trials through the command line (``--log-only``: the
trials and their log, no analysis), in a fresh process each, and prints a
Markdown table: wall time per trial (from the manifest's per-design seconds,
so process start-up is excluded), the stage that dominates, and the log size per
trial.  Also the growth order between consecutive ``N`` (the exponent ``p``
of ``time ~ N^p``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def measure(design: str, N: int, trials: int, out: Path) -> dict:
    cmd = [
        sys.executable,
        "-m",
        "pipeline",
        "run",
        "--out",
        str(out),
        "--force",
        "--no-progress",
        "--log-only",
        "--set",
        f"designs=[{design}]",
        "--set",
        f"N={N}",
        "--set",
        f"trials={trials}",
    ]
    env = {
        k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
    }
    env["PYTHONPATH"] = str(ROOT)
    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        return {"error": done.stderr.strip().splitlines()[-1] if done.stderr.strip() else f"exit {done.returncode}"}
    entry = json.loads((out / "manifest.json").read_text())["designs"][design]
    stages = entry["stage_seconds"]
    return {
        "seconds": entry["seconds"] / trials,
        "stage": max(stages, key=stages.get),
        "share": max(stages.values()) / max(entry["seconds"], 1e-12),
        "bytes": (out / f"{design}.mcap").stat().st_size / trials,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--N", type=int, nargs="+", default=[50, 200, 1000, 2000])
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--designs", nargs="+", default=["poilc", "ptype", "ddoilc", "ddpilc"])
    args = ap.parse_args()
    print("| design | N | s / trial | dominant stage | log / trial | time growth p | log growth p |")
    print("|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for design in args.designs:
            previous = None
            for N in args.N:
                r = measure(design, N, args.trials, Path(tmp) / f"{design}-{N}")
                if "error" in r:
                    print(f"| {design} | {N} | failed: {r['error']} | | | | |", flush=True)
                    continue
                grow_t = grow_b = ""
                if previous is not None:
                    pN, pr = previous
                    grow_t = f"{math.log(r['seconds'] / pr['seconds']) / math.log(N / pN):.2f}"
                    grow_b = f"{math.log(r['bytes'] / pr['bytes']) / math.log(N / pN):.2f}"
                size = r["bytes"] / 1e3
                size_s = f"{size:.0f} kB" if size < 1e4 else f"{size / 1e3:.1f} MB"
                print(
                    f"| {design} | {N} | {r['seconds']:.3g} | {r['stage']} ({r['share']:.0%}) | {size_s} | {grow_t} | {grow_b} |",
                    flush=True,
                )
                previous = (N, r)


if __name__ == "__main__":
    main()
