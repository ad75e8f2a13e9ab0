"""POILC: Koopman-based predictive optimal ILC (the paper's Algorithm 1).

On every trial ``k``:

1. identify: EDMD on the lifting ``psi`` over the data window gives ``(A_k, B_k, C_k)``
   (eqs. 15, 18), optionally regularised (``poilc.alpha``: ridge, ``poilc.rank``:
   truncated SVD); the bad-model policy rejects non-finite fits, or fits whose
   spectral radius or regressor condition number exceed their limits (or, with
   ``poilc.bad_model: stabilise``, scales an ``A`` of too large a spectral radius
   onto the limit);
2. design: the lifted model ``G_k``, ``d_k`` (eqs. 29-30) and the discounted
   Riccati equation (39) for ``P_k`` and ``L_k`` (eq. 38), by the ``exact`` or the
   ``iteration`` solver;
3. update: ``u_{k+1} = u_k + L_k e_k`` (eq. 24).

The performance index ``J_k = e_k^T P_k e_k`` (eq. 34) is computed from the log.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Annotated, Literal

import numpy as np
from pydantic import Field

from stages._types import FloatArray
from stages.artifacts import Artifact, NextInput, Trial, array_digest, artifact
from stages.design import RiccatiSolution, free_response, is_diagonal, markov_blocks, solve, toeplitz
from stages.errors import BadModelError, ParameterError, RiccatiError
from stages.identify import EdmdFit, Lifting, edmd
from stages.identify.delays import delay_size, delay_trial
from stages.identify.edmd import stabilise
from stages.laws.base import Design, DesignSpec, Dims, FiniteFloat, Params, Setup, refuse_bad_range
from stages.update import lifted_update

#: ``poilc.gain_storage: auto`` logs ``P`` and ``L`` in full up to this ``N*m``
GAIN_STORAGE_AUTO_MAX = 500
#: the largest magnitude of an entry of ``poilc.Q`` or ``poilc.R``: its square is finite
WEIGHT_MAX = float(np.sqrt(np.finfo(float).max))
#: a weight: ``q`` (meaning ``q I``), a diagonal as a list, or a full matrix
Weight = FiniteFloat | list[FiniteFloat] | list[list[FiniteFloat]]


class LiftingParams(Params):
    """``poilc.lifting.*``: the observables ``psi(x)`` (see :mod:`stages.identify.lifting`).

    ``delays``: None lifts the plant's state ``x``; an integer ``d`` lifts the delay vector
    ``z(t) = [y(t), .., y(t-d+1), u(t-1), .., u(t-d+1)]`` of the outputs and inputs instead
    (:mod:`stages.identify.delays`), for plants whose state is not measured.
    """

    basis: Literal["tps", "gaussian", "polynomial", "state"] = "tps"
    n_centers: Annotated[int, Field(ge=1)] = 10
    centers_low: FiniteFloat = -1.0
    centers_high: FiniteFloat = 1.0
    centers_file: str | None = None
    sigma: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 1.0
    degree: Annotated[int, Field(ge=1)] = 2
    include_state: bool = True
    constant: bool = False
    delays: Annotated[int, Field(ge=1)] | None = None


class PoilcParams(Params):
    """``poilc.*``: identification window, regularisation, bad-model policy, weights and solver.

    ``alpha``: Tikhonov (ridge) parameter of EDMD, 0 for plain least squares; ``rank``: keep at
    most the ``rank`` largest singular values of ``[X1; U]`` (and of ``X1``), None for the
    ``rcond`` rule alone; ``rank > N_psi + l`` (more than ``[X1; U]`` has rows) is refused when
    the design is built.  ``bad_model``: ``fail``, ``keep_previous``, or ``stabilise`` (an ``A``
    whose spectral radius exceeds ``max_spectral_radius`` has those eigenvalues scaled onto it,
    :func:`stages.identify.edmd.stabilise`; a non-finite or badly conditioned fit fails).
    """

    lifting: LiftingParams = LiftingParams()
    window: Literal["current", "all"] | Annotated[int, Field(ge=1)] = "current"
    rcond: Annotated[float, Field(gt=0, lt=1)] | None = None
    alpha: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.0
    rank: Annotated[int, Field(ge=1)] | None = None
    bad_model: Literal["fail", "keep_previous", "stabilise"] = "fail"
    max_spectral_radius: Annotated[float, Field(gt=0)] = 10.0
    max_condition: Annotated[float, Field(gt=1)] = 1e12
    solver: Literal["exact", "iteration"] = "exact"
    Q: Weight = 1.0
    R: Weight = 5.0
    gamma: Annotated[float, Field(gt=0, lt=1)] = 0.99
    tol: Annotated[float, Field(gt=0, lt=1)] = 1e-10
    max_iterations: Annotated[int, Field(ge=1)] = 100_000
    #: log ``P_k`` and ``L_k`` in full, or only their digests (they are recomputed
    #: from the logged model for analysis and replay); ``auto``: in full up to
    #: ``N*m = 500``
    gain_storage: Literal["auto", "full", "digest"] = "auto"


@artifact
class KoopmanModel(Artifact):
    """The EDMD model in use after trial ``trial`` (eq. 27).

    - ``A``: ``(N_psi, N_psi)``, ``B``: ``(N_psi, l)``, ``C``: ``(m, N_psi)``;
    - ``z0``: ``psi(x_k(0))``, ``(N_psi,)`` (``psi(z_k(0))`` with ``poilc.lifting.delays``);
    - ``basis``, ``centers`` (``(n_centers, n)``, empty for non-radial bases; ``n`` is the
      delay vector's length ``d*m + (d-1)*l`` with ``poilc.lifting.delays``);
    - ``window_start``: first trial of the data window;
    - ``spectral_radius`` of ``A`` and ``condition_number`` of ``[X1; U]`` for this
      trial's fit;
    - ``kept_previous``: this trial's fit was rejected and the previous model kept,
      ``rejection`` says why (empty when accepted).  With ``poilc.bad_model: stabilise``
      a fit whose spectral radius is too large is kept stabilised: ``A`` is the
      stabilised matrix, ``kept_previous`` stays False, ``spectral_radius`` is the fit's
      (before stabilising) and ``rejection`` starts with ``"stabilised: "`` and says how.
    """

    trial: int
    A: FloatArray
    B: FloatArray
    C: FloatArray
    z0: FloatArray
    basis: str
    centers: FloatArray
    window_start: int
    spectral_radius: float
    condition_number: float
    kept_previous: bool
    rejection: str


@artifact
class PoilcGain(Artifact):
    """The lifted model and the optimal gain of trial ``trial``.

    - ``markov``: Markov blocks ``C A^i B``, ``(N, m, l)``: ``G_k`` is their block
      Toeplitz matrix (eq. 29); ``d``: free response (eq. 30), ``(N*m,)``;
    - ``P``: ``(N*m, N*m)``, ``L``: ``(N*l, N*m)`` (eqs. 38-39);
    - ``solver``, ``residual`` (relative Riccati residual), ``iterations``
      (0 for ``exact``), ``gamma``;
    - ``P_sha256``, ``L_sha256``: digests of ``P`` and ``L``
      (:func:`stages.artifacts.array_digest`); ``compact``: true for a digest-only
      gain, whose log holds only the digests (``P`` and ``L`` logged as empty
      arrays, ``poilc.gain_storage: digest``); the design stage on the logged model
      gives them back bit for bit (the field keeps its name: it is part of the
      log's schema).
    """

    trial: int
    markov: FloatArray
    d: FloatArray
    P: FloatArray
    L: FloatArray
    solver: str
    residual: float
    iterations: int
    gamma: float
    P_sha256: str
    L_sha256: str
    compact: bool

    def for_log(self) -> PoilcGain:
        if not self.compact:
            return self
        empty = np.zeros((0, 0))
        return dataclasses.replace(self, P=empty, L=empty)

    @property
    def digest_only(self) -> bool:
        """Whether ``P`` and ``L`` are absent, only their digests logged (a gain read from a log
        written with ``poilc.gain_storage: digest``)."""
        return self.L.size == 0


def weight_matrix(value: Weight, size: int, key: str) -> FloatArray:
    """A symmetric positive definite ``(size, size)`` matrix from a :data:`Weight`."""
    try:
        M = np.asarray(value, dtype=float)
    except ValueError:
        raise ParameterError(
            key, "a ragged nested list", f"a number, a diagonal of length {size} or a {size}x{size} matrix"
        ) from None
    if M.ndim == 0:
        M = M * np.eye(size)
    elif M.ndim == 1:
        if M.shape != (size,):
            raise ParameterError(
                key,
                f"a diagonal of length {M.shape[0]}",
                f"a number, a diagonal of length {size} or a {size}x{size} matrix",
            )
        M = np.diag(M)
    elif M.shape != (size, size):
        raise ParameterError(
            key, f"a matrix of shape {M.shape}", f"a number, a diagonal of length {size} or a {size}x{size} matrix"
        )
    if np.max(np.abs(M - M.T)) > 1e-12 * max(1.0, np.max(np.abs(M))):
        raise ParameterError(key, "a non-symmetric matrix", "a symmetric positive definite weight")
    largest = float(np.max(np.abs(M))) if M.size else 0.0
    if largest > WEIGHT_MAX:
        raise ParameterError(
            key,
            f"a weight with an entry of magnitude {largest:.3g}",
            f"entries at most {WEIGHT_MAX:.3g} in magnitude (the Riccati equation multiplies them: "
            "their squares must be finite)",
        )
    if np.any(M != M.T):  # (an exactly symmetric M is kept as it is: M + M.T may overflow)
        M = 0.5 * (M + M.T)
    try:  # (a diagonal weight, the usual case, has its diagonal as its eigenvalues)
        smallest = float(np.min(np.diag(M))) if is_diagonal(M) else float(np.linalg.eigvalsh(M)[0])
    except np.linalg.LinAlgError:
        raise ParameterError(
            key,
            f"a weight whose eigenvalues cannot be computed (max |entry| {np.max(np.abs(M)):.3g})",
            "a symmetric positive definite weight with finite eigenvalues",
        ) from None
    if not smallest > 0:
        raise ParameterError(
            key, f"a weight with smallest eigenvalue {smallest:.3g}", "a symmetric positive definite weight"
        )
    return M


class Poilc(Design[KoopmanModel, PoilcGain]):
    name = "poilc"

    def __init__(self, params: PoilcParams, lifting: Lifting, Q: FloatArray, R: FloatArray, N: int) -> None:
        self.params, self.lifting, self.Q, self.R, self.N = params, lifting, Q, R, N

    @property
    def memory(self) -> int | None:
        w = self.params.window
        return 1 if w == "current" else None if w == "all" else w

    def lifted_view(self, trial: Trial) -> Trial:
        """``trial`` with ``x`` the vectors the lifting takes: the state itself, or the delay vectors
        (:func:`stages.identify.delays.delay_trial`) with ``poilc.lifting.delays``."""
        d = self.params.lifting.delays
        return trial if d is None else delay_trial(trial, d)

    def identify(self, history: Sequence[Trial], previous: KoopmanModel | None) -> KoopmanModel:
        data = [self.lifted_view(t) for t in self.window(history)]
        k = history[-1].trial
        p = self.params
        fit = edmd(data, self.lifting, p.rcond, p.alpha, p.rank)
        rejection = self.reject(fit)
        fields = dict(
            trial=k,
            z0=self.lifting(data[-1].x[0])[0],
            basis=self.lifting.basis,
            centers=self.lifting.centers,
            window_start=data[0].trial,
            spectral_radius=fit.spectral_radius,
            condition_number=fit.condition_number,
        )
        if not rejection:
            return KoopmanModel(A=fit.A, B=fit.B, C=fit.C, kept_previous=False, rejection="", **fields)
        if p.bad_model == "stabilise":
            rejection = self.reject(fit, radius=False)  # a non-finite or badly conditioned fit still fails
            if not rejection:
                bound = p.max_spectral_radius
                A, method = stabilise(fit.A, bound)
                how = (
                    f"eigenvalues beyond {bound:g} scaled onto {bound:g}"
                    if method == "eigenvalues"
                    else f"A not diagonalisable: the whole A scaled by {bound:g}/{fit.spectral_radius:.4g}"
                )
                note = f"stabilised: spectral radius {fit.spectral_radius:.4g} > poilc.max_spectral_radius={bound:g}, {how}"
                return KoopmanModel(A=A, B=fit.B, C=fit.C, kept_previous=False, rejection=note, **fields)
            raise BadModelError(k, rejection + " (poilc.bad_model=stabilise acts on the spectral radius only)")
        if self.params.bad_model == "keep_previous" and previous is not None:
            return KoopmanModel(
                A=previous.A, B=previous.B, C=previous.C, kept_previous=True, rejection=rejection, **fields
            )
        if self.params.bad_model == "keep_previous":
            rejection += " (poilc.bad_model=keep_previous, but there is no previous model)"
        raise BadModelError(k, rejection)

    def reject(self, fit: EdmdFit, radius: bool = True) -> str:
        """Why the bad-model policy rejects ``fit``, or ``""`` when it is acceptable (without the
        spectral-radius test when ``radius`` is false)."""
        if not all(np.all(np.isfinite(M)) for M in (fit.A, fit.B, fit.C)):
            return "A, B or C is not finite"
        if radius and fit.spectral_radius > self.params.max_spectral_radius:
            return f"spectral radius of A {fit.spectral_radius:.4g} > poilc.max_spectral_radius={self.params.max_spectral_radius:g}"
        if fit.condition_number > self.params.max_condition:
            return f"condition number of [X1; U] {fit.condition_number:.4g} > poilc.max_condition={self.params.max_condition:g}"
        return ""

    def design(self, model: KoopmanModel) -> PoilcGain:
        return self._design(model)[0]

    def restore(self, model: KoopmanModel, logged: PoilcGain) -> tuple[PoilcGain, dict[str, float]]:
        """The design stage on ``model`` with the Riccati residual taken from the ``logged`` gain
        instead of computed (a third of the time at ``N*m = 2000``): ``P`` and ``L`` are still
        computed and checked against the logged digests (:func:`pipeline.store.rundir.restored_gain`),
        and ``replay`` recomputes the residual.  With the ``exact`` solver, the norms its singular
        value decomposition gives (:func:`spectral_norms`)."""
        gain, sol = self._design(model, residual=logged.residual)
        return gain, spectral_norms(sol, self.Q, self.R)

    def _design(self, model: KoopmanModel, residual: float | None = None) -> tuple[PoilcGain, RiccatiSolution]:
        p = self.params
        markov = markov_blocks(model.A, model.B, model.C, self.N)
        d = free_response(model.A, model.C, model.z0, self.N)
        if not (np.all(np.isfinite(markov)) and np.all(np.isfinite(d))):
            raise RiccatiError(model.trial, "the lifted model G_k, d_k is not finite (A_k is unstable over N steps)")
        try:
            sol = solve(
                toeplitz(markov),
                self.Q,
                self.R,
                p.gamma,
                p.solver,
                p.tol,
                p.max_iterations,
                with_residual=residual is None,
            )
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise RiccatiError(model.trial, f"{p.solver} solver: {exc}") from None
        if not sol.converged:
            raise RiccatiError(
                model.trial, f"iteration did not reach poilc.tol={p.tol:g} in poilc.max_iterations={p.max_iterations}"
            )
        if not (np.all(np.isfinite(sol.L)) and np.all(np.isfinite(sol.P))):
            raise RiccatiError(model.trial, f"{p.solver} solver returned non-finite P or L")
        compact = p.gain_storage == "digest" or (p.gain_storage == "auto" and sol.P.shape[0] > GAIN_STORAGE_AUTO_MAX)
        gain = PoilcGain(
            trial=model.trial,
            markov=markov,
            d=d,
            P=sol.P,
            L=sol.L,
            solver=p.solver,
            residual=sol.residual if residual is None else residual,
            iterations=sol.iterations,
            gamma=p.gamma,
            P_sha256=array_digest(sol.P),
            L_sha256=array_digest(sol.L),
            compact=compact,
        )
        return gain, sol

    def update(self, trial: Trial, gain: PoilcGain) -> NextInput:
        return NextInput(trial=trial.trial, u=lifted_update(trial.u, trial.e, gain.L))


def _scalar(W: FloatArray) -> float | None:
    """``w`` when the weight is ``w I``, else None."""
    d = np.diag(W)
    return float(d[0]) if d.size and is_diagonal(W) and np.all(d == d[0]) else None


def spectral_norms(sol: RiccatiSolution, Q: FloatArray, R: FloatArray) -> dict[str, float]:
    """The per-trial columns the ``exact`` solver's decomposition gives (``{}`` for ``iteration``, or
    where the weights are not multiples of the identity): with ``H = Q^{1/2} G R^{-1/2} =
    U diag(s) V^T``, ``Q = q I`` and ``R = r I``, ``||G|| = sqrt(r/q) s_max`` and, ``L`` being
    built from the same ``U``, ``s``, ``V`` as ``R^{-1/2} V diag(s p / (1 + s^2 p)) U^T Q^{1/2}``,
    ``||L|| = sqrt(q/r) max(s p / (1 + s^2 p))``: both the norms of the computed matrices to
    rounding (``tests/analysis/test_large_norms.py``: within ``1e-12``), whatever the conditioning of ``G``.

    ``I - G L`` is not among them: its eigenvalues ``1 / (1 + s^2 p)`` are those of the
    decomposed ``H``, whose small singular values carry an absolute error of ``eps ||H||``, while
    the logged product is of the logged ``G``; for an ill-conditioned ``G`` the two differ by far
    more than rounding (and a verdict of ``||I - G_k L_k|| < 1`` could change)."""
    if sol.s is None or sol.p is None:
        return {}
    q, r = _scalar(Q), _scalar(R)
    if q is None or r is None:
        return {}
    s, p = np.asarray(sol.s, dtype=float), np.asarray(sol.p, dtype=float)
    with np.errstate(over="ignore", invalid="ignore"):
        d = s * p / (1.0 + s**2 * p)
    return {
        "norm_G": float(np.sqrt(r) / np.sqrt(q) * np.max(s, initial=0.0)),  # (sqrt(r / q) may overflow)
        "norm_L": float(np.sqrt(q) / np.sqrt(r) * np.max(d, initial=0.0)),
    }


def lifted_dimension(lp: LiftingParams, n: int, l: int, m: int) -> int:  # noqa: E741
    """The length of the vectors the lifting ``lp`` takes: the state's ``n``, or the delay vector's
    ``d*m + (d-1)*l`` with ``poilc.lifting.delays = d``."""
    return n if lp.delays is None else delay_size(lp.delays, l, m)


def build(params: PoilcParams, setup: Setup) -> Poilc:
    lp = params.lifting
    if lp.delays is None and setup.n == 0:
        raise ParameterError(
            "poilc.lifting.delays",
            "null with a plant of no measured state (n = 0)",
            "an integer d >= 1: POILC lifts the state, and this plant has no measured state; "
            "set poilc.lifting.delays to lift the delayed outputs and inputs instead",
        )
    n = lifted_dimension(lp, setup.n, setup.l, setup.m)
    if lp.basis in ("tps", "gaussian"):
        if lp.centers_file is not None:
            centers = setup.load_array("poilc.lifting.centers_file", lp.centers_file)
            if centers.ndim == 1 and n == 1:
                centers = centers[:, None]
            if centers.ndim != 2 or centers.shape[1] != n:
                raise ParameterError(
                    "poilc.lifting.centers_file",
                    f"{lp.centers_file!r} of shape {centers.shape}",
                    f"shape (n_centers, {n})"
                    + ("" if lp.delays is None else f" ({n} = d*m + (d-1)*l, the delay vector's length)"),
                )
        else:
            refuse_bad_range("poilc.lifting.centers_low", lp.centers_low, "poilc.lifting.centers_high", lp.centers_high)
            centers = setup.rng("poilc.centers").uniform(lp.centers_low, lp.centers_high, size=(lp.n_centers, n))
    else:
        centers = np.zeros((0, n))
    if lp.basis == "state" and not lp.include_state:
        raise ParameterError(
            "poilc.lifting.include_state", "false with basis 'state'", "true (the lifting would be empty)"
        )
    lifting = Lifting(
        basis=lp.basis,
        n=n,
        centers=centers,
        sigma=lp.sigma,
        degree=lp.degree,
        include_state=lp.include_state,
        constant=lp.constant,
    )
    if params.rank is not None and params.rank > lifting.size + setup.l:
        raise ParameterError(
            "poilc.rank",
            f"{params.rank}",
            f"null or an integer from 1 to N_psi + l = {lifting.size} + {setup.l} = {lifting.size + setup.l} "
            "(the rows of [X1; U], the most singular values it has)",
        )
    Q = weight_matrix(params.Q, setup.N * setup.m, "poilc.Q")
    R = weight_matrix(params.R, setup.N * setup.l, "poilc.R")
    return Poilc(params, lifting, Q, R, setup.N)


def lifted(trial: Trial, model: KoopmanModel, gain: PoilcGain) -> tuple[FloatArray, FloatArray]:
    """``G_k`` from its logged Markov blocks (eq. 29) and ``L_k``."""
    return toeplitz(gain.markov), gain.L


def predict(model: KoopmanModel, gain: PoilcGain, previous: Trial | None, u: FloatArray) -> FloatArray:
    """The Koopman model's output ``G_k u + d_k`` (eq. 31) for the input ``u``."""
    N, m, _ = gain.markov.shape
    return (toeplitz(gain.markov) @ u.reshape(-1) + gain.d).reshape(N, m)


def lifting_size(lp: LiftingParams, n: int, n_centers: int | None = None) -> int:
    """``N_psi`` of the lifting ``lp`` of vectors of length ``n`` (the state's, or the delay vector's:
    :func:`lifted_dimension`), by arithmetic alone."""
    size = n if lp.include_state else 0
    if lp.basis in ("tps", "gaussian"):
        size += lp.n_centers if n_centers is None else n_centers
    elif lp.basis == "polynomial":  # the monomials of degrees 2 (1 without the state) .. degree
        first = 2 if lp.include_state else 1
        size += math.comb(n + lp.degree, lp.degree) - math.comb(n + first - 1, first - 1)
    return size + (1 if lp.constant else 0)


def footprint(params: PoilcParams, dims: Dims) -> list[tuple[str, str, int]]:
    """``Q``, ``R`` and the design's ``G_k``, ``P_k``, ``L_k``; the EDMD data of the window and ``A_k``."""
    N, l, m = dims.N, dims.l, dims.m  # noqa: E741
    lp = params.lifting
    n = lifted_dimension(lp, dims.n, l, m)  # the lifting's argument: the state, or the delay vector
    w = params.window
    trials = 1 if w == "current" else dims.trials if w == "all" else min(w, dims.trials)
    T = N * trials  # samples in the data window
    size = lifting_size(lp, n)
    radial = lp.basis in ("tps", "gaussian")
    delays = "" if lp.delays is None else ", poilc.lifting.delays"
    data_keys = "poilc.lifting.n_centers" if radial else "poilc.lifting.degree" if lp.basis == "polynomial" else "N"
    data_keys += delays
    if w != "current":
        data_keys += ", poilc.window" + (", trials" if w == "all" else "")
    out = [
        ("N", "Q, R, G_k, P_k and L_k, (N*m) x (N*l) or square", (N * m) ** 2 * 2 + (N * l) ** 2 + 2 * N * m * N * l),
        (data_keys, "the lifted data X1, X2, [X1; U] of the window and A_k", 3 * size * T + size * size),
    ]
    if radial:
        out.append(
            (
                "poilc.lifting.n_centers" + delays,
                "the squared distances to the centres, (N+1) x n_centers x n",
                (N + 1) * lp.n_centers * n,
            )
        )
    if lp.delays is not None:
        out.append(
            (
                "poilc.lifting.delays"
                + ("" if w == "current" else ", poilc.window" + (", trials" if w == "all" else "")),
                "the delay vectors of the window, (N+1) x (d*m + (d-1)*l) per trial",
                (N + 1) * trials * n,
            )
        )
    return out


SPEC: DesignSpec[PoilcParams, KoopmanModel, PoilcGain] = DesignSpec(
    name="poilc",
    params=PoilcParams,
    build=build,
    model=KoopmanModel,
    gain=PoilcGain,
    summary="Koopman-based predictive optimal ILC (Algorithm 1)",
    lifted=lifted,
    predict=predict,
    footprint=footprint,
)
