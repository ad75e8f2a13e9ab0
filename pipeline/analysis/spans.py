"""Linear algebra for the bound checks: spectral norms and radii, and the certified span search.

:func:`span_norms` gives, for a sequence of square matrices ``M_0 .. M_{K-1}``, the
norm of every product ``M_{j+h} ... M_j`` from ``j = 0`` and the worst over ``j``
for each span ``h``, exactly (every value is a singular value decomposition's; above
:data:`DENSE_MAX`, a Gram matrix's largest eigenvalue, see :func:`spectral_norm`),
while decomposing only the products a Cholesky certificate cannot prove smaller
than the worst found.  Nothing here knows about ILC: :mod:`pipeline.analysis.bounds`
applies it to ``I - L_k J_k`` and ``I - J_k L_k``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: above this matrix size the products of the span norms are formed one chain at a time
#: (memory ``O(n^2)`` instead of ``O(K n^2)``), norms are the square root of the largest
#: eigenvalue of the Gram matrix (:func:`spectral_norm`), and the spectral radius is found by
#: Arnoldi iteration (ARPACK), capped at ``ARPACK_MAXITER`` restarts (NaN if it does
#: not converge), unless the matrix is symmetric up to rounding (:func:`norm_and_radius`).
#: (Lanczos iteration converges too slowly on the clustered spectra here.)
DENSE_MAX = 400


ARPACK_TOL = 1e-12


ARPACK_MAXITER = 300


#: the relative error of :func:`spectral_norm` above :data:`DENSE_MAX` that the tests hold it to
#: (against a singular value decomposition); its bound is ``O(n eps)``, ``2e-13`` at ``n = 2000``
GRAM_NORM_RTOL = 1e-11


def spectral_norm(M: np.ndarray) -> float:
    """``||M||_2``, the largest singular value (NaN for a non-finite ``M``).

    Up to :data:`DENSE_MAX` rows and columns, from a singular value decomposition (LAPACK
    ``gesdd``).  Larger, ``sqrt(lambda_max(G))`` of the Gram matrix ``G`` of the smaller side
    (``M^T M`` or ``M M^T``) by LAPACK ``syevr`` for its largest eigenvalue alone, a quarter of
    the time of the decomposition at ``n = 2000``: forming ``G`` and its eigenvalue are backward
    stable, so the error of ``lambda_max`` is at most ``c n eps ||M||^2``, a relative error of
    ``O(n eps)`` in the norm whatever the conditioning of ``M`` (``2e-13`` at ``n = 2000``; tested
    against the decomposition to :data:`GRAM_NORM_RTOL`).
    """
    if min(M.shape) == 0:
        return 0.0
    if not np.all(np.isfinite(M)):
        return float("nan")
    if max(M.shape) <= DENSE_MAX:
        return float(np.linalg.svd(M, compute_uv=False)[0])
    from scipy.linalg import eigh

    scale = float(np.max(np.abs(M)))
    if scale == 0.0:
        return 0.0
    if not 1e-140 < scale < 1e140:  # its squares could underflow or overflow: the norm of M / scale
        return scale * spectral_norm(M / scale)
    G = M.T @ M if M.shape[1] <= M.shape[0] else M @ M.T
    n = G.shape[0]
    try:
        top = eigh(G, eigvals_only=True, subset_by_index=[n - 1, n - 1], overwrite_a=True, check_finite=False)[0]
    except np.linalg.LinAlgError:  # syevr fails ("Internal Error") on a Gram matrix equal to I up to rounding
        return float(np.linalg.svd(M, compute_uv=False)[0])
    return float(np.sqrt(max(top, 0.0)))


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
        return float(
            np.max(
                np.abs(
                    eigs(
                        M,
                        k=1,
                        which="LM",
                        tol=ARPACK_TOL,
                        maxiter=ARPACK_MAXITER,
                        return_eigenvectors=False,
                        v0=np.ones(M.shape[0]),
                    )
                )
            )
        )
    except ArpackNoConvergence:
        return float("nan")


#: :func:`norm_and_radius` takes a large matrix as symmetric when its bound on the error of the
#: spectral radius so made, ``2 n ||(M - M^T) / 2||_F``, is at most this much of the norm
SYMMETRIC_RTOL = 1e-8


def norm_and_radius(M: np.ndarray) -> tuple[float, float]:
    """``(||M||_2, rho(M))`` of a square matrix: :func:`spectral_norm` and :func:`spectral_radius`,
    or, above :data:`DENSE_MAX` when ``M`` is symmetric up to rounding (POILC's ``I - G_k L_k``
    with ``poilc.Q`` a multiple of the identity: ``Q^{-1/2} U diag(1 / (1 + s^2 p)) U^T Q^{1/2}``),
    both from the eigenvalues of its symmetric part ``S = (M + M^T) / 2`` (one LAPACK ``syevd``, a
    quarter of the time of the Arnoldi iteration and the norm at ``n = 2000``), ``max |lambda(S)|``.

    With ``E = (M - M^T) / 2``: ``| ||M|| - ||S|| | <= ||E||_2`` (Weyl), and, ``S`` being normal,
    every eigenvalue of ``M`` lies within ``||E||_2`` of one of ``S``, each connected union of those
    discs holding as many of each (Bauer-Fike and continuity), so ``|rho(M) - rho(S)| <= 2 n
    ||E||_2``.  Taken only when ``2 n ||E||_F <= SYMMETRIC_RTOL ||S||``; both errors are below that
    (about ``3e-10`` relative at ``n = 2000`` for POILC, the norm's ``1e-13``)."""
    n = M.shape[0]
    if n <= DENSE_MAX or M.shape[1] != n or not np.all(np.isfinite(M)):
        return spectral_norm(M), spectral_radius(M)
    E = 0.5 * M
    E -= 0.5 * M.T
    asymmetry = float(frobenius(E[None])[0])  # (scaled where its squares would underflow or overflow)
    del E
    S = 0.5 * M
    S += 0.5 * M.T
    try:
        lam = np.linalg.eigvalsh(S)
    except np.linalg.LinAlgError:
        return spectral_norm(M), spectral_radius(M)
    norm = float(max(abs(lam[0]), abs(lam[-1])))
    if 2 * n * asymmetry <= SYMMETRIC_RTOL * norm:
        return norm, norm
    return spectral_norm(M), spectral_radius(M)


@dataclass(frozen=True)
class SpanNorms:
    """Norms of the products ``prod_{i=j..j+h} M_i`` (later factors on the left).

    ``first[h]``: the product from ``j = 0`` (``||M_h ... M_0||``), exact for every ``h``;
    ``worst[h]``: ``s(h) = max_j ||M_{j+h} ... M_j||`` for ``h < exact`` (``argmax[h]``: the
    smallest ``j`` attaining it), and for ``h >= exact`` (spans longer than the horizon) an
    upper bound of every product of that span: the best sub-multiplicative chain of blocks of at
    most ``exact`` factors, each bounded by the exact worst of its span or, where smaller, the
    largest Frobenius norm of its span from its group of start trials on (:func:`chain_bound`;
    ``argmax[h]`` is -1 there).  ``running``: the product
    ``M_{K-1} ... M_0`` (for extending the spans by later trials, :func:`extend_spans`), or None
    for large matrices.
    """

    first: np.ndarray
    worst: np.ndarray
    argmax: np.ndarray
    exact: int | None = None
    running: np.ndarray | None = None
    #: ``groups[g, h]``: the largest Frobenius norm (an upper bound of the spectral norm) of the
    #: products of span ``h < exact`` starting at a trial ``j`` of group ``g`` (``g H <= j < (g + 1) H``,
    #: ``H`` the horizon), ``-inf`` where the group has none; :func:`chain_bound` bounds the longer
    #: spans with ``min(groups[g, h], worst[h])``, an upper bound of every product of the group
    groups: np.ndarray | None = None

    @property
    def exact_spans(self) -> int:
        """How many span lengths (from one trial up) were computed exactly."""
        return len(self.worst) if self.exact is None else self.exact

    @property
    def products(self) -> tuple[int, int]:
        """How many products were computed exactly and how many bounded."""
        K, H = len(self.worst), self.exact_spans
        exact = H * K - H * (H - 1) // 2
        return exact, K * (K + 1) // 2 - exact


def _horizon(K: int, horizon: int | None) -> int:
    """The span lengths computed exactly: all ``K`` (``horizon`` None) or the first ``horizon``."""
    return K if horizon is None else max(0, min(K, int(horizon)))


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
    out = np.zeros(len(grams), dtype=bool)
    if not len(grams):
        return out
    A = -np.asarray(grams, dtype=float)
    n = A.shape[-1]
    with np.errstate(over="ignore"):  # a bound whose square overflows certifies nothing
        t = float(np.square(np.float64(bound) * (1.0 - skip_margin(n))))
    if not (np.isfinite(t) and t > np.finfo(float).tiny / np.finfo(float).eps):  # t far from subnormal
        return out
    diagonal = np.arange(n)
    A[:, diagonal, diagonal] += t
    factor = _batched_cholesky()
    if factor is not None:  # one batched LAPACK call; a matrix that is not positive definite comes back NaN
        with np.errstate(invalid="ignore"):
            C = factor(A, signature="d->d")
        return np.all(np.isfinite(C[:, diagonal, diagonal]), axis=-1)
    from scipy.linalg import lapack

    potrf = lapack.dpotrf
    finite = np.all(np.isfinite(A), axis=(-2, -1))  # (LAPACK's dpotrf "succeeds" on NaN)
    for i in np.flatnonzero(finite):  # one LAPACK call each
        # A[i].T is A[i]'s Fortran-ordered view (no copy); its upper triangle is A[i]'s lower one
        out[i] = potrf(A[i].T, lower=0, clean=0, overwrite_a=1)[1] == 0
    return out


def _batched_cholesky():
    """numpy's batched Cholesky ufunc (``numpy.linalg._umath_linalg.cholesky_lo``, what
    ``numpy.linalg.cholesky`` calls), which leaves a matrix it cannot factor NaN instead of raising
    for the whole batch; None where this numpy has no such ufunc (then scipy's LAPACK, one matrix
    at a time).  Used, rather than scipy's, so that an analysis imports no scipy: a third of the
    time of a warm ``analyse`` of the case study went to importing it."""
    try:
        from numpy.linalg import _umath_linalg
    except ImportError:
        return None
    return getattr(_umath_linalg, "cholesky_lo", None)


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


def _nan_spans(K: int, horizon: int | None = None) -> SpanNorms:
    return SpanNorms(
        first=np.full(K, np.nan), worst=np.full(K, np.nan), argmax=np.zeros(K, dtype=int), exact=_horizon(K, horizon)
    )


def span_norms(
    M: Sequence[np.ndarray] | np.ndarray, horizon: int | None = None, single: np.ndarray | None = None
) -> SpanNorms:
    """Exact spectral norms of the first products and the worst product of every span up to the horizon.

    The products of up to ``horizon`` trials (all ``K (K+1) / 2`` when ``horizon`` is None or at
    least ``K``) are formed, one batched matrix product per span length ``h``.  The worst of each
    span is found exactly without decomposing every product: the first and the one at the
    previous span's worst ``j`` (the likely worst) are decomposed first; a product
    whose Frobenius norm, or :func:`certified_below`, proves it below the largest
    norm found (by :func:`skip_margin`) is skipped; the rest are decomposed, the
    largest Frobenius norms first, re-certifying the others whenever the largest
    norm found grows.  So ``worst[h]`` is the maximum of every product's
    decomposition and ``argmax[h]`` the smallest ``j`` attaining it, bit for bit
    as decomposing all of them.  Longer spans get :func:`chain_bound`, an upper bound; the
    first products ``M_h ... M_0`` are formed and decomposed for every ``h``.  With a
    non-finite matrix, everything is NaN.  ``single``: the norms ``||M_k||`` when already
    computed by :func:`spectral_norm` or a batched decomposition (the per-trial columns), taken
    for the span of one trial instead of computed again.
    """
    K = len(M)
    H = _horizon(K, horizon)
    S = max(K if horizon is None else int(horizon), 1)  # groups of start trials: a horizon's each (one when all exact)
    if K and not all(np.all(np.isfinite(m)) for m in M):
        return _nan_spans(K, horizon)
    if K and M[0].shape[0] > DENSE_MAX:
        return _span_norms_by_chain(M, H, S, single)
    M = np.asarray(M, dtype=float)
    first, worst, argmax = np.empty(K), np.empty(K), np.full(K, -1, dtype=int)
    groups = np.full(((K + S - 1) // S, H), -np.inf)
    P = M.copy()  # P[j] = M_{j+h} ... M_j
    keep = 1.0 - skip_margin(M.shape[-1]) if K else 1.0
    previous = 0
    for h in range(H):
        if h:
            P = np.matmul(M[h:], P[: K - h])
        n = K - h
        fro = frobenius(P)
        _group_max(groups[:, h], fro, S)
        if h == 0 and single is not None and len(single) == K:
            first[0], worst[0], argmax[0] = single[0], np.max(single), int(np.argmax(single))
            previous = int(argmax[0])
            continue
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
    running = P[0].copy() if K else None  # M_{H-1} ... M_0, then on to M_{K-1} ... M_0
    for h in range(max(H, 1), K):
        running = M[h] @ running
        first[h] = np.linalg.svd(running[None], compute_uv=False)[0, 0]
    worst[H:] = chain_bound(np.minimum(groups, worst[None, :H]), K, M.shape[-1] if K else 0)
    return SpanNorms(first=first, worst=worst, argmax=argmax, exact=H, running=running, groups=groups)


def _group_max(out: np.ndarray, values: np.ndarray, S: int) -> None:
    """``out[g] = max(out[g], max values[g S : (g + 1) S])`` for every group ``g`` that has values."""
    n = len(values)
    if n:
        starts = np.arange(0, n, S)
        np.maximum(out[: len(starts)], np.maximum.reduceat(values, starts), out=out[: len(starts)])


def chain_bound(groups: np.ndarray, K: int, n: int) -> np.ndarray:
    """Upper bounds of every product over the spans ``h = H .. K-1`` (``H + 1`` trials and more) from
    ``groups[g, a-1]``, an upper bound of every product of ``a <= H`` factors that starts in group
    ``g`` of ``H`` start trials (``n``: the matrices' size).

    A product of ``L > H`` consecutive factors splits into pieces of at most ``H`` factors, and
    ``||P_1 P_2|| <= ||P_1|| ||P_2||`` (sub-multiplicativity).  A piece of ``a`` factors starting at a
    trial of group ``g`` or later is at most ``W(g, a) = max_{g' >= g} groups[g', a-1]``, so
    ``B(g, L) = min_{a = 1..H} W(g, a) B(g + floor(a / H), L - a)`` (with ``B(g, L) = W(g, L)`` for
    ``L <= H``) bounds every product of ``L`` factors that starts in group ``g`` or later: its rest
    starts ``a`` trials later, in group ``g + floor(a / H)`` or later, and ``B`` does not grow with
    ``g``.  ``B(0, L)`` bounds every product of ``L`` factors; it keeps the decay of the late trials
    where the worst blocks of the whole campaign (one group) would not.  Computed by this
    dynamic programme in logarithms (no underflow over thousands of trials), each block's norm
    raised by :func:`skip_margin` to cover rounding.  Returns ``B(0, L)`` for ``L = H+1 .. K``."""
    groups = np.asarray(groups, dtype=float)
    if groups.ndim == 1:
        groups = groups[None]
    G, H = groups.shape
    if K <= H:
        return np.empty(0)
    if H == 0:
        return np.full(K, np.inf)
    with np.errstate(divide="ignore"):  # log 0 = -inf: no product there (-inf in groups), or an exact zero
        logs = np.log(np.maximum(groups, 0.0)) + np.log1p(skip_margin(n))
    W = np.maximum.accumulate(logs[::-1], axis=0)[::-1]  # from group g on
    log_b = np.empty((G, K + 1))  # log_b[g, L]: the bound of L factors starting in group g or later
    log_b[:, 0] = 0.0
    log_b[:, 1 : H + 1] = W
    steps = np.arange(1, H + 1)
    rest = np.minimum(np.arange(G)[:, None] + steps[None, :] // H, G - 1)
    for L in range(H + 1, K + 1):
        log_b[:, L] = np.min(W + log_b[rest, L - steps], axis=1)
    with np.errstate(over="ignore"):
        return np.exp(log_b[0, H + 1 :])


def extend_spans(spans: SpanNorms, M: Sequence[np.ndarray] | np.ndarray, start: int, horizon: int | None) -> SpanNorms:
    """The spans of ``K2`` trials from those of the first ``K`` (``spans``, with its ``running``
    product and ``groups``) and the matrices ``M[i] = M_{start + i}`` of trials ``start .. K2 - 1``,
    where ``start <= max(0, K - H + 1)`` (the last ``H - 1`` old trials and every new one): bit for
    bit what :func:`span_norms` of all ``K2`` matrices gives (``horizon`` None: every span exact,
    only from a ``spans`` of that kind).

    Only the products that end at a new trial are new: ``M_k ... M_j`` for ``k >= K`` and spans of
    at most ``H`` trials, each formed as :func:`span_norms` forms it (later factors multiplied on
    the left, one at a time), the first ``M_k ... M_0`` from the running product.  Each is
    decomposed unless the Frobenius norm or :func:`certified_below` proves it below the worst of
    its span found so far (a new product starts later than every old one: on a tie the old ``j``
    stays the smallest); its Frobenius norm joins its group's.  Longer spans get
    :func:`chain_bound` again."""
    K = len(spans.first)
    K2 = start + len(M)
    S = K2 if horizon is None else int(horizon)  # the size of a group of start trials
    H = min(K2, S)
    if (
        spans.running is None
        or spans.groups is None
        or K2 < K
        or start > max(0, K - H + 1)
        or spans.exact_spans != min(K, H)
        or (horizon is None and spans.groups.shape[0] > 1)
    ):
        raise ValueError("these spans cannot be extended by these matrices")
    if K2 == K:
        return spans
    M = np.asarray(M, dtype=float)
    if not np.all(np.isfinite(M)) or not np.all(np.isfinite(spans.first)):
        return _nan_spans(K2, horizon)
    n = M.shape[-1]
    keep = 1.0 - skip_margin(n)
    first = np.concatenate([spans.first, np.empty(K2 - K)])
    worst = list(spans.worst[: spans.exact_spans])
    argmax = list(spans.argmax[: spans.exact_spans])
    groups = np.full(((K2 + S - 1) // S, H), -np.inf)
    groups[: spans.groups.shape[0], : spans.groups.shape[1]] = spans.groups
    running = spans.running
    # the products ending at trial K - 1 of spans 1 .. H - 1 trials, formed from their first factor
    chains = np.empty((0, n, n))
    for t in range(max(start, K - H + 1), K):
        chains = (
            np.concatenate([np.matmul(M[t - start], chains), M[t - start][None]])
            if len(chains)
            else M[t - start][None].copy()
        )
    for k in range(K, K2):
        Mk = M[k - start]
        running = Mk.copy() if k == 0 else Mk @ running
        first[k] = np.linalg.svd(running[None], compute_uv=False)[0, 0]
        # chains[i]: the product of spans i + 1 .. trials ending at k - 1, oldest start first
        new = np.concatenate([np.matmul(Mk, chains), Mk[None]]) if len(chains) else Mk[None].copy()
        new = new[-H:]  # spans of at most H trials: new[-1 - h] = M_k ... M_{k-h}
        fro = frobenius(new)
        for h in range(len(new)):
            P, j = new[-1 - h], k - h
            groups[j // S, h] = max(groups[j // S, h], fro[-1 - h])
            if h == len(worst):  # a span as long as every trial so far (within the horizon): j = 0
                worst.append(float(np.linalg.svd(P[None], compute_uv=False)[0, 0]))
                argmax.append(0)
                continue
            best = worst[h]
            if fro[-1 - h] < best * keep:
                continue
            if best > 0 and certified_below(_gram((P / best)[None]), 1.0)[0]:
                continue
            value = float(np.linalg.svd(P[None], compute_uv=False)[0, 0])
            if value > best:
                worst[h], argmax[h] = value, j
        chains = new[-(H - 1) :] if H > 1 else np.empty((0, n, n))
    exact = np.array(worst, dtype=float)
    worst_all = np.concatenate([exact, chain_bound(np.minimum(groups, exact[None]), K2, n)])
    argmax_all = np.concatenate([np.array(argmax, dtype=int), np.full(K2 - len(worst), -1, dtype=int)])
    return SpanNorms(first=first, worst=worst_all, argmax=argmax_all, exact=len(worst), running=running, groups=groups)


def _best(values: np.ndarray, js, best: float, best_j: int) -> tuple[float, int]:
    """The larger of ``best`` and ``values``; on a tie the smallest ``j`` (as ``np.argmax`` over all)."""
    for value, j in zip(values, js, strict=True):
        if value > best or (value == best and j < best_j):
            best, best_j = float(value), int(j)
    return best, best_j


def _span_norms_by_chain(M, H: int, S: int, single: np.ndarray | None = None) -> SpanNorms:
    """:func:`span_norms` for large matrices: each chain ``j`` formed in turn (the latest first), one
    product in memory; a product that the Frobenius norm or :func:`certified_below` proves below the
    worst of its span found so far has no norm computed (the first products, ``j = 0``, always).
    Chains beyond the horizon ``H`` only from ``j = 0``; ``single``: the norms of the matrices
    themselves, when known."""
    K = len(M)
    keep = 1.0 - skip_margin(M[0].shape[-1])
    first, worst, argmax = np.empty(K), np.full(K, -np.inf), np.full(K, -1, dtype=int)
    groups = np.full(((K + S - 1) // S, H), -np.inf)
    known = single is not None and len(single) == K
    for j in reversed(range(K)):  # the latest start first: where a campaign's products grow, the worst
        P = None  # of a span is found first and the earlier products are proved below it
        for h in range(K - j if j == 0 else min(K - j, H)):
            P = M[j] if P is None else M[j + h] @ P
            if h >= H:  # j = 0 beyond the horizon: the first products only
                first[h] = spectral_norm(P)
                continue
            fro = float(frobenius(P))
            groups[j // S, h] = max(groups[j // S, h], fro)
            if h == 0 and known:
                assert single is not None  # known: single holds a norm per matrix
                value = float(single[j])
            elif j and worst[h] > 0 and (fro < worst[h] * keep or certified_below([_gram(P / worst[h])], 1.0)[0]):
                continue
            else:
                value = spectral_norm(P)
            if j == 0:
                first[h] = value
            if value >= worst[h]:  # on a tie the smaller j (as the dense path's smallest j)
                worst[h], argmax[h] = value, j
    worst[H:] = chain_bound(np.minimum(groups, worst[None, :H]), K, M[0].shape[-1])
    return SpanNorms(first=first, worst=worst, argmax=argmax, exact=H, running=None, groups=groups)
