"""Extended dynamic mode decomposition with inputs (paper eqs. 10-18, SPEC section 2).

From trials with states ``x(0..N)``, inputs ``u(0..N-1)`` and outputs, with
``X1 = [psi(x(0)) .. psi(x(N-1))]``, ``X2 = [psi(x(1)) .. psi(x(N))]``,
``U = [u(0) .. u(N-1)]`` (columns of several trials side by side):

    [A, B] = X2 [X1; U]^+          (eq. 15)
    C      = Y  X1^+               (eq. 18, with Y = h(x(0..N-1)) = C_p X)

The pseudo-inverses use one SVD each, with singular values below
``rcond * s_max`` treated as zero (``rcond`` defaults to ``max(shape) * eps``, the
LAPACK ``gelsd`` convention).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from stages.artifacts import Trial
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
    """Moore-Penrose pseudo-inverse of ``M`` and the 2-norm condition number of ``M``."""
    U, s, Vt = np.linalg.svd(M, full_matrices=False)
    if rcond is None:
        rcond = max(M.shape) * np.finfo(float).eps
    keep = s > rcond * s[0] if s.size and s[0] > 0 else np.zeros_like(s, dtype=bool)
    inv = (Vt[keep].T / s[keep]) @ U[:, keep].T
    cond = float(s[0] / s[-1]) if s.size and s[-1] > 0 else float("inf")
    return inv, cond


def edmd(trials: Sequence[Trial], lifting: Lifting, rcond: float | None = None) -> EdmdFit:
    """Fit ``(A, B, C)`` on the pairs of all ``trials`` (SPEC section 2)."""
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
