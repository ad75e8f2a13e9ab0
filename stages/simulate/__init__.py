"""Simulate stage: run the plant on one input and return the :class:`Trial`.

``simulate(plant, u, x0, r, trial)`` runs ``x(t+1) = f(x(t), u(t))`` for
``t = 0..N-1`` from ``x(0) = x0``, records ``y(1..N)`` and ``e = r - y``, and the
plant's linearisation along the trajectory (step and output Jacobians per
sample), which defines its lifted Jacobian ``dy/du``: the bound checks of the
convergence theorems need it and only this stage knows the plant.
"""

from __future__ import annotations

import numpy as np

from stages.artifacts import Trial
from stages.artifacts import chain_jacobians
from stages.errors import DivergenceError, ShapeError
from stages.simulate.plants import PLANTS, CaseStudyPlant, LinearPlant, Plant, resolve_plant
from stages.simulate.references import REFERENCES, resolve_reference

__all__ = [
    "PLANTS",
    "REFERENCES",
    "CaseStudyPlant",
    "LinearPlant",
    "Plant",
    "lifted_jacobian",
    "resolve_plant",
    "resolve_reference",
    "simulate",
]

#: default bound on ``max |x(t)|`` beyond which a trial counts as diverged
DEFAULT_BOUND = 1e6


def simulate(
    plant: Plant,
    u: np.ndarray,
    x0: np.ndarray,
    r: np.ndarray,
    trial: int,
    bound: float = DEFAULT_BOUND,
) -> Trial:
    """Run one trial.  ``u``: ``(N, l)``, ``x0``: ``(n,)``, ``r``: ``(N, m)``.

    Raises :class:`DivergenceError` naming the trial and the first sample whose
    state or output is non-finite or exceeds ``bound`` in absolute value.
    """
    n, l, m = plant.n, plant.l, plant.m
    u = np.asarray(u, dtype=float)
    N = u.shape[0]
    if u.shape != (N, l):
        raise ShapeError("u", f"(N, {l})", u.shape)
    if np.shape(x0) != (n,):
        raise ShapeError("x0", (n,), np.shape(x0))
    if np.shape(r) != (N, m):
        raise ShapeError("r", (N, m), np.shape(r))

    x = np.empty((N + 1, n))
    y = np.empty((N, m))
    x[0] = x0
    y0 = np.asarray(plant.output(x[0]), dtype=float).reshape(m)
    limit = min(bound, np.finfo(float).max)  # |v| <= limit: finite and within the bound
    with np.errstate(all="ignore"):
        for t in range(N):
            x[t + 1] = plant.step(x[t], u[t])
            y[t] = plant.output(x[t + 1])
            # one comparison per sample: a NaN or infinite maximum fails it
            if not (np.abs(x[t + 1]).max() <= limit and np.abs(y[t]).max() <= limit):
                for what, value in (("state", x[t + 1]), ("output", y[t])):
                    bad = _first_bad(value, bound)
                    if bad:
                        raise DivergenceError(trial, t + 1, f"{what} {bad}")
    fx, fu, hx, method = linearisation(plant, x, u)
    return Trial(
        trial=trial, u=u, x=x, y0=y0, y=y, r=np.asarray(r, dtype=float), e=r - y,
        fx=fx, fu=fu, hx=hx, jacobian_method=method,
    )


def _first_bad(v: np.ndarray, bound: float) -> str:
    if not np.all(np.isfinite(v)):
        return f"is not finite ({v.tolist()})"
    if np.max(np.abs(v)) > bound:
        return f"exceeds the bound {bound:g} (max |value| = {np.max(np.abs(v)):.4g})"
    return ""


def linearisation(plant: Plant, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """``(fx, fu, hx, method)`` along the trajectory ``x(0..N)`` driven by ``u(0..N-1)``.

    ``fx[t] = df/dx``, ``fu[t] = df/du`` at ``(x(t), u(t))``, ``hx[t] = dh/dx`` at
    ``x(t+1)``: the plant's own Jacobians when it has them, central differences
    otherwise.  :func:`stages.artifacts.chain_jacobians` turns them into the
    lifted ``d y / d u``.
    """
    n, l, m = plant.n, plant.l, plant.m
    N = u.shape[0]
    analytic = getattr(plant, "has_jacobians", False)
    fx, fu, hx = np.empty((N, n, n)), np.empty((N, n, l)), np.empty((N, m, n))
    for t in range(N):
        if analytic:
            fx[t], fu[t] = plant.jacobians(x[t], u[t])
            hx[t] = plant.output_jacobian(x[t + 1])
        else:
            fx[t], fu[t] = _fd_step_jacobians(plant, x[t], u[t])
            hx[t] = _fd_output_jacobian(plant, x[t + 1])
    return fx, fu, hx, "analytic" if analytic else "finite-difference"


def lifted_jacobian(plant: Plant, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, str]:
    """``d y(1..N) / d u(0..N-1)`` along the trajectory ``x(0..N)``, shape ``(N*m, N*l)``, and the method."""
    fx, fu, hx, method = linearisation(plant, x, u)
    return chain_jacobians(fx, fu, hx), method


def _fd_step(v: np.ndarray) -> np.ndarray:
    return 1e-6 * np.maximum(1.0, np.abs(v))


def _fd_step_jacobians(plant: Plant, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    hx, hu = _fd_step(x), _fd_step(u)
    fx = np.empty((plant.n, plant.n))
    fu = np.empty((plant.n, plant.l))
    for i in range(plant.n):
        d = np.zeros_like(x)
        d[i] = hx[i]
        fx[:, i] = (plant.step(x + d, u) - plant.step(x - d, u)) / (2 * hx[i])
    for j in range(plant.l):
        d = np.zeros_like(u)
        d[j] = hu[j]
        fu[:, j] = (plant.step(x, u + d) - plant.step(x, u - d)) / (2 * hu[j])
    return fx, fu


def _fd_output_jacobian(plant: Plant, x: np.ndarray) -> np.ndarray:
    hx = _fd_step(x)
    H = np.empty((plant.m, plant.n))
    for i in range(plant.n):
        d = np.zeros_like(x)
        d[i] = hx[i]
        H[:, i] = (np.asarray(plant.output(x + d)) - np.asarray(plant.output(x - d))) / (2 * hx[i])
    return H
