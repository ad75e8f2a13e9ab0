"""The discounted Riccati equation of POILC's gain (paper eqs. 37-41; docs/decisions.md, "POILC's gain").

For the trial-domain system ``e_{i+1} = e_i - G Delta u_{i+1}`` and the cost (25),
the optimal gain is ``L = (R + G^T P G)^{-1} G^T P`` (eq. 38) with ``P`` the
solution of

    P = Q + gamma P - gamma P G (R + G^T P G)^{-1} G^T P                  (eq. 39)

Two solvers:

``exact`` (closed form).  With ``H = Q^{1/2} G R^{-1/2} = U S V^T``, eq. 39
decouples into ``s^2 p^2 + ((1-gamma) - s^2) p - 1 = 0`` per singular value, whose
positive root is ``p = 2 / (b + sqrt(b^2 + 4 s^2))``, ``b = (1-gamma) - s^2``
(evaluated as ``(sqrt(b^2 + 4 s^2) - b) / (2 s^2)`` where ``b < 0``, to avoid
cancellation when ``s^2 >> 1 - gamma``); then
``P = Q^{1/2} U diag(p) U^T Q^{1/2}`` and
``L = R^{-1/2} V diag(s p / (1 + s^2 p)) U^T Q^{1/2}``.  Directions outside the
range of ``H`` have ``s = 0``, ``p = 1/(1-gamma)``.  One SVD, no tolerance.

``iteration`` (the paper's value iteration, eqs. 40-41) from ``P^0 = 0``,
``L^0 = 0``: ``P^{j+1} = Q + gamma L^{jT} R L^j + gamma (I - G L^j)^T P^j (I - G L^j)``,
then ``L^{j+1}`` from ``P^{j+1}`` by eq. 40, until
``||L^{j+1} - L^j||_F <= tol ||L^{j+1}||_F`` (Algorithm 1's test) and also
``||P^{j+1} - P^j||_F <= tol ||P^{j+1}||_F``: where ``G`` is rank deficient, ``L``
settles while ``P`` still creeps towards ``Q / (1 - gamma)`` in the directions ``G``
cannot reach, at rate ``gamma``, and the test on ``L`` alone would return a wrong ``P``
(and so a wrong ``J_k``).  ``P`` is updated before the first
comparison: computing ``L^1`` from ``P^0 = 0`` would give ``L^1 = L^0 = 0`` and a
literal stopping test would return ``L = 0`` (the start-up trap of Algorithm 1's step 6).

Both require ``0 < gamma < 1`` and symmetric positive definite ``Q`` and ``R``.
The entry points (:func:`solve`, :func:`solve_exact`, :func:`solve_iteration`,
:func:`residual`) check the shapes of their arguments, and nothing else, before
any arithmetic: ``G`` is ``(N*m, N*l)``, ``Q`` and ``P`` are ``(N*m, N*m)``, ``R``
is ``(N*l, N*l)`` and ``gamma`` a scalar; a wrong shape raises
:class:`~stages.errors.ShapeError` naming the argument.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from stages._checks import refuse_wrong_shape
from stages._types import FloatArray
from stages.errors import ParameterError

SOLVERS = ("exact", "iteration")


@dataclass(frozen=True)
class RiccatiSolution:
    """``P``: ``(N*m, N*m)``, ``L``: ``(N*l, N*m)``, the relative residual, iterations (0 for exact);
    for ``exact``, ``s`` and ``p``: the singular values of ``H = Q^{1/2} G R^{-1/2}`` (descending)
    and the roots ``p`` of the scalar Riccati equations (None for ``iteration``)."""

    P: FloatArray
    L: FloatArray
    residual: float
    iterations: int
    converged: bool = True
    s: FloatArray | None = None
    p: FloatArray | None = None


def is_diagonal(M: FloatArray) -> bool:
    """Whether every entry off the diagonal of ``M`` is zero."""
    return not np.any(M - np.diag(np.diag(M)))


def sqrt_and_inv_sqrt(M: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Symmetric ``M^{1/2}`` and ``M^{-1/2}`` of a symmetric positive definite matrix."""
    if is_diagonal(M):
        d = np.sqrt(np.diag(M))
        return np.diag(d), np.diag(1.0 / d)
    w, V = np.linalg.eigh(M)
    r = np.sqrt(w)
    return (V * r) @ V.T, (V / r) @ V.T


def _refuse_wrong_shapes(G: FloatArray, Q: FloatArray, R: FloatArray, gamma: float) -> tuple[int, int]:
    Nm, Nl = refuse_wrong_shape("G", G, "N*m", "N*l")
    refuse_wrong_shape("Q", Q, Nm, Nm)
    refuse_wrong_shape("R", R, Nl, Nl)
    refuse_wrong_shape("gamma", gamma)
    return Nm, Nl


def residual(P: FloatArray, G: FloatArray, Q: FloatArray, R: FloatArray, gamma: float) -> float:
    """Relative residual of eq. 39 at ``P``.

    ``||P - (Q + gamma P - gamma P G (R + G^T P G)^{-1} G^T P)||_F / ||P||_F``
    (what both solvers report); zero, up to rounding, at the solution.

    Parameters
    ----------
    P : ndarray, shape (N*m, N*m)
        Candidate solution of eq. 39.
    G : ndarray, shape (N*m, N*l)
        The lifted model (eq. 29).
    Q : ndarray, shape (N*m, N*m)
        Error weight of the cost (25), symmetric positive definite.
    R : ndarray, shape (N*l, N*l)
        Input-change weight of the cost (25), symmetric positive definite.
    gamma : float
        Discount factor, ``0 < gamma < 1``.

    Returns
    -------
    float
        The relative residual in the Frobenius norm.

    Raises
    ------
    ShapeError
        If an argument has the wrong shape (``P`` is checked last).
    """
    import scipy.linalg  # (here, not at the top: reading a log, which imports this module, needs no scipy)

    Nm, _ = _refuse_wrong_shapes(G, Q, R, gamma)
    refuse_wrong_shape("P", P, Nm, Nm)
    PG = P @ G
    M = R + G.T @ PG
    try:
        with warnings.catch_warnings():  # an ill-conditioned M (a huge G): the residual says what came of it
            warnings.simplefilter("ignore", scipy.linalg.LinAlgWarning)
            K = scipy.linalg.solve(M, PG.T, assume_a="pos")
    except (np.linalg.LinAlgError, ValueError):
        # numerically singular (a huge G): a least-squares solve still gives a residual
        K = scipy.linalg.lstsq(M, PG.T)[0]
    rhs = Q + gamma * P - gamma * PG @ K
    return float(np.linalg.norm(P - rhs) / np.linalg.norm(P))


def gain_from_P(P: FloatArray, G: FloatArray, R: FloatArray) -> FloatArray:
    """Eq. 38 / 40: ``L = (R + G^T P G)^{-1} G^T P``."""
    import scipy.linalg

    GtP = G.T @ P
    L: FloatArray = scipy.linalg.solve(R + GtP @ G, GtP, assume_a="pos")  # (scipy has no type information)
    return L


def scalar_riccati_root(s: FloatArray, gamma: float) -> FloatArray:
    """Positive root ``p`` of ``s^2 p^2 + b p - 1 = 0``, ``b = (1 - gamma) - s^2``.

    ``2 / (b + sqrt(b^2 + 4 s^2))`` where ``b >= 0`` (exact as ``s -> 0``, where
    ``p -> 1/(1-gamma)``) and the equal ``(sqrt(b^2 + 4 s^2) - b) / (2 s^2)`` where
    ``b < 0``: there the first form cancels catastrophically (``s^2 >> 1 - gamma``).
    """
    s = np.asarray(s, dtype=float)
    b = (1.0 - gamma) - s**2
    root = np.hypot(b, 2.0 * s)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(b >= 0, 2.0 / (b + root), (root - b) / (2.0 * s**2))


def solve_exact(
    G: FloatArray, Q: FloatArray, R: FloatArray, gamma: float, with_residual: bool = True
) -> RiccatiSolution:
    """Closed-form solution of eq. 39 by one SVD, and the gain of eq. 38.

    With ``H = Q^{1/2} G R^{-1/2} = U S V^T``, ``P = Q^{1/2} U diag(p) U^T Q^{1/2}``
    and ``L = R^{-1/2} V diag(s p / (1 + s^2 p)) U^T Q^{1/2}``, ``p`` the positive
    root of ``s^2 p^2 + ((1 - gamma) - s^2) p - 1 = 0`` per singular value ``s``
    (see the module docstring).

    Parameters
    ----------
    G : ndarray, shape (N*m, N*l)
        The lifted model (eq. 29); any rank, tall or wide.
    Q : ndarray, shape (N*m, N*m)
        Error weight of the cost (25), symmetric positive definite.
    R : ndarray, shape (N*l, N*l)
        Input-change weight of the cost (25), symmetric positive definite.
    gamma : float
        Discount factor, ``0 < gamma < 1``.
    with_residual : bool, optional
        Compute the :func:`residual` (a third of the time at ``N*m = 2000``); NaN without.

    Returns
    -------
    RiccatiSolution
        ``P`` (eq. 39), ``L`` (eq. 38), the relative :func:`residual` and
        ``iterations=0``.

    Raises
    ------
    ShapeError
        If ``G`` is not 2-D, ``Q`` not ``(N*m, N*m)``, ``R`` not ``(N*l, N*l)`` or
        ``gamma`` not a scalar.
    """
    _refuse_wrong_shapes(G, Q, R, gamma)
    Qh, _ = sqrt_and_inv_sqrt(Q)
    _, Rih = sqrt_and_inv_sqrt(R)
    diagonal = is_diagonal(Qh) and is_diagonal(Rih)  # the usual case: scale rows and columns, no products
    if diagonal:
        qh, rih = np.diag(Qh), np.diag(Rih)
        H = (qh[:, None] * G) * rih[None, :]
    else:
        H = Qh @ G @ Rih
    U, s, Vt = np.linalg.svd(H, full_matrices=False)
    p = scalar_riccati_root(s, gamma)
    c = 1.0 / (1.0 - gamma)  # p in the directions orthogonal to range(U)
    # U diag(p_full) U_full^T = c I + U diag(p - c) U^T: no complement basis needed
    Pt = (U * (p - c)) @ U.T
    Pt[np.diag_indices_from(Pt)] += c
    if diagonal:
        P = (qh[:, None] * Pt) * qh[None, :]
        L = (rih[:, None] * (Vt.T * (s * p / (1.0 + s**2 * p)))) @ (U.T * qh[None, :])
    else:
        P = Qh @ Pt @ Qh
        L = (Rih @ (Vt.T * (s * p / (1.0 + s**2 * p)))) @ (U.T @ Qh)
    P = 0.5 * (P + P.T)
    res = residual(P, G, Q, R, gamma) if with_residual else float("nan")
    return RiccatiSolution(P=P, L=L, residual=res, iterations=0, s=s, p=p)


def solve_iteration(
    G: FloatArray,
    Q: FloatArray,
    R: FloatArray,
    gamma: float,
    tol: float = 1e-10,
    max_iterations: int = 100_000,
    with_residual: bool = True,
) -> RiccatiSolution:
    """The paper's value iteration (eqs. 40-41) from ``P^0 = 0``, ``L^0 = 0``.

    ``P^{j+1} = Q + gamma L^{jT} R L^j + gamma (I - G L^j)^T P^j (I - G L^j)``
    (eq. 41), then ``L^{j+1} = (R + G^T P^{j+1} G)^{-1} G^T P^{j+1}`` (eq. 40),
    until both ``||L^{j+1} - L^j||_F <= tol ||L^{j+1}||_F`` and
    ``||P^{j+1} - P^j||_F <= tol ||P^{j+1}||_F``.

    Parameters
    ----------
    G : ndarray, shape (N*m, N*l)
        The lifted model (eq. 29).
    Q : ndarray, shape (N*m, N*m)
        Error weight of the cost (25), symmetric positive definite.
    R : ndarray, shape (N*l, N*l)
        Input-change weight of the cost (25), symmetric positive definite.
    gamma : float
        Discount factor, ``0 < gamma < 1``.
    tol : float, optional
        Relative tolerance of the stopping test; ``0`` stops only at an exact
        fixed point.
    max_iterations : int, optional
        Give up after this many iterations.
    with_residual : bool, optional
        Compute the :func:`residual` of the last ``P``; NaN without.

    Returns
    -------
    RiccatiSolution
        The last ``P`` and ``L``, the relative :func:`residual`, the number of
        iterations, and ``converged=False`` (with the last iterate) if
        ``max_iterations`` was reached before the stopping test held.

    Raises
    ------
    ShapeError
        If ``G`` is not 2-D, ``Q`` not ``(N*m, N*m)``, ``R`` not ``(N*l, N*l)`` or
        ``gamma`` not a scalar.
    """
    Nm, Nl = _refuse_wrong_shapes(G, Q, R, gamma)
    P = np.zeros((Nm, Nm))
    L = np.zeros((Nl, Nm))
    eye = np.eye(Nm)
    converged = False
    j = 0
    while j < max_iterations:
        j += 1
        M = eye - G @ L
        P_next = Q + gamma * (L.T @ R @ L) + gamma * (M.T @ P @ M)
        P_next = 0.5 * (P_next + P_next.T)
        L_next = gain_from_P(P_next, G, R)
        step_L = np.linalg.norm(L_next - L)
        step_P = np.linalg.norm(P_next - P)
        P, L = P_next, L_next
        if step_L <= tol * np.linalg.norm(L) and step_P <= tol * np.linalg.norm(P):
            converged = True
            break
    res = residual(P, G, Q, R, gamma) if with_residual else float("nan")
    return RiccatiSolution(P=P, L=L, residual=res, iterations=j, converged=converged)


def solve(
    G: FloatArray,
    Q: FloatArray,
    R: FloatArray,
    gamma: float,
    solver: str = "exact",
    tol: float = 1e-10,
    max_iterations: int = 100_000,
    with_residual: bool = True,
) -> RiccatiSolution:
    """Solve eq. 39 for ``P`` and the gain ``L`` of eq. 38 with the chosen solver.

    Parameters
    ----------
    G : ndarray, shape (N*m, N*l)
        The lifted model (eq. 29).
    Q : ndarray, shape (N*m, N*m)
        Error weight of the cost (25), symmetric positive definite.
    R : ndarray, shape (N*l, N*l)
        Input-change weight of the cost (25), symmetric positive definite.
    gamma : float
        Discount factor, ``0 < gamma < 1``.
    solver : {"exact", "iteration"}, optional
        :func:`solve_exact` (the default) or :func:`solve_iteration` (eqs. 40-41).
    tol, max_iterations : optional
        Passed to :func:`solve_iteration`; unused by ``"exact"``.
    with_residual : bool, optional
        Compute the :func:`residual` (NaN without), passed to the solver.

    Returns
    -------
    RiccatiSolution
        As returned by the chosen solver.

    Raises
    ------
    ValueError
        If ``solver`` is not one of :data:`SOLVERS`.
    ShapeError
        If an array argument has the wrong shape (see the solvers).
    """
    if solver == "exact":
        return solve_exact(G, Q, R, gamma, with_residual)
    if solver == "iteration":
        return solve_iteration(G, Q, R, gamma, tol, max_iterations, with_residual)
    raise ParameterError("solver", repr(solver), f"one of {SOLVERS}")
