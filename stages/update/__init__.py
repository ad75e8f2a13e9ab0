"""Update stage: the next input from the last input, error and gain.

``lifted_update`` is eq. 24, ``u_{k+1} = u_k + L_k e_k`` on super-vectors;
``ptype_update`` is eq. 66 with SPEC section 4's alignment,
``u_{k+1}(t) = u_k(t) + alpha e_k(t+1)``.
"""

from __future__ import annotations

import numpy as np


def lifted_update(u: np.ndarray, e: np.ndarray, L: np.ndarray) -> np.ndarray:
    """``u + L e`` with ``u``: ``(N, l)``, ``e``: ``(N, m)``, ``L``: ``(N*l, N*m)``; returns ``(N, l)``."""
    return u + (L @ e.reshape(-1)).reshape(u.shape)


def ptype_update(u: np.ndarray, e: np.ndarray, alpha: float) -> np.ndarray:
    """``u(t) + alpha e(t+1)`` for ``t = 0..N-1``.

    ``e`` holds ``e(1..N)``, so row ``t`` of ``e`` is ``e(t+1)``: the error one step
    ahead, which the input at ``t`` changes first (relative degree one).  Needs
    ``l == m``.
    """
    return u + alpha * e
