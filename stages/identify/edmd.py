"""Extended dynamic mode decomposition with inputs (paper eqs. 10-18; docs/decisions.md, "Identification").

From trials with states ``x(0..N)``, inputs ``u(0..N-1)`` and outputs, with
``X1 = [psi(x(0)) .. psi(x(N-1))]``, ``X2 = [psi(x(1)) .. psi(x(N))]``,
``U = [u(0) .. u(N-1)]`` (columns of several trials side by side):

    [A, B] = X2 [X1; U]^+          (eq. 15)
    C      = Y  X1^+               (eq. 18, with Y = h(x(0..N-1)) = C_p X)

The pseudo-inverses use one SVD each, with singular values at or below
``rcond * s_max`` treated as zero (``rcond`` defaults to ``max(shape) * eps``, the
LAPACK ``gelsd`` convention; numpy's ``pinv`` cuts the same way).

Regularisation (:func:`filtered_pinv`; ``poilc.rank``, ``poilc.alpha``), from the same SVD ``M = U S V^T``:

- ``rank = r`` keeps at most the ``r`` largest singular values (truncated SVD),
  never one the ``rcond`` rule drops; a matrix with fewer singular values keeps
  all it has (the design refuses ``r > N_psi + l`` when it is built);
- ``alpha > 0`` (Tikhonov, ridge) replaces ``1/s`` by the filter factor
  ``s / (s^2 + alpha)`` on the kept directions: ``M^T (M M^T + alpha I)^-1``
  without forming ``M M^T``;
- ``alpha = 0`` and ``rank = None`` is :func:`pinv_svd` itself, bit for bit.

:func:`stabilise` scales the eigenvalues of an ``A`` outside a bound onto it.

:func:`edmd` and :func:`pinv_svd` check the shapes of their arguments, and nothing
else, before any arithmetic; a wrong shape raises
:class:`~stages.errors.ShapeError` naming the argument.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from stages._checks import refuse_wrong_shape
from stages._types import FloatArray
from stages.artifacts import Trial
from stages.errors import ParameterError, ShapeError
from stages.identify.lifting import Lifting


@dataclass(frozen=True)
class EdmdFit:
    """``A``: ``(N_psi, N_psi)``, ``B``: ``(N_psi, l)``, ``C``: ``(m, N_psi)``, and diagnostics."""

    A: FloatArray
    B: FloatArray
    C: FloatArray
    spectral_radius: float
    condition_number: float


#: :func:`stabilise` falls back to scaling the whole ``A`` when its eigenvector matrix is
#: worse conditioned than this (``A`` is not diagonalisable to working precision)
EIGENVECTOR_CONDITION_MAX = 1e12


def pinv_svd(M: FloatArray, rcond: float | None = None) -> tuple[FloatArray, float]:
    """Moore-Penrose pseudo-inverse of ``M`` and the 2-norm condition number of ``M``.

    The pseudo-inverse of eqs. 15 and 18, by one SVD ``M = U S V^T``: ``V S^+ U^T``
    with the singular values at or below ``rcond * s[0]`` dropped.

    Parameters
    ----------
    M : ndarray, shape (p, q)
        Any matrix, including an empty or a zero one.
    rcond : float, optional
        Relative cut-off; ``max(p, q) * eps`` if None.

    Returns
    -------
    inv : ndarray, shape (q, p)
        The pseudo-inverse (zero for a zero or empty ``M``).
    cond : float
        ``s[0] / s[-1]``; ``inf`` if the smallest singular value is exactly zero or
        ``M`` is empty.

    Raises
    ------
    ShapeError
        If ``M`` is not 2-D.
    """
    refuse_wrong_shape("M", M, "p", "q")
    U, s, Vt = np.linalg.svd(M, full_matrices=False)
    if rcond is None:
        rcond = max(M.shape) * np.finfo(float).eps
    keep = s > rcond * s[0] if s.size and s[0] > 0 else np.zeros_like(s, dtype=bool)
    inv = (Vt[keep].T / s[keep]) @ U[:, keep].T
    cond = float(s[0] / s[-1]) if s.size and s[-1] > 0 else float("inf")
    return inv, cond


def filtered_pinv(
    M: FloatArray, rcond: float | None = None, alpha: float = 0.0, rank: int | None = None
) -> tuple[FloatArray, float]:
    """The regularised pseudo-inverse of ``M`` by one SVD, and the condition number of ``M``.

    ``V F U^T`` with the filter factors ``F = 1/s`` (``alpha = 0``) or
    ``s / (s^2 + alpha)`` (ridge: ``M^T (M M^T + alpha I)^-1``) on the kept singular
    values: those above ``rcond * s[0]`` (see :func:`pinv_svd`), and of them at most
    the ``rank`` largest.  ``alpha = 0`` with ``rank = None`` is :func:`pinv_svd`,
    bit for bit; so is ``alpha = 0`` with a ``rank`` that keeps every direction the
    ``rcond`` rule keeps.

    Parameters
    ----------
    M : ndarray, shape (p, q)
    rcond : float, optional
        Relative cut-off; ``max(p, q) * eps`` if None.
    alpha : float
        Tikhonov parameter, ``>= 0``.
    rank : int, optional
        Keep at most this many singular values (``>= 1``); all of them (that pass
        ``rcond``) if None, or if ``M`` has fewer.

    Returns
    -------
    inv : ndarray, shape (q, p)
    cond : float
        ``s[0] / s[-1]`` of ``M`` itself (the data, not the regularised problem).

    Raises
    ------
    ShapeError
        If ``M`` is not 2-D.
    ParameterError
        If ``alpha < 0`` or ``rank < 1`` (a ``ValueError``).
    """
    if not alpha >= 0:
        raise ParameterError("alpha", repr(alpha), "a number >= 0")
    if rank is not None and rank < 1:
        raise ParameterError("rank", repr(rank), "an integer >= 1 or None")
    if alpha == 0 and rank is None:
        return pinv_svd(M, rcond)
    refuse_wrong_shape("M", M, "p", "q")
    U, s, Vt = np.linalg.svd(M, full_matrices=False)
    if rcond is None:
        rcond = max(M.shape) * np.finfo(float).eps
    keep = s > rcond * s[0] if s.size and s[0] > 0 else np.zeros_like(s, dtype=bool)
    if rank is not None:
        keep[rank:] = False  # s is sorted: the rank largest are the first
    if alpha == 0:
        inv = (Vt[keep].T / s[keep]) @ U[:, keep].T
    else:
        sk = s[keep]
        inv = (Vt[keep].T * (sk / (sk * sk + alpha))) @ U[:, keep].T
    cond = float(s[0] / s[-1]) if s.size and s[-1] > 0 else float("inf")
    return inv, cond


def stabilise(A: FloatArray, bound: float) -> tuple[FloatArray, str]:
    """``A`` with its eigenvalues outside ``|lambda| <= bound`` scaled onto the bound.

    By the eigendecomposition ``A = V diag(lambda) V^-1``: each ``lambda`` with
    ``|lambda| > bound`` becomes ``lambda * bound / |lambda|`` (same argument, same
    eigenvector); the others and the eigenvectors are unchanged.  A complex
    conjugate pair has one modulus, so it is scaled as a pair and the result is
    real (its imaginary rounding residue is dropped).  When ``V`` is worse
    conditioned than :data:`EIGENVECTOR_CONDITION_MAX` (``A`` not diagonalisable to
    working precision), or not finite, the whole ``A`` is scaled by
    ``bound / rho(A)`` instead (every eigenvalue shrinks by that factor).

    Parameters
    ----------
    A : ndarray, shape (p, p)
        A finite square matrix.
    bound : float
        The spectral radius to scale onto, ``> 0``.

    Returns
    -------
    A_stable : ndarray, shape (p, p)
        Real, with spectral radius ``bound`` (to rounding) if ``rho(A) > bound``;
        ``A`` itself otherwise.
    method : str
        ``"eigenvalues"``, ``"whole matrix"`` (the fall-back) or ``""`` (nothing to do).
    """
    refuse_wrong_shape("A", A, "p", "p")
    lam, V = np.linalg.eig(A)
    modulus = np.abs(lam)
    rho = float(np.max(modulus)) if lam.size else 0.0
    if not rho > bound:
        return A, ""
    outside = modulus > bound
    with np.errstate(all="ignore"):
        cond_V = np.linalg.cond(V)
    if np.isfinite(cond_V) and cond_V <= EIGENVECTOR_CONDITION_MAX:
        scaled = np.where(outside, lam * (bound / np.where(outside, modulus, 1.0)), lam)
        A_stable = np.linalg.solve(V.T, (V * scaled).T).T  # V diag(scaled) V^-1
        return np.ascontiguousarray(A_stable.real), "eigenvalues"
    return A * (bound / rho), "whole matrix"


def edmd(
    trials: Sequence[Trial], lifting: Lifting, rcond: float | None = None, alpha: float = 0.0, rank: int | None = None
) -> EdmdFit:
    """Fit ``(A, B, C)`` on the pairs of all ``trials`` (eqs. 10-18).

    ``[A, B] = X2 [X1; U]^+`` (eq. 15) and ``C = Y X1^+`` (eq. 18), the columns of
    the trials side by side (no pair straddles two trials).

    Parameters
    ----------
    trials : sequence of Trial
        At least one trial; trial ``i`` has ``u`` ``(N_i, l)``, ``x``
        ``(N_i + 1, n)``, ``y`` ``(N_i, m)`` and ``y0`` ``(m,)``, with ``l`` and
        ``m`` those of the first trial and ``n = lifting.n``.
    lifting : Lifting
        The observables ``psi``: ``(T, n) -> (T, N_psi)``.
    rcond : float, optional
        Relative cut-off of both pseudo-inverses (see :func:`pinv_svd`).
    alpha : float
        Tikhonov parameter of both pseudo-inverses (see :func:`filtered_pinv`):
        ``[A, B] = X2 M^T (M M^T + alpha I)^-1`` with ``M = [X1; U]``, and ``C``
        likewise with ``X1``.  0 (the default) is today's least-squares fit, bit for bit.
    rank : int, optional
        Keep at most the ``rank`` largest singular values of ``[X1; U]``, and of
        ``X1`` (which has ``l`` fewer rows: all of its at most ``N_psi``, when
        ``rank >= N_psi``); None: the ``rcond`` rule alone.

    Returns
    -------
    EdmdFit
        ``A`` ``(N_psi, N_psi)``, ``B`` ``(N_psi, l)``, ``C`` ``(m, N_psi)``, the
        spectral radius of ``A`` (``inf`` if ``A`` is not finite) and the condition
        number of ``[X1; U]``.  Overflow gives non-finite entries, silently: the
        bad-model policy of the design judges them.

    Raises
    ------
    ShapeError
        If ``trials`` is empty or an array of a trial has the wrong shape; the
        message names it, e.g. ``trials[1].x``.
    """
    _refuse_bad_trials(trials, lifting.n)
    X1 = np.hstack([lifting(t.x[:-1]).T for t in trials])
    X2 = np.hstack([lifting(t.x[1:]).T for t in trials])
    U = np.hstack([t.u.T for t in trials])
    Y = np.hstack([np.column_stack([t.y0[:, None], t.y[:-1].T]) for t in trials])
    regressor = np.vstack([X1, U])
    with np.errstate(all="ignore"):
        regressor_pinv, cond = filtered_pinv(regressor, rcond, alpha, rank)
        AB = X2 @ regressor_pinv
        X1_pinv, _ = filtered_pinv(X1, rcond, alpha, rank)
        C = Y @ X1_pinv
    n_psi = X1.shape[0]
    A, B = AB[:, :n_psi], AB[:, n_psi:]
    radius = float(np.max(np.abs(np.linalg.eigvals(A)))) if np.all(np.isfinite(A)) else float("inf")
    return EdmdFit(A=A, B=B, C=C, spectral_radius=radius, condition_number=cond)


def _refuse_bad_trials(trials: Sequence[Trial], n: int) -> None:
    if not len(trials):
        raise ShapeError("trials", "(k,) with k >= 1", (0,))
    _, l = refuse_wrong_shape("trials[0].u", trials[0].u, "N", "l")
    (m,) = refuse_wrong_shape("trials[0].y0", trials[0].y0, "m")
    for i, t in enumerate(trials):
        N, _ = refuse_wrong_shape(f"trials[{i}].u", t.u, "N", l)
        refuse_wrong_shape(f"trials[{i}].x", t.x, N + 1, n)
        refuse_wrong_shape(f"trials[{i}].y", t.y, N, m)
        refuse_wrong_shape(f"trials[{i}].y0", t.y0, m)
