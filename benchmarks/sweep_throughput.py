"""Sweep throughput: runs per minute of the case study on a local Dask cluster of 1 and 2 workers.

    python benchmarks/sweep_throughput.py [--seeds 16] [--workers 1,2]

Each measurement is a fresh ``python -m pipeline sweep --seeds S --workers W
--no-figures`` into a temporary directory (the defaults of ``params.yaml``:
four designs, 100 trials, each run with its analysis tables), timed from the
command's start (so it includes the cluster's start-up) and, separately, by the
sweep itself (the runs only).  Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=16)
    ap.add_argument("--workers", default="1,2", help="cluster sizes, comma-separated")
    args = ap.parse_args()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    print("| workers | runs | wall (s) | runs / minute (wall) | sweep's own time (s) | runs / minute (runs only) |")
    print("|---|---|---|---|---|---|")
    for w in (int(x) for x in args.workers.split(",")):
        with tempfile.TemporaryDirectory() as tmp:
            t = time.perf_counter()
            done = subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "pipeline",
                    "sweep",
                    "--seeds",
                    str(args.seeds),
                    "--workers",
                    str(w),
                    "--out",
                    str(Path(tmp) / "s"),
                    "--no-figures",
                    "--no-progress",
                ],
                cwd=ROOT,
                env=env,
                capture_output=True,
                text=True,
            )
            wall = time.perf_counter() - t
            if done.returncode != 0:
                raise SystemExit(done.stderr)
            own = float(re.search(r"in ([0-9.]+) s\)", done.stdout).group(1))
            print(
                f"| {w} | {args.seeds} | {wall:.1f} | {60 * args.seeds / wall:.1f} | {own:.1f} | {60 * args.seeds / own:.1f} |"
            )


if __name__ == "__main__":
    main()
