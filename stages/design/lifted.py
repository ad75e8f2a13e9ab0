"""The lifted (super-vector) model of a linear state-space model (paper eqs. 28-30).

For ``z(t+1) = A z(t) + B u(t)``, ``y(t) = C z(t)`` over a trial of ``N`` samples,
``y(1..N) = G u(0..N-1) + d`` with

    G = [[C B, 0, ...], [C A B, C B, ...], ..., [C A^{N-1} B, ..., C B]]   (eq. 29)
    d = [C A; C A^2; ...; C A^N] z(0)                                      (eq. 30)

``G`` is block lower-triangular Toeplitz, fixed by its Markov blocks ``C A^i B``.
"""

from __future__ import annotations

import numpy as np


def markov_blocks(A: np.ndarray, B: np.ndarray, C: np.ndarray, N: int) -> np.ndarray:
    """The Markov blocks ``C A^i B`` for ``i = 0..N-1``, shape ``(N, m, l)``."""
    out = np.empty((N, C.shape[0], B.shape[1]))
    AiB = B
    with np.errstate(all="ignore"):
        for i in range(N):
            out[i] = C @ AiB
            AiB = A @ AiB
    return out


def toeplitz(markov: np.ndarray) -> np.ndarray:
    """The lifted matrix ``G`` (shape ``(N*m, N*l)``) from its Markov blocks ``(N, m, l)``."""
    N, m, l = markov.shape
    G = np.zeros((N, m, N, l))
    for i in range(N):
        idx = np.arange(N - i)
        G[idx + i, :, idx, :] = markov[i]
    return G.reshape(N * m, N * l)


def free_response(A: np.ndarray, C: np.ndarray, z0: np.ndarray, N: int) -> np.ndarray:
    """``d = [C A z0; C A^2 z0; ...; C A^N z0]``, shape ``(N*m,)``."""
    out = np.empty((N, C.shape[0]))
    z = np.asarray(z0, dtype=float)
    with np.errstate(all="ignore"):
        for t in range(N):
            z = A @ z
            out[t] = C @ z
    return out.reshape(-1)


def rollout(A: np.ndarray, B: np.ndarray, C: np.ndarray, z0: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Step-by-step simulation of the model: ``y(1..N)``, shape ``(N, m)``, for ``u``: ``(N, l)``."""
    z = np.asarray(z0, dtype=float)
    out = np.empty((u.shape[0], C.shape[0]))
    for t in range(u.shape[0]):
        z = A @ z + B @ u[t]
        out[t] = C @ z
    return out
