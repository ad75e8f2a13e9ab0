"""Can the bound checks' ``(C, lambda)`` fit be made cheap without losing what it claims?

    python benchmarks/envelope.py [RUN_DIR] [--windows 5,10,20]

The analysis fits ``(C, lambda)`` of conditions (42) and (50) to the exact
spectral norms of all ``K (K+1) / 2`` products ``prod_{i=j..k}`` (``pipeline/
analysis/bounds.py``), which is most of the time of ``analyse`` on the case study
(docs/performance.md, section 2).  The cheaper alternative considered is a *certificate*:
exact norms only for spans shorter than a window ``W`` and, for longer spans,
the best sub-multiplicative bound ``||P_(j..k)|| <= prod of ||pieces||`` over
pieces of at most ``W`` factors (a dynamic programme over the split points).
That envelope is an upper bound of every product, so a fit to it would still be
a valid ``(C, lambda)`` for the theorem, but a looser one.  For each design and
condition of a finished run (by default ``data/runs/paper``) this prints the
exact fit and its time beside the certificate's fit for each window.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from pipeline.analysis import bounds, spans
from pipeline.analysis import tables as analysis
from pipeline.analysis.restore import read_restored_run


def all_norms(M: np.ndarray) -> np.ndarray:
    """``N[j, h] = ||M_(j+h) ... M_j||`` for every ``j + h < K`` (NaN elsewhere)."""
    K = len(M)
    N = np.full((K, K), np.nan)
    P = M.copy()
    for h in range(K):
        if h:
            P = np.matmul(M[h:], P[: K - h])
        N[: K - h, h] = np.linalg.svd(P, compute_uv=False)[:, 0]
    return N


def certificate(N: np.ndarray, W: int) -> np.ndarray:
    """The worst sub-multiplicative bound per span: exact below ``W`` factors, pieces of at most ``W`` above."""
    K = N.shape[0]
    B = np.full((K, K), np.inf)
    B[:, :W] = np.nan_to_num(N[:, :W], nan=np.inf)
    for h in range(W, K):
        j = np.arange(K - h)
        B[j, h] = np.min([N[j, a - 1] * B[j + a, h - a] for a in range(1, W + 1)], axis=0)
    return np.array([np.max(B[: K - h, h]) for h in range(K)])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", nargs="?", default="data/runs/paper", type=Path)
    ap.add_argument("--windows", default="5,10,20", help="window lengths W, comma-separated")
    args = ap.parse_args()
    windows = [int(w) for w in args.windows.split(",")]
    manifest, logs = read_restored_run(args.run_dir)
    print(
        "| design | condition | exact: lambda | C | seconds (pruned exact) | "
        + " | ".join(f"W = {w}: lambda, C" for w in windows)
        + " |"
    )
    print("|---|---|---|---|---|" + "---|" * len(windows))
    for name, log in logs.items():
        lifted = analysis.lifted_trials(name, log.trials)
        if not lifted:
            continue
        M42, M50 = bounds.contraction_matrices(lifted)
        for label, M in (("42", M42), ("50", M50)):
            if label == "50" and M50 is M42:
                continue
            t = time.perf_counter()
            exact = bounds.fit_envelope(spans.span_norms(M).worst)
            seconds = time.perf_counter() - t
            N = all_norms(np.asarray(M))
            cells = []
            for w in windows:
                env = bounds.fit_envelope(certificate(N, w))
                flag = " (**fails**)" if env.lam >= 1 > exact.lam else ""
                cells.append(f"{env.lam:.4f}, {env.C:.3g}{flag}")
            print(
                f"| {name} | ({label}) | {exact.lam:.4f} | {exact.C:.3g} | {seconds:.2f} | " + " | ".join(cells) + " |"
            )


if __name__ == "__main__":
    main()
