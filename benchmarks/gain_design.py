"""Gain design at scale: the exact solver against the paper's iteration and scipy's DARE.

    python benchmarks/gain_design.py [--N 50 200 400 1000] [--iteration-budget SECONDS]

Two lifted models ``G`` for each ``N``:

(a) ``case_study``: the Koopman model POILC identifies on trial 0 of the case
    study (default lifting, seed 0, the reference sampled with ``N`` points);
(b) ``msd``: a lightly damped mass-spring-damper (10 rad/s, damping ratio 0.01)
    sampled at 100 Hz, position out: ``G`` is ill-conditioned and the value
    iteration needs thousands of ``O(N^3)`` steps.

For each, with ``Q = I``, ``R = 5 I`` (``R = 1e-6 I`` for (b), to match its
``||G|| ~ 1e-2``), ``gamma = 0.99``: wall time, relative Riccati residual of
eq. 39 and iterations of ``exact``, ``iteration`` (``tol = 1e-8``) and
``scipy.linalg.solve_discrete_are`` (``a = sqrt(gamma) I``, ``b = G``).  The
iteration is stopped after ``--iteration-budget`` seconds (then its time is a
lower bound, marked ``>``).  BLAS threads as set by the environment (the CLI's
default is one).  Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402
import scipy.linalg  # noqa: E402

from pipeline.config import load_config  # noqa: E402
from pipeline.execution.case import prepare  # noqa: E402
from stages.design import markov_blocks, residual, solve_exact, toeplitz  # noqa: E402
from stages.design.riccati import gain_from_P  # noqa: E402
from stages.simulate import simulate  # noqa: E402
from stages.simulate.plants import mass_spring_damper  # noqa: E402


def case_study_G(N: int) -> np.ndarray:
    config, _ = load_config(None, ["designs=[poilc]", f"N={N}"])
    case = prepare(config)
    trial = simulate(case.plant, case.u0, case.x0, case.r, 0)
    model = case.designs["poilc"].identify([trial], None)
    return toeplitz(markov_blocks(model.A, model.B, model.C, N))


def msd_G(N: int) -> np.ndarray:
    p = mass_spring_damper()
    return toeplitz(markov_blocks(p.A, p.B, p.C, N))


def iterate(G, Q, R, gamma, tol, budget):
    """The paper's value iteration (as stages.design.solve_iteration) with a wall-clock budget."""
    Nm, Nl = G.shape
    P, L, eye = np.zeros((Nm, Nm)), np.zeros((Nl, Nm)), np.eye(Nm)
    start, j = time.perf_counter(), 0
    while True:
        j += 1
        M = eye - G @ L
        P_next = Q + gamma * (L.T @ R @ L) + gamma * (M.T @ P @ M)
        P_next = 0.5 * (P_next + P_next.T)
        L_next = gain_from_P(P_next, G, R)
        done = np.linalg.norm(L_next - L) <= tol * np.linalg.norm(L_next) and np.linalg.norm(
            P_next - P
        ) <= tol * np.linalg.norm(P_next)
        P, L = P_next, L_next
        if done:
            return P, j, time.perf_counter() - start, True
        if time.perf_counter() - start > budget:
            return P, j, time.perf_counter() - start, False


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--N", type=int, nargs="+", default=[50, 200, 400, 1000])
    ap.add_argument("--iteration-budget", type=float, default=600.0, help="seconds before the iteration is stopped")
    ap.add_argument("--dare-max-N", type=int, default=1000, help="skip scipy's DARE above this N")
    args = ap.parse_args()
    gamma = 0.99
    print("| model | N | cond(G) | solver | time (s) | relative residual | iterations | exact speed-up |")
    print("|---|---|---|---|---|---|---|---|")
    for name, make, r in (("case_study", case_study_G, 5.0), ("msd", msd_G, 1e-6)):
        for N in args.N:
            G = make(N)
            Q, R = np.eye(N), r * np.eye(N)
            cond = np.linalg.cond(G)
            t = time.perf_counter()
            sol = solve_exact(G, Q, R, gamma)
            t_exact = time.perf_counter() - t
            rows = [("exact", t_exact, sol.residual, 0, True)]
            P, its, t_it, ok = iterate(G, Q, R, gamma, 1e-8, args.iteration_budget)
            rows.append(("iteration", t_it, residual(P, G, Q, R, gamma), its, ok))
            if N <= args.dare_max_N:
                t = time.perf_counter()
                P = scipy.linalg.solve_discrete_are(np.sqrt(gamma) * np.eye(N), G, Q, R)
                rows.append(("scipy DARE", time.perf_counter() - t, residual(P, G, Q, R, gamma), 0, True))
            for solver, secs, res, its, ok in rows:
                mark = "" if ok else ">"
                speed = f"{mark}{secs / t_exact:.0f}x" if solver != "exact" else ""
                its_s = str(its) if solver == "iteration" else "-"
                if solver == "iteration" and not ok:
                    its_s = f"> {its} (stopped)"
                print(
                    f"| {name} | {N} | {cond:.2e} | {solver} | {mark}{secs:.3g} | {res:.2e} | {its_s} | {speed} |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
