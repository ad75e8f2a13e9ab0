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

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from pipeline.analysis.spans import DENSE_MAX, SpanNorms, norm_and_radius, span_norms, spectral_norm, spectral_radius

#: per-trial columns this module adds to ``metrics.parquet``
TRIAL_COLUMNS = (
    "contraction_model",
    "contraction_model_rho",
    "contraction_plant",
    "contraction_plant_input",
    "model_error_jacobian",
    "product_42",
    "product_50",
    "norm_G",
    "norm_d",
    "norm_L",
    "norm_J",
    "norm_d_tilde",
    "norm_u",
    "norm_y",
    "norm_e",
)
#: the smallest norm used in a logarithm (a product that is exactly zero)
TINY = 1e-300


def identity_minus(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``I - A B``."""
    M = -(A @ B)
    M[np.diag_indices_from(M)] += 1.0
    return M


@dataclass(frozen=True)
class TrialMatrices:
    """The lifted quantities of one trial: ``G_k`` (None without a model), ``L_k``, ``J_k``, ``d_k``;
    ``known``: per-trial columns already computed from a decomposition of the design's
    (:data:`KNOWN_COLUMNS`; taken for matrices above ``DENSE_MAX`` only, so that the case study's
    values never depend on how its gains were logged)."""

    G: np.ndarray | None
    L: np.ndarray
    J: np.ndarray | None  # None for a measured trial: the plant's Jacobian is not known
    d: np.ndarray | None
    u: np.ndarray
    y: np.ndarray
    e: np.ndarray
    known: dict = field(default_factory=dict)


def _model(t: TrialMatrices) -> np.ndarray:
    """``G_k`` of a trial that has a model (the callers pick those trials)."""
    assert t.G is not None, "a trial without a model has no G_k"
    return t.G


def _jacobian(t: TrialMatrices) -> np.ndarray:
    """``J_k`` of a simulated trial (the plant's columns are computed only when every trial has it)."""
    assert t.J is not None, "a measured trial has no plant Jacobian J_k"
    return t.J


#: the per-trial columns a design may give from its own decomposition (:attr:`TrialMatrices.known`)
KNOWN_COLUMNS = ("norm_G", "norm_L")


def _norms_into(
    out: dict[str, np.ndarray], trials: Sequence[TrialMatrices], ks: Sequence[int], column: str, matrix
) -> None:
    """``out[column][k] = ||matrix(trials[k])||`` for the trials ``ks``: the value a decomposition of
    the design's already gave (:attr:`TrialMatrices.known`, large matrices only), else computed."""
    todo = list(ks)
    if todo and max(trials[todo[0]].L.shape) > DENSE_MAX:
        known = [k for k in todo if column in trials[k].known]
        for k in known:
            out[column][k] = trials[k].known[column]
        todo = [k for k in todo if column not in trials[k].known]
    if todo:
        out[column][todo] = _norms([matrix(trials[k]) for k in todo])


def _finite_only(fn):
    """``fn`` on the finite matrices of ``stack`` only, NaN for the others (a plant's non-finite
    Jacobian: LAPACK would not converge on it, and its norm is undetermined)."""

    def wrapper(stack: list[np.ndarray]) -> np.ndarray:
        finite = [bool(np.all(np.isfinite(M))) for M in stack]
        if all(finite):
            return fn(stack)
        out = np.full(len(stack), np.nan)
        keep = [i for i, ok in enumerate(finite) if ok]
        if keep:
            out[keep] = fn([stack[i] for i in keep])
        return out

    wrapper.__doc__ = fn.__doc__
    return wrapper


@_finite_only
def _norms(stack: list[np.ndarray]) -> np.ndarray:
    """Spectral norms of equally shaped matrices: one batched decomposition when they are small."""
    if stack and max(stack[0].shape) <= DENSE_MAX:
        return np.linalg.svd(np.asarray(stack), compute_uv=False)[:, 0] if min(stack[0].shape) else np.zeros(len(stack))
    return np.array([spectral_norm(M) for M in stack])


def per_trial(
    trials: Sequence[TrialMatrices], M42: Sequence[np.ndarray] | None = None, M50: Sequence[np.ndarray] | None = None
) -> dict[str, np.ndarray]:
    """The per-trial columns (:data:`TRIAL_COLUMNS`) but the products, one float per trial (NaN where
    undefined); ``M42``, ``M50``: the matrices ``I - L_k J_k``, ``I - J_k L_k`` when already formed.
    Each quantity of every trial in one batched call for small matrices: those of
    :func:`per_trial_without_plant`, and :data:`PLANT_COLUMNS` but the products."""
    out = per_trial_without_plant(trials)
    if not trials:
        return out
    if M42 is None or M50 is None:
        M42, M50 = contraction_matrices(trials)
    with_model = [k for k, t in enumerate(trials) if t.G is not None]
    if with_model:
        out["model_error_jacobian"][with_model] = _norms([_jacobian(trials[k]) - _model(trials[k]) for k in with_model])
    out["contraction_plant_input"][:] = _norms(M42)
    out["contraction_plant"][:] = out["contraction_plant_input"] if M50 is M42 else _norms(M50)
    out["norm_J"][:] = _norms([t.J for t in trials])
    with np.errstate(all="ignore"):  # NaN for a non-finite J_k
        out["norm_d_tilde"][:] = [float(np.linalg.norm(t.y - t.J @ t.u)) for t in trials]
    return out


def _model_contraction(out: dict[str, np.ndarray], trials: Sequence[TrialMatrices], with_model: list[int]) -> None:
    """``contraction_model`` and ``contraction_model_rho``, ``||I - G_k L_k||`` and its spectral radius:
    batched for small matrices, one matrix at a time (:func:`norm_and_radius`) for large ones."""
    first = trials[with_model[0]]
    if _model(first).shape[0] <= DENSE_MAX:
        stack = [identity_minus(_model(trials[k]), trials[k].L) for k in with_model]
        out["contraction_model"][with_model] = _norms(stack)
        out["contraction_model_rho"][with_model] = _radii(stack)
        return
    for k in with_model:
        M = identity_minus(_model(trials[k]), trials[k].L)
        out["contraction_model"][k], out["contraction_model_rho"][k] = (
            norm_and_radius(M) if np.all(np.isfinite(M)) else (np.nan, np.nan)
        )


#: the per-trial columns that need the plant's Jacobian ``J_k`` (null for measured trials)
PLANT_COLUMNS = (
    "contraction_plant",
    "contraction_plant_input",
    "model_error_jacobian",
    "product_42",
    "product_50",
    "norm_J",
    "norm_d_tilde",
)
#: the note of every check that needs ``J_k`` on measured trials
NOT_AVAILABLE = "not available: measured trials (plant.name: external) have no plant Jacobian J_k"


def per_trial_without_plant(trials: Sequence[TrialMatrices]) -> dict[str, np.ndarray]:
    """The per-trial columns of measured trials: those of the design's own ``G_k``, ``L_k``, ``d_k`` and
    of ``u_k``, ``y_k``, ``e_k``; NaN (null) for :data:`PLANT_COLUMNS`."""
    K = len(trials)
    out = {name: np.full(K, np.nan) for name in TRIAL_COLUMNS}
    with_model = [k for k, t in enumerate(trials) if t.G is not None]
    if with_model:
        _model_contraction(out, trials, with_model)
        _norms_into(out, trials, with_model, "norm_G", lambda t: t.G)
    for k, t in enumerate(trials):
        if t.d is not None:
            out["norm_d"][k] = float(np.linalg.norm(t.d))
    _norms_into(out, trials, range(K), "norm_L", lambda t: t.L)
    out["norm_u"][:] = [float(np.linalg.norm(t.u)) for t in trials]
    out["norm_y"][:] = [float(np.linalg.norm(t.y)) for t in trials]
    out["norm_e"][:] = [float(np.linalg.norm(t.e)) for t in trials]
    return out


def checks_without_plant(
    design: str, K: int, u0: np.ndarray, cols: dict[str, np.ndarray], r: np.ndarray, x0: np.ndarray
) -> list[dict]:
    """The check rows of measured trials: Assumption 1's bounds of the design's own quantities and the
    model's contraction, as :func:`checks` gives them; every row that needs ``J_k`` (``beta_G~``,
    ``beta_d~``, Remarks 1 and 2, the fitted products (42) and (50), the bounds of Theorems 4.1 and
    4.2) present, with ``holds`` null, ``observed`` NaN and the note :data:`NOT_AVAILABLE`."""
    rows = [
        row
        for row in checks(design, K, u0, cols, {}, r, x0)
        if not row["check"].startswith(("Assumption 1: beta_G~", "Assumption 1: beta_d~"))
    ]
    nan = float("nan")
    for check in (
        "Assumption 1: beta_G~ = max ||J_k|| (G~_k)",
        "Assumption 1: beta_d~ = max ||y_k - J_k u_k|| (d~_k)",
        "Remark 1: ||I - L_k J_k|| < 1",
        "Remark 2: ||I - J_k L_k|| < 1",
        "(42) fitted: ||prod_(i=j..k) (I - L_i J_i)|| <= C lambda^(k-j)",
        "(50) fitted: ||prod_(i=j..k) (I - J_i L_i)|| <= C lambda^(k-j)",
        "Theorem 4.1: sup ||u_k|| <= beta_u",
        "Theorem 4.1: sup ||y_k|| <= beta_y",
        "Theorem 4.2: sup ||e_k|| <= beta_e",
        "Theorem 4.2: lim ||e_k|| <= eq. 52",
    ):
        rows.append(
            {
                "design": design,
                "check": check,
                "observed": nan,
                "limit": nan,
                "holds": None,
                "margin": nan,
                "C": None,
                "note": NOT_AVAILABLE,
            }
        )
    return rows


@_finite_only
def _radii(stack: list[np.ndarray]) -> np.ndarray:
    """Spectral radii of equally shaped square matrices: one batched call when they are small."""
    if stack[0].shape[0] <= DENSE_MAX:
        return np.max(np.abs(np.linalg.eigvals(np.asarray(stack))), axis=1)
    return np.array([spectral_radius(M) for M in stack])


def contraction_matrices(trials: Sequence[TrialMatrices]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """``I - L_k J_k`` (condition 42) and ``I - J_k L_k`` (condition 50) of every trial; the same
    list twice when ``L_k J_k = J_k L_k`` on every trial (P-type's ``L = alpha I``)."""
    M42 = [identity_minus(t.L, _jacobian(t)) for t in trials]
    same = all(t.L.shape[0] == t.L.shape[1] and _is_scaled_identity(t.L) for t in trials)
    return M42, (M42 if same else [identity_minus(_jacobian(t), t.L) for t in trials])


def products(
    trials: Sequence[TrialMatrices],
    M42=None,
    M50=None,
    horizon: int | None = None,
    cols: dict[str, np.ndarray] | None = None,
) -> dict[str, SpanNorms]:
    """The span norms of conditions (42), ``I - L_i J_i``, and (50), ``I - J_i L_i``: exact up to
    ``horizon`` trials, bounded above beyond (:func:`pipeline.analysis.spans.span_norms`); ``cols``:
    the per-trial columns (:func:`per_trial`) of the same matrices, whose ``||I - L_k J_k||`` and
    ``||I - J_k L_k||`` are the spans of one trial."""
    if M42 is None or M50 is None:
        M42, M50 = contraction_matrices(trials)
    cols = cols or {}
    spans = {"42": span_norms(M42, horizon, cols.get("contraction_plant_input"))}
    spans["50"] = spans["42"] if M50 is M42 else span_norms(M50, horizon, cols.get("contraction_plant"))
    return spans


def _is_scaled_identity(L: np.ndarray) -> bool:
    return not np.any(L - L[0, 0] * np.eye(L.shape[0]))


def design_bounds(
    design: str, trials: Sequence[TrialMatrices], r: np.ndarray, x0: np.ndarray, horizon: int | None = None
) -> tuple[dict[str, np.ndarray], list[dict]]:
    """The per-trial columns (with ``product_42``/``product_50``) and the check rows of one design.

    Measured trials (a campaign's, ``J`` None: the plant's Jacobian is not known) give the columns
    and rows that need only the design's own matrices, and the others as not available
    (:func:`checks_without_plant`)."""
    if not trials:
        return per_trial(trials), []
    if any(t.J is None for t in trials):
        cols = per_trial_without_plant(trials)
        return cols, checks_without_plant(design, len(trials), trials[0].u, cols, r, x0)
    M42, M50 = contraction_matrices(trials)
    cols = per_trial(trials, M42, M50)
    spans = products(trials, M42, M50, horizon, cols)
    cols["product_42"], cols["product_50"] = spans["42"].first, spans["50"].first
    return cols, checks(design, len(trials), trials[0].u, cols, spans, r, x0)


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
    log_s = np.log(s)
    slope = np.polyfit(h, log_s, 1)[0]
    lam = float(np.exp(slope))
    # C = max_h s(h) / lambda^h, taken in logarithms: s(h) and lambda^h may each be far outside the
    # floats (a product that decays to zero over a long campaign) while their ratio is not
    with np.errstate(over="ignore"):
        C = float(np.exp(np.max(log_s - slope * h)))
    return Envelope(C=C, lam=lam)


def span_note(s: SpanNorms) -> str:
    """The note of a fitted row: how many span lengths and products, which computed exactly and which
    bounded (spans longer than the horizon, ``analysis.horizon``), and the worst single span."""
    K = len(s.worst)
    H = s.exact_spans
    exact, bounded = s.products
    tail = f"worst single span s(0) = {s.worst[0]:.4g}"
    if H >= K:
        return f"lambda from {K} span lengths over {exact} products; {tail}"
    return (
        f"lambda from {K} span lengths: spans of 1 to {H} trials computed exactly ({exact} products), spans of "
        f"{H + 1} to {K} trials ({bounded} products) bounded above by a sub-multiplicative chain of the exact "
        f"worst blocks (analysis.horizon = {H}; an upper bound, so C lambda^(k-j) still bounds every product); {tail}"
    )


def _sup_u(C1: float, lam1: float, beta_u0: float, X: float, K: int) -> float:
    """``max_k C1 lam1^k beta_u0 + ((1 - lam1^k) / (1 - lam1) C1 + 1) X`` (eq. 47), over ``k <= K`` and the limit."""
    k = np.arange(K + 1)
    with np.errstate(under="ignore", over="ignore", invalid="ignore"):  # inf where a bound is infinite
        values = C1 * lam1**k * beta_u0 + ((1 - lam1**k) / (1 - lam1) * C1 + 1) * X
    return float(max(np.nanmax(values), (C1 / (1 - lam1) + 1) * X))


def _sup_e(C2: float, lam2: float, beta_e0: float, Y: float, K: int) -> float:
    """``max_k C2 lam2^k beta_e0 + Y ((1 - lam2^k) / (1 - lam2) C2 + 1)`` (eq. 57)."""
    k = np.arange(K + 1)
    with np.errstate(under="ignore", over="ignore", invalid="ignore"):
        values = C2 * lam2**k * beta_e0 + Y * ((1 - lam2**k) / (1 - lam2) * C2 + 1)
    return float(max(np.nanmax(values), Y * (C2 / (1 - lam2) + 1)))


def checks(
    design: str,
    K: int,
    u0: np.ndarray,
    cols: dict[str, np.ndarray],
    spans: dict[str, SpanNorms],
    r: np.ndarray,
    x0: np.ndarray,
) -> list[dict]:
    """One row per hypothesis and bound of Theorems 4.1 and 4.2 for one design of ``K`` trials
    (``u0``: the lifted input of trial 0).

    Row keys: ``design``, ``check``, ``observed``, ``limit``, ``holds``, ``margin``
    (``limit - observed`` for an upper bound; positive when it holds; ``holds`` is
    None when undetermined, e.g. a decay rate from one trial), ``C`` (the
    fitted constant of rows ``(42) fitted`` / ``(50) fitted``, else None), ``note``.
    """
    rows: list[dict] = []

    def row(check, observed, limit, holds=None, C=None, note=""):
        observed, limit = float(observed), float(limit)
        if holds is None:
            holds = bool(np.isfinite(observed) and observed <= limit)
        elif holds == "undetermined":
            holds = None
        margin = limit - observed if np.isfinite(limit) else (float("inf") if np.isfinite(observed) else float("nan"))
        rows.append(
            {
                "design": design,
                "check": check,
                "observed": observed,
                "limit": limit,
                "holds": None if holds is None else bool(holds),
                "margin": float(margin),
                "C": None if C is None else float(C),
                "note": note,
            }
        )

    if not K:
        return rows
    nanmax = lambda a: float(np.nanmax(a)) if np.any(np.isfinite(a)) else float("nan")  # noqa: E731
    beta = {
        "beta_G": nanmax(cols["norm_G"]),
        "beta_d": nanmax(cols["norm_d"]),
        "beta_L": nanmax(cols["norm_L"]),
        "beta_r": float(np.linalg.norm(r)),
        "beta_u0": float(np.linalg.norm(u0)),
        "beta_x0": float(np.linalg.norm(x0)),
        "beta_G~": nanmax(cols["norm_J"]),
        "beta_d~": nanmax(cols["norm_d_tilde"]),
    }
    what = {
        "beta_G": "max ||G_k||",
        "beta_d": "max ||d_k||",
        "beta_L": "max ||L_k||",
        "beta_r": "||r||",
        "beta_u0": "||u_0||",
        "beta_x0": "||x_0||",
        "beta_G~": "max ||J_k|| (G~_k)",
        "beta_d~": "max ||y_k - J_k u_k|| (d~_k)",
    }
    for name, value in beta.items():
        if np.isnan(value) and name in ("beta_G~", "beta_d~"):  # every design has J_k: it is not finite
            row(
                f"Assumption 1: {name} = {what[name]}",
                value,
                float("inf"),
                holds="undetermined",
                note="undetermined: the plant's Jacobian J_k is not finite on the logged trials",
            )
            continue
        if np.isnan(value):
            continue  # a design without a model has no beta_G, beta_d
        row(
            f"Assumption 1: {name} = {what[name]}",
            value,
            float("inf"),
            holds=bool(np.isfinite(value)),
            note="finite over the logged trials",
        )

    def per_trial_row(check, column, note):
        values = cols[column]
        if not np.any(np.isfinite(values)):
            return
        worst = nanmax(values)
        failing = int(np.sum(~(values < 1)))
        row(check, worst, 1.0, holds=worst < 1, note=f"{note}; fails on {failing} of {K} trials" if failing else note)

    per_trial_row("model: ||I - G_k L_k|| < 1", "contraction_model", "the contraction the design's own model promises")
    if spans:
        per_trial_row("Remark 1: ||I - L_k J_k|| < 1", "contraction_plant_input", "per-trial form of (42)")
        per_trial_row("Remark 2: ||I - J_k L_k|| < 1", "contraction_plant", "per-trial form of (50)")

    fits = {}
    for label, s in spans.items():
        env = fit_envelope(s.worst)
        fits[label] = env
        ok = bool(env.lam < 1) if K >= 2 and np.isfinite(env.lam) else "undetermined"
        row(
            f"({label}) fitted: ||prod_(i=j..k) (I - {'L_i J_i' if label == '42' else 'J_i L_i'})|| <= C lambda^(k-j)",
            env.lam,
            1.0,
            holds=ok,
            C=env.C,
            note=(
                "undetermined: a decay rate needs at least 2 trials"
                if K < 2
                else "undetermined: a product is not finite (the plant's Jacobian J_k, or L_k, is not finite)"
                if not np.isfinite(env.lam)
                else span_note(s)
            ),
        )

    if not spans:  # measured trials: no product of the plant's matrices (checks_without_plant)
        return rows
    X = beta["beta_L"] * (beta["beta_r"] + beta["beta_d~"])
    observed_u = nanmax(cols["norm_u"])
    observed_y = nanmax(cols["norm_y"])
    observed_e = nanmax(cols["norm_e"])
    e42, e50 = fits["42"], fits["50"]
    if e42.lam < 1:
        beta_u = _sup_u(e42.C, e42.lam, beta["beta_u0"], X, K)
        row(
            "Theorem 4.1: sup ||u_k|| <= beta_u",
            observed_u,
            beta_u,
            note="beta_u from eq. 47 with (C1, lambda1) of (42)",
        )
        beta_y = beta["beta_G~"] * beta_u + beta["beta_d~"]
        row("Theorem 4.1: sup ||y_k|| <= beta_y", observed_y, beta_y, note="beta_y = beta_G~ beta_u + beta_d~ (eq. 48)")
        if e50.lam < 1:
            Y = 2 * beta["beta_G~"] * beta_u + 2 * beta["beta_d~"]
            beta_e0 = beta["beta_r"] + beta["beta_G~"] * beta_u + beta["beta_d~"]
            beta_e = _sup_e(e50.C, e50.lam, beta_e0, Y, K)
            row(
                "Theorem 4.2: sup ||e_k|| <= beta_e",
                observed_e,
                beta_e,
                note="beta_e from eq. 57 with (C2, lambda2) of (50)",
            )
            limit = Y * (e50.C / (1 - e50.lam) + 1)
            row(
                "Theorem 4.2: lim ||e_k|| <= eq. 52",
                float(cols["norm_e"][-1]),
                limit,
                note=f"observed: ||e_k|| of the last logged trial {K - 1}",
            )
    return rows
