"""Simulate stage: run the plant on one input and return the :class:`Trial`.

``simulate(plant, u, x0, r, trial)`` runs ``x(t+1) = f(x(t), u(t))`` for
``t = 0..N-1`` from ``x(0) = x0``, records ``y(1..N)`` and ``e = r - y``, and the
plant's linearisation along the trajectory (step and output Jacobians per
sample), which defines its lifted Jacobian ``dy/du``: the bound checks of the
convergence theorems need it and only this stage knows the plant.
"""

from __future__ import annotations

import numpy as np

from stages._types import FloatArray
from stages.artifacts import Trial, chain_jacobians
from stages.errors import DivergenceError, PlantError, ShapeError
from stages.simulate.plants import PLANTS, CaseStudyPlant, LinearPlant, Plant, _short, plant_error, resolve_plant
from stages.simulate.references import REFERENCES, resolve_reference
from stages.simulate.uncertainty import Realisation, Uncertainty

__all__ = [
    "PLANTS",
    "REFERENCES",
    "CaseStudyPlant",
    "LinearPlant",
    "Plant",
    "Realisation",
    "Uncertainty",
    "lifted_jacobian",
    "resolve_plant",
    "resolve_reference",
    "simulate",
    "vector",
]

#: default bound on ``max |x(t)|`` beyond which a trial counts as diverged
DEFAULT_BOUND = 1e6


def simulate(
    plant: Plant,
    u: FloatArray,
    x0: FloatArray,
    r: FloatArray,
    trial: int,
    bound: float = DEFAULT_BOUND,
    w: FloatArray | None = None,
    d: FloatArray | None = None,
) -> Trial:
    """Run one trial.  ``u``: ``(N, l)``, ``x0``: ``(n,)``, ``r``: ``(N, m)``.

    ``w`` (``(N, n)``) is added to every state step, ``x(t+1) = f(x(t), u(t)) + w(t)``, and ``d``
    (``(N, m)``) to the output, ``y(t+1) = h(x(t+1)) + d(t)`` (:mod:`stages.simulate.uncertainty`);
    the Jacobians are the plant's, unchanged by either.  Raises :class:`DivergenceError` naming the trial and the first sample whose
    state or output is non-finite or exceeds ``bound`` in absolute value.
    """
    n, l, m = plant.n, plant.l, plant.m
    u = np.asarray(u, dtype=float)
    N = u.shape[0]
    _refuse_wrong_shapes(u, x0, r, w, d, (N, n, l, m))

    x = np.empty((N + 1, n))
    y = np.empty((N, m))
    x[0] = x0
    limit = min(bound, np.finfo(float).max)  # |v| <= limit: finite and within the bound
    with np.errstate(all="ignore"):
        try:
            y0 = plant.output(x[0])
        except Exception as exc:  # the plant's own error ends the design (PlantError), never the run
            raise plant_error(exc, trial, 0, "output") from None
        y0 = vector(y0, (m,), trial, 0, "output")
        if not np.abs(y0).max() <= limit:
            raise DivergenceError(trial, 0, f"output {_first_bad(y0, bound)}")
        for t in range(N):
            try:
                step = plant.step(x[t], u[t])
            except Exception as exc:
                raise plant_error(exc, trial, t, "step") from None
            x[t + 1] = _declared(step, (n,), trial, t, "step")
            if w is not None:
                x[t + 1] += w[t]
            try:
                out = plant.output(x[t + 1])
            except Exception as exc:
                raise plant_error(exc, trial, t + 1, "output") from None
            y[t] = _declared(out, (m,), trial, t + 1, "output")
            if d is not None:
                y[t] += d[t]
            # one comparison per sample: a NaN or infinite maximum fails it
            if not (np.abs(x[t + 1]).max() <= limit and np.abs(y[t]).max() <= limit):
                for what, value in (("state", x[t + 1]), ("output", y[t])):
                    bad = _first_bad(value, bound)
                    if bad:
                        raise DivergenceError(trial, t + 1, f"{what} {bad}")
    fx, fu, hx, method = linearisation(plant, x, u, trial)
    return Trial(
        trial=trial,
        u=u,
        x=x,
        y0=y0,
        y=y,
        r=np.asarray(r, dtype=float),
        e=r - y,
        fx=fx,
        fu=fu,
        hx=hx,
        jacobian_method=method,
    )


def _refuse_wrong_shapes(
    u: FloatArray,
    x0: FloatArray,
    r: FloatArray,
    w: FloatArray | None,
    d: FloatArray | None,
    dims: tuple[int, int, int, int],
) -> None:
    """:func:`simulate`'s checks of its arguments' shapes against ``dims``, ``(N, n, l, m)`` (``N``: the
    samples of ``u``; ``n``, ``l``, ``m``: the plant's): a :class:`ShapeError` naming the first that is wrong."""
    N, n, l, m = dims
    if u.shape != (N, l):
        raise ShapeError("u", f"(N, {l})", u.shape)
    if np.shape(x0) != (n,):
        raise ShapeError("x0", (n,), np.shape(x0))
    if np.shape(r) != (N, m):
        raise ShapeError("r", (N, m), np.shape(r))
    if w is not None and np.shape(w) != (N, n):
        raise ShapeError("w", (N, n), np.shape(w))
    if d is not None and np.shape(d) != (N, m):
        raise ShapeError("d", (N, m), np.shape(d))


def vector(value: object, shape: tuple[int, ...], trial: int, sample: int, call: str) -> FloatArray:
    """``value``, returned by the plant's ``call``, as a float array of ``shape``: real numbers of
    exactly that shape (a list is fine; complex, text, objects or another shape are a :class:`PlantError`)."""
    try:
        array = np.asarray(value)
    except Exception as exc:  # a ragged sequence, an object whose __array__ raises
        raise PlantError(
            trial, sample, call, f"returned {type(value).__name__} that is not an array ({_short(exc)})"
        ) from None
    if array.dtype.kind not in "iuf":
        raise PlantError(
            trial, sample, call, f"returned values of type {array.dtype} ({_short(repr(value), 80)}), not real numbers"
        )
    if array.shape != shape:
        raise PlantError(
            trial, sample, call, f"returned shape {array.shape}, not {shape} as the plant declares (n, l, m)"
        )
    return array.astype(float, copy=False)


def _first_bad(v: FloatArray, bound: float) -> str:
    if not np.all(np.isfinite(v)):
        return f"is not finite ({v.tolist()})"
    if np.max(np.abs(v)) > bound:
        return f"exceeds the bound {bound:g} (max |value| = {np.max(np.abs(v)):.4g})"
    return ""


def linearisation(
    plant: Plant, x: FloatArray, u: FloatArray, trial: int = 0
) -> tuple[FloatArray, FloatArray, FloatArray, str]:
    """``(fx, fu, hx, method)`` along the trajectory ``x(0..N)`` driven by ``u(0..N-1)``.

    ``fx[t] = df/dx``, ``fu[t] = df/du`` at ``(x(t), u(t))``, ``hx[t] = dh/dx`` at
    ``x(t+1)``: the plant's own Jacobians when it has them, central differences
    otherwise.  :func:`stages.artifacts.chain_jacobians` turns them into the
    lifted ``d y / d u``.  What the plant raises or returns wrongly is a
    :class:`PlantError` naming ``trial``; a non-finite Jacobian is kept (the bound
    checks of that trial are then undetermined).
    """
    n, l, m = plant.n, plant.l, plant.m
    N = u.shape[0]
    analytic = getattr(plant, "has_jacobians", False)
    fx, fu, hx = np.empty((N, n, n)), np.empty((N, n, l)), np.empty((N, m, n))
    with np.errstate(all="ignore"):
        for t in range(N):
            call = "jacobians" if analytic else "step"
            try:
                A, B = plant.jacobians(x[t], u[t]) if analytic else _fd_step_jacobians(plant, x[t], u[t])
                call = "output_jacobian" if analytic else "output"
                H = plant.output_jacobian(x[t + 1]) if analytic else _fd_output_jacobian(plant, x[t + 1])
            except Exception as exc:
                raise plant_error(exc, trial, t, call) from None
            fx[t] = _declared(A, (n, n), trial, t, "jacobians")
            fu[t] = _declared(B, (n, l), trial, t, "jacobians")
            hx[t] = _declared(H, (m, n), trial, t, "output_jacobian")
    return fx, fu, hx, "analytic" if analytic else "finite-difference"


def _declared(value: object, shape: tuple[int, ...], trial: int, sample: int, call: str) -> FloatArray:
    """:func:`vector`, with one cheap test first for what the built-in plants return (a float array of
    the declared shape)."""
    if type(value) is np.ndarray and value.shape == shape and value.dtype.kind == "f":
        return value
    return vector(value, shape, trial, sample, call)


def lifted_jacobian(plant: Plant, x: FloatArray, u: FloatArray) -> tuple[FloatArray, str]:
    """``d y(1..N) / d u(0..N-1)`` along the trajectory ``x(0..N)``, shape ``(N*m, N*l)``, and the method."""
    fx, fu, hx, method = linearisation(plant, x, u)
    return chain_jacobians(fx, fu, hx), method


def _fd_step(v: FloatArray) -> FloatArray:
    return 1e-6 * np.maximum(1.0, np.abs(v))


def _fd_step_jacobians(plant: Plant, x: FloatArray, u: FloatArray) -> tuple[FloatArray, FloatArray]:
    hx, hu = _fd_step(x), _fd_step(u)
    fx = np.empty((plant.n, plant.n))
    fu = np.empty((plant.n, plant.l))
    for i in range(plant.n):
        d = np.zeros_like(x)
        d[i] = hx[i]
        fx[:, i] = (np.asarray(plant.step(x + d, u)) - np.asarray(plant.step(x - d, u))) / (2 * hx[i])
    for j in range(plant.l):
        d = np.zeros_like(u)
        d[j] = hu[j]
        fu[:, j] = (np.asarray(plant.step(x, u + d)) - np.asarray(plant.step(x, u - d))) / (2 * hu[j])
    return fx, fu


def _fd_output_jacobian(plant: Plant, x: FloatArray) -> FloatArray:
    hx = _fd_step(x)
    H = np.empty((plant.m, plant.n))
    for i in range(plant.n):
        d = np.zeros_like(x)
        d[i] = hx[i]
        H[:, i] = (np.asarray(plant.output(x + d)) - np.asarray(plant.output(x - d))) / (2 * hx[i])
    return H
