"""Extended dynamic mode decomposition with inputs (paper eqs. 10-18, SPEC section 2).

From trials with states ``x(0..N)``, inputs ``u(0..N-1)`` and outputs, with
``X1 = [psi(x(0)) .. psi(x(N-1))]``, ``X2 = [psi(x(1)) .. psi(x(N))]``,
``U = [u(0) .. u(N-1)]`` (columns of several trials side by side):

    [A, B] = X2 [X1; U]^+          (eq. 15)
    C      = Y  X1^+               (eq. 18, with Y = h(x(0..N-1)) = C_p X)

The pseudo-inverses use one SVD each, with singular values at or below
``rcond * s_max`` treated as zero (``rcond`` defaults to ``max(shape) * eps``, the
LAPACK ``gelsd`` convention; numpy's ``pinv`` cuts the same way).

:func:`edmd` and :func:`pinv_svd` check the shapes of their arguments, and nothing
else, before any arithmetic; a wrong shape raises
:class:`~stages.errors.ShapeError` naming the argument.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from stages._checks import check_shape
from stages.artifacts import Trial
from stages.errors import ShapeError
from stages.identify.lifting import Lifting


@dataclass(frozen=True)
class EdmdFit:
    """``A``: ``(N_psi, N_psi)``, ``B``: ``(N_psi, l)``, ``C``: ``(m, N_psi)``, and diagnostics."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    spectral_radius: float
    condition_number: float


def pinv_svd(M: np.ndarray, rcond: float | None = None) -> tuple[np.ndarray, float]:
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
    check_shape("M", M, "p", "q")
    U, s, Vt = np.linalg.svd(M, full_matrices=False)
    if rcond is None:
        rcond = max(M.shape) * np.finfo(float).eps
    keep = s > rcond * s[0] if s.size and s[0] > 0 else np.zeros_like(s, dtype=bool)
    inv = (Vt[keep].T / s[keep]) @ U[:, keep].T
    cond = float(s[0] / s[-1]) if s.size and s[-1] > 0 else float("inf")
    return inv, cond


def edmd(trials: Sequence[Trial], lifting: Lifting, rcond: float | None = None) -> EdmdFit:
    """Fit ``(A, B, C)`` on the pairs of all ``trials`` (eqs. 10-18, SPEC section 2).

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
    _check_trials(trials, lifting.n)
    X1 = np.hstack([lifting(t.x[:-1]).T for t in trials])
    X2 = np.hstack([lifting(t.x[1:]).T for t in trials])
    U = np.hstack([t.u.T for t in trials])
    Y = np.hstack([np.column_stack([t.y0[:, None], t.y[:-1].T]) for t in trials])
    regressor = np.vstack([X1, U])
    with np.errstate(all="ignore"):
        regressor_pinv, cond = pinv_svd(regressor, rcond)
        AB = X2 @ regressor_pinv
        X1_pinv, _ = pinv_svd(X1, rcond)
        C = Y @ X1_pinv
    n_psi = X1.shape[0]
    A, B = AB[:, :n_psi], AB[:, n_psi:]
    radius = float(np.max(np.abs(np.linalg.eigvals(A)))) if np.all(np.isfinite(A)) else float("inf")
    return EdmdFit(A=A, B=B, C=C, spectral_radius=radius, condition_number=cond)


def _check_trials(trials: Sequence[Trial], n: int) -> None:
    if not len(trials):
        raise ShapeError("trials", "(k,) with k >= 1", (0,))
    _, l = check_shape("trials[0].u", trials[0].u, "N", "l")
    (m,) = check_shape("trials[0].y0", trials[0].y0, "m")
    for i, t in enumerate(trials):
        N, _ = check_shape(f"trials[{i}].u", t.u, "N", l)
        check_shape(f"trials[{i}].x", t.x, N + 1, n)
        check_shape(f"trials[{i}].y", t.y, N, m)
        check_shape(f"trials[{i}].y0", t.y0, m)
