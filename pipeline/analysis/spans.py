"""Linear algebra for the bound checks: spectral norms and radii, and the certified span search.

:func:`span_norms` gives, for a sequence of square matrices ``M_0 .. M_{K-1}``, the
norm of every product ``M_{j+h} ... M_j`` from ``j = 0`` and the worst over ``j``
for each span ``h``, exactly (every value is a singular value decomposition's),
while decomposing only the products a Cholesky certificate cannot prove smaller
than the worst found.  Nothing here knows about ILC: :mod:`pipeline.analysis.bounds`
applies it to ``I - L_k J_k`` and ``I - J_k L_k``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np


#: above this matrix size the products of the span norms are formed one chain at a time
#: (memory ``O(n^2)`` instead of ``O(K n^2)``), and the spectral radius is found by
#: Arnoldi iteration (ARPACK), capped at ``ARPACK_MAXITER`` restarts (NaN if it does
#: not converge).  Norms are always exact: the largest singular value of a dense
#: decomposition (Lanczos converges too slowly on the clustered spectra here).
DENSE_MAX = 400


ARPACK_TOL = 1e-12


ARPACK_MAXITER = 300


def spectral_norm(M: np.ndarray) -> float:
    """``||M||_2``, the largest singular value (NaN for a non-finite ``M``)."""
    if min(M.shape) == 0:
        return 0.0
    if not np.all(np.isfinite(M)):
        return float("nan")
    return float(np.linalg.svd(M, compute_uv=False)[0])


def spectral_radius(M: np.ndarray) -> float:
    """Largest eigenvalue modulus (NaN for a non-finite ``M``, or when, for a large matrix, the Arnoldi
    iteration does not converge)."""
    if min(M.shape) == 0:
        return 0.0
    if not np.all(np.isfinite(M)):
        return float("nan")
    if M.shape[0] <= DENSE_MAX:
        return float(np.max(np.abs(np.linalg.eigvals(M))))
    from scipy.sparse.linalg import ArpackNoConvergence, eigs

    try:
        return float(np.max(np.abs(eigs(M, k=1, which="LM", tol=ARPACK_TOL, maxiter=ARPACK_MAXITER,
                                        return_eigenvectors=False, v0=np.ones(M.shape[0])))))
    except ArpackNoConvergence:
        return float("nan")


@dataclass(frozen=True)
class SpanNorms:
    """Norms of the products ``prod_{i=j..j+h} M_i`` (later factors on the left).

    ``first[h]``: the product from ``j = 0`` (``||M_h ... M_0||``); ``worst[h]``:
    ``s(h) = max_j ||M_{j+h} ... M_j||``; ``argmax[h]``: the ``j`` attaining it.
    """

    first: np.ndarray
    worst: np.ndarray
    argmax: np.ndarray


#: a product is skipped only when proved below ``(1 - margin)`` times the largest norm found, the
#: margin ``max(CERTIFY_MARGIN, ROUNDING * n^2 eps)`` far above the rounding of the proof (the
#: Gram product, the Cholesky factorisation, the Frobenius sum: ``O(n^2 eps)`` at worst) and of
#: the decompositions (``O(n eps)``), so that a skipped product's decomposition could never have
#: given the largest value.
CERTIFY_MARGIN = 1e-10


ROUNDING = 16.0


#: products decomposed per round while searching for the worst of a span
SVD_BATCH = 4


def skip_margin(n: int) -> float:
    """The relative margin of a skip for ``n x n`` products (see :data:`CERTIFY_MARGIN`)."""
    return max(CERTIFY_MARGIN, ROUNDING * n * n * np.finfo(float).eps)


def certified_below(grams: np.ndarray | Sequence[np.ndarray], bound: float) -> np.ndarray:
    """For each Gram matrix ``G = Q^T Q``: True when ``||Q||_2 < bound (1 - margin)`` is certified.

    The certificate is a Cholesky factorisation of ``t I - G`` with ``t = bound^2
    (1 - margin)^2`` (margin: :func:`skip_margin`): it exists only if every
    eigenvalue of ``G`` is below ``t``, up to rounding of order ``n^2 eps t``, far
    inside the margin.  Pass the Gram matrices of scaled products ``Q = P / s``
    and ``bound / s`` with ``s`` about ``||P||`` (:func:`span_norms` uses the
    largest norm found), so that ``bound^2`` neither underflows nor overflows.
    It costs a Gram product and a factorisation, about a sixth of a singular
    value decomposition at ``n = 50``.  False means "not certified", not "larger".
    """
    from scipy.linalg import lapack

    out = np.zeros(len(grams), dtype=bool)
    if not len(grams):
        return out
    A = -np.asarray(grams, dtype=float)
    n = A.shape[-1]
    t = (bound * (1.0 - skip_margin(n))) ** 2
    if not (np.isfinite(t) and t > np.finfo(float).tiny / np.finfo(float).eps):  # t far from subnormal
        return out
    diagonal = np.arange(n)
    A[:, diagonal, diagonal] += t
    potrf = lapack.dpotrf
    for i in range(len(A)):  # one LAPACK call each: half the time of numpy's batched cholesky at n = 50
        # A[i].T is A[i]'s Fortran-ordered view (no copy); its upper triangle is A[i]'s lower one
        out[i] = potrf(A[i].T, lower=0, clean=0, overwrite_a=1)[1] == 0
    return out


def _gram(P: np.ndarray) -> np.ndarray:
    return np.matmul(np.swapaxes(P, -1, -2), P)


def frobenius(P: np.ndarray) -> np.ndarray:
    """Frobenius norms of the matrices of a stack; those whose sum of squares may have lost
    squares to underflow (or overflowed) are computed again from the matrix scaled by its
    largest entry."""
    P = np.asarray(P, dtype=float)
    fro = np.sqrt(np.einsum("...ab,...ab->...", P, P))
    suspect = ~((fro > 1e-145) & (fro < 1e150))  # below: squares under 1e-308 could matter at 1e-15
    if np.any(suspect):
        Q = P[suspect]
        scale = np.abs(Q).max(axis=(-2, -1))
        safe = np.where(scale > 0, scale, 1.0)
        Q = Q / safe[..., None, None]
        fro = np.array(fro, dtype=float, copy=True)
        fro[suspect] = scale * np.sqrt(np.einsum("...ab,...ab->...", Q, Q))
    return fro


def _nan_spans(K: int) -> SpanNorms:
    return SpanNorms(first=np.full(K, np.nan), worst=np.full(K, np.nan), argmax=np.zeros(K, dtype=int))


def span_norms(M: Sequence[np.ndarray]) -> SpanNorms:
    """Exact spectral norms of the first products and the worst product of every span.

    All ``K (K+1) / 2`` products are formed, one batched matrix product per span
    length ``h``.  The worst of each span is found exactly without decomposing
    every product: the first and the one at the previous span's worst ``j`` (the
    likely worst) are decomposed first; a product
    whose Frobenius norm, or :func:`certified_below`, proves it below the largest
    norm found (by :func:`skip_margin`) is skipped; the rest are decomposed, the
    largest Frobenius norms first, re-certifying the others whenever the largest
    norm found grows.  So ``worst[h]`` is the maximum of every product's
    decomposition and ``argmax[h]`` the smallest ``j`` attaining it, bit for bit
    as decomposing all of them.  With a non-finite matrix, everything is NaN.
    """
    K = len(M)
    if K and not all(np.all(np.isfinite(m)) for m in M):
        return _nan_spans(K)
    if K and M[0].shape[0] > DENSE_MAX:
        return _span_norms_by_chain(M)
    M = np.asarray(M, dtype=float)
    first, worst, argmax = np.empty(K), np.empty(K), np.empty(K, dtype=int)
    P = M.copy()  # P[j] = M_{j+h} ... M_j
    keep = 1.0 - skip_margin(M.shape[-1]) if K else 1.0
    previous = 0
    for h in range(K):
        if h:
            P = np.matmul(M[h:], P[: K - h])
        n = K - h
        fro = frobenius(P)
        seeds = sorted({0, min(previous, n - 1)})
        values = np.linalg.svd(P[seeds], compute_uv=False)[:, 0]
        first[h] = values[0]
        best, best_j = _best(values, seeds, -np.inf, 0)
        open_ = np.ones(n, dtype=bool)
        open_[seeds] = False
        candidates = np.flatnonzero(open_ & ~(fro < best * keep))
        candidates = candidates[np.argsort(-fro[candidates], kind="stable")]
        scale, grams = best, None  # grams: of the candidates scaled by 1 / scale
        if candidates.size and scale > 0:
            grams = _gram(P[candidates] / scale)
            still = ~certified_below(grams, 1.0)
            candidates, grams = candidates[still], grams[still]
        while candidates.size:
            batch, candidates = candidates[:SVD_BATCH], candidates[SVD_BATCH:]
            grams = None if grams is None else grams[SVD_BATCH:]
            values = np.linalg.svd(P[batch], compute_uv=False)[:, 0]
            grown = values.max() > best
            best, best_j = _best(values, batch, best, best_j)
            if grown and candidates.size:
                still = ~(fro[candidates] < best * keep)
                if grams is not None:
                    still &= ~certified_below(grams, best / scale)
                    grams = grams[still]
                candidates = candidates[still]
        worst[h], argmax[h] = best, best_j
        previous = best_j
    return SpanNorms(first=first, worst=worst, argmax=argmax)


def _best(values: np.ndarray, js, best: float, best_j: int) -> tuple[float, int]:
    """The larger of ``best`` and ``values``; on a tie the smallest ``j`` (as ``np.argmax`` over all)."""
    for value, j in zip(values, js):
        if value > best or (value == best and j < best_j):
            best, best_j = float(value), int(j)
    return best, best_j


def _span_norms_by_chain(M) -> SpanNorms:
    """:func:`span_norms` for large matrices: each chain ``j`` formed in turn, one product in memory;
    a product that the Frobenius norm or :func:`certified_below` proves below the worst of its
    span found so far is not decomposed."""
    K = len(M)
    keep = 1.0 - skip_margin(M[0].shape[-1])
    first, worst, argmax = np.empty(K), np.full(K, -np.inf), np.zeros(K, dtype=int)
    for j in range(K):
        P = None
        for h in range(K - j):
            P = M[j] if P is None else M[j + h] @ P
            if j and worst[h] > 0 and (frobenius(P) < worst[h] * keep or certified_below([_gram(P / worst[h])], 1.0)[0]):
                continue
            value = spectral_norm(P)
            if j == 0:
                first[h] = value
            if value > worst[h]:
                worst[h], argmax[h] = value, j
    return SpanNorms(first=first, worst=worst, argmax=argmax)
