"""Cost of recording one measured trial as a campaign grows (docs/performance.md).

Each record rewrites the design's log whole (the commit of docs/rig.md), so its cost grows with
the trials already recorded.  This measures, in one process and side by side, the time of a
record (``Campaign.record``, no tables or figures) at the start of a campaign and after ``K``
trials, and the share of it that is the log rewrite.  The machine is the case-study plant run
here; the measured files are CSV.

    python benchmarks/campaign_record.py [--trials K] [--design poilc]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pipeline.campaign import Campaign  # noqa: E402
from pipeline.store import log as logmod  # noqa: E402
from stages.simulate.plants import CaseStudyPlant  # noqa: E402


def measure(u: np.ndarray, path: Path) -> Path:
    p = CaseStudyPlant()
    N = len(u)
    x = np.zeros((N + 1, 2))
    for t in range(N):
        x[t + 1] = p.step(x[t], u[t])
    rows = ["t,y,x1,x2,u"]
    for t in range(N + 1):
        applied = repr(float(u[t, 0])) if t < N else ""
        rows.append(f"{t},{float(x[t, 1])!r},{float(x[t, 0])!r},{float(x[t, 1])!r},{applied}")
    path.write_text("\n".join(rows) + "\n")
    return path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=300)
    ap.add_argument("--design", default="poilc")
    args = ap.parse_args()
    rewrite = [0.0]
    original = logmod.LogWriter.rewrite.__func__

    def timed(cls, *a, **k):
        t0 = time.perf_counter()
        try:
            return original(cls, *a, **k)
        finally:
            rewrite[0] += time.perf_counter() - t0

    logmod.LogWriter.rewrite = classmethod(timed)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "rig"
        campaign = Campaign.start(
            out, overrides=["plant.n=2", "plant.l=1", "plant.m=1", f"designs=[{args.design}]", f"trials={args.trials}"]
        )
        times, rewrites = [], []
        for k in range(args.trials):
            nxt = campaign.next_input()
            f = measure(nxt.u, Path(tmp) / f"t{k:04d}.csv")
            rewrite[0] = 0.0
            t0 = time.perf_counter()
            campaign.record(f)
            times.append(time.perf_counter() - t0)
            rewrites.append(rewrite[0])
        size = (out / f"{args.design}.mcap").stat().st_size
    first, last = np.median(times[1:11]), np.median(times[-10:])
    print(f"{args.design}, N = 50, {args.trials} trials, log {size / 1e6:.1f} MB at the end")
    print(f"record, median of trials 1-10: {first * 1e3:.1f} ms (log rewrite {np.median(rewrites[1:11]) * 1e3:.1f} ms)")
    print(f"record, median of the last 10: {last * 1e3:.1f} ms (log rewrite {np.median(rewrites[-10:]) * 1e3:.1f} ms)")
    print(f"ratio last / first: {last / first:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
