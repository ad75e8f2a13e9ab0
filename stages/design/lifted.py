"""The lifted (super-vector) model of a linear state-space model (paper eqs. 28-30).

For ``z(t+1) = A z(t) + B u(t)``, ``y(t) = C z(t)`` over a trial of ``N`` samples,
``y(1..N) = G u(0..N-1) + d`` with

    G = [[C B, 0, ...], [C A B, C B, ...], ..., [C A^{N-1} B, ..., C B]]   (eq. 29)
    d = [C A; C A^2; ...; C A^N] z(0)                                      (eq. 30)

``G`` is block lower-triangular Toeplitz, fixed by its Markov blocks ``C A^i B``.

Every function checks the shapes of its array arguments, and nothing else, before
any arithmetic (``A`` ``(n, n)``, ``B`` ``(n, l)``, ``C`` ``(m, n)``, ``z0``
``(n,)``, ``u`` ``(N, l)``, ``markov`` ``(N, m, l)``); a wrong shape raises
:class:`~stages.errors.ShapeError` naming the argument.  Overflow (the blocks of an
unstable ``A`` over a long trial) gives ``inf``/``nan`` entries, silently: the
design stage judges them.
"""

from __future__ import annotations

import numpy as np

from stages._checks import refuse_wrong_shape
from stages._types import FloatArray


def markov_blocks(A: FloatArray, B: FloatArray, C: FloatArray, N: int) -> FloatArray:
    """The Markov blocks ``C A^i B`` for ``i = 0..N-1`` (the blocks of eq. 29).

    Parameters
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, l)
    C : ndarray, shape (m, n)
        The model ``z(t+1) = A z(t) + B u(t)``, ``y(t) = C z(t)``.
    N : int
        Number of blocks (samples of a trial).

    Returns
    -------
    ndarray, shape (N, m, l)
        Block ``i`` is ``C A^i B``.

    Raises
    ------
    ShapeError
        If ``A`` is not square or ``B``, ``C`` do not fit it.
    """
    n, _ = refuse_wrong_shape("A", A, "n", "n")
    refuse_wrong_shape("B", B, n, "l")
    refuse_wrong_shape("C", C, "m", n)
    out = np.empty((N, C.shape[0], B.shape[1]))
    AiB = B
    with np.errstate(all="ignore"):
        for i in range(N):
            out[i] = C @ AiB
            AiB = A @ AiB
    return out


def toeplitz(markov: FloatArray) -> FloatArray:
    """The lifted matrix ``G`` of eq. 29 from its Markov blocks.

    Parameters
    ----------
    markov : ndarray, shape (N, m, l)
        ``markov[i] = C A^i B``, as from :func:`markov_blocks`.

    Returns
    -------
    ndarray, shape (N*m, N*l)
        Block ``(t, s)`` is ``markov[t - s]`` for ``t >= s``, zero above the diagonal.

    Raises
    ------
    ShapeError
        If ``markov`` is not 3-D.
    """
    refuse_wrong_shape("markov", markov, "N", "m", "l")
    N, m, l = markov.shape
    G = np.zeros((N, m, N, l))
    t, s = np.tril_indices(N)  # every block on and below the diagonal, in one assignment
    G[t, :, s, :] = markov[t - s]
    return G.reshape(N * m, N * l)


def free_response(A: FloatArray, C: FloatArray, z0: FloatArray, N: int) -> FloatArray:
    """The free response ``d = [C A z0; C A^2 z0; ...; C A^N z0]`` of eq. 30.

    Parameters
    ----------
    A : ndarray, shape (n, n)
    C : ndarray, shape (m, n)
        The model's dynamics and output matrices.
    z0 : array_like, shape (n,)
        Initial (lifted) state.
    N : int
        Number of samples.

    Returns
    -------
    ndarray, shape (N*m,)
        ``y(1..N)`` with zero input, stacked time-major.

    Raises
    ------
    ShapeError
        If ``A`` is not square or ``C``, ``z0`` do not fit it.
    """
    n, _ = refuse_wrong_shape("A", A, "n", "n")
    refuse_wrong_shape("C", C, "m", n)
    refuse_wrong_shape("z0", z0, n)
    out = np.empty((N, C.shape[0]))
    z = np.asarray(z0, dtype=float)
    with np.errstate(all="ignore"):
        for t in range(N):
            z = A @ z
            out[t] = C @ z
    return out.reshape(-1)


def rollout(A: FloatArray, B: FloatArray, C: FloatArray, z0: FloatArray, u: FloatArray) -> FloatArray:
    """Step-by-step simulation of the model, the oracle of eqs. 28-30.

    Parameters
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, l)
    C : ndarray, shape (m, n)
        The model ``z(t+1) = A z(t) + B u(t)``, ``y(t) = C z(t)``.
    z0 : array_like, shape (n,)
        Initial (lifted) state.
    u : ndarray, shape (N, l)
        Inputs ``u(0..N-1)``.

    Returns
    -------
    ndarray, shape (N, m)
        Outputs ``y(1..N)``.

    Raises
    ------
    ShapeError
        If ``A`` is not square or ``B``, ``C``, ``z0``, ``u`` do not fit it.
    """
    n, _ = refuse_wrong_shape("A", A, "n", "n")
    _, l = refuse_wrong_shape("B", B, n, "l")
    refuse_wrong_shape("C", C, "m", n)
    refuse_wrong_shape("z0", z0, n)
    refuse_wrong_shape("u", u, "N", l)
    z = np.asarray(z0, dtype=float)
    out = np.empty((u.shape[0], C.shape[0]))
    for t in range(u.shape[0]):
        z = A @ z + B @ u[t]
        out[t] = C @ z
    return out
