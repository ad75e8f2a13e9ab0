"""Bound checks of the paper's convergence analysis (section 4), from the log alone.

Every design whose update is ``u_{k+1} = u_k + L_k e_k`` (all four: its module's
``lifted`` hook gives ``L_k`` and, where it has one, the lifted model ``G_k``) is
checked against the plant's lifted Jacobian ``J_k = d y_k / d u_k`` along trial
``k``, logged by the simulate stage.  ``J_k`` plays the paper's ``G~_k = G_k +
Delta G_k`` and ``d~_k = y_k - J_k u_k`` its ``d~_k``, so that ``y_k = G~_k u_k +
d~_k`` holds exactly on every logged trial.

Per trial (columns of ``metrics.parquet``, spectral norms throughout):

============================  =====================================================
``contraction_model``         ``||I - G_k L_k||``: the contraction the design's own
                              model promises
``contraction_model_rho``     spectral radius of ``I - G_k L_k``
``contraction_plant``         ``||I - J_k L_k||`` (Remark 2's per-trial condition)
``contraction_plant_input``   ``||I - L_k J_k||`` (Remark 1's per-trial condition)
``model_error_jacobian``      ``||J_k - G_k||``
``product_42``                ``||prod_{i=0..k} (I - L_i J_i)||`` (condition 42, j = 0)
``product_50``                ``||prod_{i=0..k} (I - J_i L_i)||`` (condition 50, j = 0)
``norm_G`` ``norm_d``         ``||G_k||``, ``||d_k||`` (Assumption 1)
``norm_L`` ``norm_J``         ``||L_k||``, ``||J_k||`` (``||G~_k||``)
``norm_d_tilde``              ``||y_k - J_k u_k||``
``norm_u`` ``norm_y``         ``||u_k||``, ``||y_k||``, ``||e_k||`` (Euclidean, lifted)
``norm_e``
============================  =====================================================

Per design (``bounds.parquet``, :func:`checks`): the bounds ``beta_*`` of
Assumption 1 (maxima over the logged trials), ``(C, lambda)`` fitted to all the
products ``||prod_{i=j..k}||`` for ``0 <= j <= k < K`` of conditions (42) and (50)
(:func:`fit_envelope`), ``beta_u``, ``beta_y``, ``beta_e`` and the limit of eq. 52
evaluated with them, each beside what was observed, with a verdict.

A finite log can neither prove nor refute a statement about all ``k``: a verdict
says whether the logged trials are consistent with the hypothesis.  The fitted
``lambda`` is ``exp`` of the least-squares slope of ``log s(h)`` against ``h``,
where ``s(h) = max_j ||prod_{i=j..j+h}||`` is the worst product over a span of
``h + 1`` trials; ``C = max_h s(h) / lambda^h`` then makes ``C lambda^h`` an upper
envelope of every logged product.  The condition is reported to hold when
``lambda < 1``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

#: per-trial columns this module adds to ``metrics.parquet``
TRIAL_COLUMNS = (
    "contraction_model", "contraction_model_rho", "contraction_plant", "contraction_plant_input",
    "model_error_jacobian", "product_42", "product_50", "norm_G", "norm_d", "norm_L", "norm_J",
    "norm_d_tilde", "norm_u", "norm_y", "norm_e",
)
#: the smallest norm used in a logarithm (a product that is exactly zero)
TINY = 1e-300


#: above this matrix size the products of the span norms are formed one chain at a time
#: (memory ``O(n^2)`` instead of ``O(K n^2)``), and the spectral radius is found by
#: Arnoldi iteration (ARPACK), capped at ``ARPACK_MAXITER`` restarts (NaN if it does
#: not converge).  Norms are always exact: the largest singular value of a dense
#: decomposition (Lanczos converges too slowly on the clustered spectra here).
DENSE_MAX = 400
ARPACK_TOL = 1e-12
ARPACK_MAXITER = 300


def spectral_norm(M: np.ndarray) -> float:
    """``||M||_2``, the largest singular value."""
    if min(M.shape) == 0:
        return 0.0
    return float(np.linalg.svd(M, compute_uv=False)[0])


def spectral_radius(M: np.ndarray) -> float:
    """Largest eigenvalue modulus (NaN when, for a large matrix, the Arnoldi iteration does not converge)."""
    if min(M.shape) == 0:
        return 0.0
    if M.shape[0] <= DENSE_MAX:
        return float(np.max(np.abs(np.linalg.eigvals(M))))
    from scipy.sparse.linalg import ArpackNoConvergence, eigs

    try:
        return float(np.max(np.abs(eigs(M, k=1, which="LM", tol=ARPACK_TOL, maxiter=ARPACK_MAXITER,
                                        return_eigenvectors=False, v0=np.ones(M.shape[0])))))
    except ArpackNoConvergence:
        return float("nan")


def identity_minus(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``I - A B``."""
    M = -(A @ B)
    M[np.diag_indices_from(M)] += 1.0
    return M


@dataclass(frozen=True)
class Lifted:
    """The lifted quantities of one trial: ``G_k`` (None without a model), ``L_k``, ``J_k``, ``d_k``."""

    G: np.ndarray | None
    L: np.ndarray
    J: np.ndarray
    d: np.ndarray | None
    u: np.ndarray
    y: np.ndarray
    e: np.ndarray


def _norms(stack: list[np.ndarray]) -> np.ndarray:
    """Spectral norms of equally shaped matrices: one batched decomposition when they are small."""
    if stack and max(stack[0].shape) <= DENSE_MAX:
        return np.linalg.svd(np.asarray(stack), compute_uv=False)[:, 0] if min(stack[0].shape) else np.zeros(len(stack))
    return np.array([spectral_norm(M) for M in stack])


def per_trial(trials: Sequence[Lifted], M42: Sequence[np.ndarray] | None = None,
              M50: Sequence[np.ndarray] | None = None) -> dict[str, np.ndarray]:
    """The per-trial columns (:data:`TRIAL_COLUMNS`) but the products, one float per trial (NaN where
    undefined); ``M42``, ``M50``: the matrices ``I - L_k J_k``, ``I - J_k L_k`` when already formed.
    Each quantity of every trial in one batched call for small matrices."""
    K = len(trials)
    out = {name: np.full(K, np.nan) for name in TRIAL_COLUMNS}
    if not K:
        return out
    if M42 is None or M50 is None:
        M42, M50 = contraction_matrices(trials)
    with_model = [k for k, t in enumerate(trials) if t.G is not None]
    if with_model:
        M = [identity_minus(trials[k].G, trials[k].L) for k in with_model]
        out["contraction_model"][with_model] = _norms(M)
        out["contraction_model_rho"][with_model] = _radii(M)
        out["model_error_jacobian"][with_model] = _norms([trials[k].J - trials[k].G for k in with_model])
        out["norm_G"][with_model] = _norms([trials[k].G for k in with_model])
    for k, t in enumerate(trials):
        if t.d is not None:
            out["norm_d"][k] = float(np.linalg.norm(t.d))
    out["contraction_plant"][:] = _norms(M50)
    out["contraction_plant_input"][:] = _norms(M42)
    out["norm_L"][:] = _norms([t.L for t in trials])
    out["norm_J"][:] = _norms([t.J for t in trials])
    out["norm_d_tilde"][:] = [float(np.linalg.norm(t.y - t.J @ t.u)) for t in trials]
    out["norm_u"][:] = [float(np.linalg.norm(t.u)) for t in trials]
    out["norm_y"][:] = [float(np.linalg.norm(t.y)) for t in trials]
    out["norm_e"][:] = [float(np.linalg.norm(t.e)) for t in trials]
    return out


def _radii(stack: list[np.ndarray]) -> np.ndarray:
    """Spectral radii of equally shaped square matrices: one batched call when they are small."""
    if stack[0].shape[0] <= DENSE_MAX:
        return np.max(np.abs(np.linalg.eigvals(np.asarray(stack))), axis=1)
    return np.array([spectral_radius(M) for M in stack])


def contraction_matrices(trials: Sequence[Lifted]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """``I - L_k J_k`` (condition 42) and ``I - J_k L_k`` (condition 50) of every trial; the same
    list twice when ``L_k J_k = J_k L_k`` on every trial (P-type's ``L = alpha I``)."""
    M42 = [identity_minus(t.L, t.J) for t in trials]
    same = all(t.L.shape[0] == t.L.shape[1] and _is_scaled_identity(t.L) for t in trials)
    return M42, (M42 if same else [identity_minus(t.J, t.L) for t in trials])


def products(trials: Sequence[Lifted], M42=None, M50=None) -> dict[str, "SpanNorms"]:
    """The span norms of conditions (42), ``I - L_i J_i``, and (50), ``I - J_i L_i``."""
    if M42 is None or M50 is None:
        M42, M50 = contraction_matrices(trials)
    spans = {"42": span_norms(M42)}
    spans["50"] = spans["42"] if M50 is M42 else span_norms(M50)
    return spans


def _is_scaled_identity(L: np.ndarray) -> bool:
    return not np.any(L - L[0, 0] * np.eye(L.shape[0]))


def design_bounds(design: str, trials: Sequence[Lifted], r: np.ndarray, x0: np.ndarray) -> tuple[dict[str, np.ndarray], list[dict]]:
    """The per-trial columns (with ``product_42``/``product_50``) and the check rows of one design."""
    if not trials:
        return per_trial(trials), []
    M42, M50 = contraction_matrices(trials)
    cols = per_trial(trials, M42, M50)
    spans = products(trials, M42, M50)
    cols["product_42"], cols["product_50"] = spans["42"].first, spans["50"].first
    return cols, checks(design, trials, cols, spans, r, x0)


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


@dataclass(frozen=True)
class Envelope:
    """``s(h) <= C lambda^h`` for every span ``h`` (see the module docstring)."""

    C: float
    lam: float


def fit_envelope(worst: np.ndarray) -> Envelope:
    """``lambda`` from the least-squares slope of ``log s(h)``, ``C`` the tightest constant for it."""
    s = np.maximum(np.asarray(worst, dtype=float), TINY)
    h = np.arange(len(s))
    if len(s) < 2:
        return Envelope(C=float(s[0]) if len(s) else float("nan"), lam=float("nan"))
    slope = np.polyfit(h, np.log(s), 1)[0]
    lam = float(np.exp(slope))
    C = float(np.max(s * np.exp(-slope * h)))
    return Envelope(C=C, lam=lam)


def _sup_u(C1: float, lam1: float, beta_u0: float, X: float, K: int) -> float:
    """``max_k C1 lam1^k beta_u0 + ((1 - lam1^k) / (1 - lam1) C1 + 1) X`` (eq. 47), over ``k <= K`` and the limit."""
    k = np.arange(K + 1)
    values = C1 * lam1**k * beta_u0 + ((1 - lam1**k) / (1 - lam1) * C1 + 1) * X
    return float(max(values.max(), (C1 / (1 - lam1) + 1) * X))


def _sup_e(C2: float, lam2: float, beta_e0: float, Y: float, K: int) -> float:
    """``max_k C2 lam2^k beta_e0 + Y ((1 - lam2^k) / (1 - lam2) C2 + 1)`` (eq. 57)."""
    k = np.arange(K + 1)
    values = C2 * lam2**k * beta_e0 + Y * ((1 - lam2**k) / (1 - lam2) * C2 + 1)
    return float(max(values.max(), Y * (C2 / (1 - lam2) + 1)))


def checks(design: str, trials: Sequence[Lifted], cols: dict[str, np.ndarray], spans: dict[str, SpanNorms],
           r: np.ndarray, x0: np.ndarray) -> list[dict]:
    """One row per hypothesis and bound of Theorems 4.1 and 4.2 for one design.

    Row keys: ``design``, ``check``, ``observed``, ``limit``, ``holds``, ``margin``
    (``limit - observed`` for an upper bound; positive when it holds; ``holds`` is
    None when undetermined, e.g. a decay rate from one trial), ``C`` (the
    fitted constant of rows ``(42) fitted`` / ``(50) fitted``, else None), ``note``.
    """
    K = len(trials)
    rows: list[dict] = []

    def row(check, observed, limit, holds=None, C=None, note=""):
        observed, limit = float(observed), float(limit)
        if holds is None:
            holds = bool(np.isfinite(observed) and observed <= limit)
        elif holds == "undetermined":
            holds = None
        margin = limit - observed if np.isfinite(limit) else (float("inf") if np.isfinite(observed) else float("nan"))
        rows.append({"design": design, "check": check, "observed": observed, "limit": limit,
                     "holds": None if holds is None else bool(holds), "margin": float(margin),
                     "C": None if C is None else float(C), "note": note})

    if not K:
        return rows
    nanmax = lambda a: float(np.nanmax(a)) if np.any(np.isfinite(a)) else float("nan")  # noqa: E731
    beta = {
        "beta_G": nanmax(cols["norm_G"]), "beta_d": nanmax(cols["norm_d"]), "beta_L": nanmax(cols["norm_L"]),
        "beta_r": float(np.linalg.norm(r)), "beta_u0": float(np.linalg.norm(trials[0].u)), "beta_x0": float(np.linalg.norm(x0)),
        "beta_G~": nanmax(cols["norm_J"]), "beta_d~": nanmax(cols["norm_d_tilde"]),
    }
    what = {"beta_G": "max ||G_k||", "beta_d": "max ||d_k||", "beta_L": "max ||L_k||", "beta_r": "||r||",
            "beta_u0": "||u_0||", "beta_x0": "||x_0||", "beta_G~": "max ||J_k|| (G~_k)", "beta_d~": "max ||y_k - J_k u_k|| (d~_k)"}
    for name, value in beta.items():
        if np.isnan(value):
            continue  # a design without a model has no beta_G, beta_d
        row(f"Assumption 1: {name} = {what[name]}", value, float("inf"), holds=bool(np.isfinite(value)), note="finite over the logged trials")

    def per_trial_row(check, column, note):
        values = cols[column]
        if not np.any(np.isfinite(values)):
            return
        worst = nanmax(values)
        failing = int(np.sum(~(values < 1)))
        row(check, worst, 1.0, holds=worst < 1, note=f"{note}; fails on {failing} of {K} trials" if failing else note)

    per_trial_row("model: ||I - G_k L_k|| < 1", "contraction_model", "the contraction the design's own model promises")
    per_trial_row("Remark 1: ||I - L_k J_k|| < 1", "contraction_plant_input", "per-trial form of (42)")
    per_trial_row("Remark 2: ||I - J_k L_k|| < 1", "contraction_plant", "per-trial form of (50)")

    fits = {}
    for label, s in spans.items():
        env = fit_envelope(s.worst)
        fits[label] = env
        ok = bool(np.isfinite(env.lam) and env.lam < 1) if K >= 2 else "undetermined"
        row(f"({label}) fitted: ||prod_(i=j..k) (I - {'L_i J_i' if label == '42' else 'J_i L_i'})|| <= C lambda^(k-j)",
            env.lam, 1.0, holds=ok, C=env.C,
            note=(f"lambda from {K} span lengths over {K * (K + 1) // 2} products; worst single span s(0) = {s.worst[0]:.4g}"
                  if K >= 2 else "undetermined: a decay rate needs at least 2 trials"))

    X = beta["beta_L"] * (beta["beta_r"] + beta["beta_d~"])
    observed_u = nanmax(cols["norm_u"])
    observed_y = nanmax(cols["norm_y"])
    observed_e = nanmax(cols["norm_e"])
    e42, e50 = fits["42"], fits["50"]
    if e42.lam < 1:
        beta_u = _sup_u(e42.C, e42.lam, beta["beta_u0"], X, K)
        row("Theorem 4.1: sup ||u_k|| <= beta_u", observed_u, beta_u, note="beta_u from eq. 47 with (C1, lambda1) of (42)")
        beta_y = beta["beta_G~"] * beta_u + beta["beta_d~"]
        row("Theorem 4.1: sup ||y_k|| <= beta_y", observed_y, beta_y, note="beta_y = beta_G~ beta_u + beta_d~ (eq. 48)")
        if e50.lam < 1:
            Y = 2 * beta["beta_G~"] * beta_u + 2 * beta["beta_d~"]
            beta_e0 = beta["beta_r"] + beta["beta_G~"] * beta_u + beta["beta_d~"]
            beta_e = _sup_e(e50.C, e50.lam, beta_e0, Y, K)
            row("Theorem 4.2: sup ||e_k|| <= beta_e", observed_e, beta_e, note="beta_e from eq. 57 with (C2, lambda2) of (50)")
            limit = Y * (e50.C / (1 - e50.lam) + 1)
            row("Theorem 4.2: lim ||e_k|| <= eq. 52", float(cols["norm_e"][-1]), limit,
                note=f"observed: ||e_k|| of the last logged trial {K - 1}")
    return rows


def report(rows: Sequence[dict]) -> str:
    """The bound-check rows as readable text, grouped by design."""
    lines: list[str] = []
    current = None
    for r in rows:
        if r["design"] != current:
            current = r["design"]
            lines += [""] if lines else []
            lines.append(f"== {current} ==")
        verdict = "n/a" if r["holds"] is None else "holds" if r["holds"] else "FAILS"
        limit = "" if not np.isfinite(r["limit"]) else f" vs {r['limit']:.4g}"
        margin = "" if not np.isfinite(r["margin"]) else f" (margin {r['margin']:+.3g})"
        C = "" if r["C"] is None else f", C = {r['C']:.4g}"
        lines.append(f"  {verdict:<6} {r['check']}: {r['observed']:.4g}{limit}{margin}{C}")
        if r["note"]:
            lines.append(f"         {r['note']}")
    return "\n".join(lines)
