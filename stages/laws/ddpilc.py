"""DDPILC: data-driven predictive ILC (paper eqs. 60-65; docs/decisions.md, "DDPILC"), per time step.

For each ``t = 0..N-1`` a scalar data model ``Delta y_k(t+1) = G_k(t) Delta u_k(t)``.
After trial ``k`` (differences between trials ``k`` and ``k-1``):

- estimator (eq. 62): ``G_{k+1}(t) = G_k(t) + eta (Delta y(t+1) - G_k(t) Delta u(t))
  Delta u(t) / (mu + Delta u(t)^2)``, reset to ``G_0`` when ``|G| <= eps_reset``, when
  ``|Delta u(t)| <= eps_reset`` or when ``G`` changed sign; after trial 0 ``G_1 = G_0``;
- predictor (eqs. 63-65): with ``Xi_k = [G_k, .., G_{k-n_p+1}]`` (filled with ``G_0``
  before it exists), ``Gamma_{k+1} = Gamma_k + kappa Xi_k (G_{k+1} - Xi_k^T Gamma_k)
  / (nu + ||Xi_k||^2)``; predictions ``G_{k+1+i} = Xi_{k+i}^T Gamma_{k+1}``, each fed
  back into ``Xi`` for the next;
- the horizon ``G^m = [G_{k+1} .. G_{k+m}]``: first entry from the estimator
  (``first: estimator``, default) or from the predictor (``first: predictor``);
- law (eqs. 60-61): ``Delta u^m = gamma q G^m e_k(t+1) / (r + q ||G^m||^2)`` and
  ``u_{k+1}(t) = u_k(t) + Delta u^m_1`` (``U = [I 0]`` keeps the first move).

Defaults ``G_0 = 1``, ``Gamma_0 = [1, 0, .., 0]`` (persistence). Predicting every
entry of ``G^m`` with ``Gamma_0 = 0`` gives ``G^m ~ 0`` and the law hardly learns.
Single input, single output only.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Annotated, Literal

import numpy as np
from pydantic import Field

from stages._types import BoolArray, FloatArray
from stages.artifacts import Artifact, NextInput, Trial, artifact
from stages.errors import ParameterError
from stages.identify.estimators import projection_update, reset_mask, trial_differences
from stages.laws.base import Design, DesignSpec, Dims, FiniteFloat, Params, Setup, single_input_output

Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class DdpilcParams(Params):
    """``ddpilc.*``: the paper's parameters (eqs. 60-65) and our choices (docs/decisions.md, "DDPILC")."""

    q: Positive = 1.0
    r: Positive = 5.0
    eta: Annotated[float, Field(gt=0, le=2)] = 0.01
    mu: Positive = 5.0
    kappa: Positive = 0.01
    nu: Positive = 30.0
    gamma: Annotated[float, Field(gt=0, le=1)] = 1.0
    n_p: Annotated[int, Field(ge=1)] = 3
    m: Annotated[int, Field(ge=1)] = 2
    G0: FiniteFloat = 1.0
    Gamma0: Literal["persistence", "zero"] | list[FiniteFloat] = "persistence"
    first: Literal["estimator", "predictor"] = "estimator"
    eps_reset: Annotated[float, Field(ge=0)] = 1e-4


@artifact
class DdpilcModel(Artifact):
    """Estimates after trial ``k`` for the update to ``u_{k+1}`` (``N`` time steps).

    - ``G``: ``G_{k+1}(t)`` from the estimator, ``(N,)``; ``reset``: ``(N,)`` bool;
    - ``Xi``: ``[G_{k+1} .. G_{k+2-n_p}]`` per ``t``, ``(N, n_p)``;
    - ``Gamma``: ``Gamma_{k+1}(t)``, ``(N, n_p)``;
    - ``Gm``: the horizon ``[G_{k+1} .. G_{k+m}]`` used by the law, ``(N, m)``;
    - ``estimated``: False after trial 0 (no difference of trials yet).
    """

    trial: int
    G: FloatArray
    reset: BoolArray
    Xi: FloatArray
    Gamma: FloatArray
    Gm: FloatArray
    estimated: bool


@artifact
class DdpilcGain(Artifact):
    """``gain(t) = [gamma q G^m / (r + q ||G^m||^2)]_1`` so that ``u(t) += gain(t) e(t+1)``; ``(N,)``."""

    trial: int
    gain: FloatArray


class Ddpilc(Design[DdpilcModel, DdpilcGain]):
    name = "ddpilc"
    memory = 2

    def __init__(self, params: DdpilcParams, N: int, Gamma0: FloatArray) -> None:
        self.p, self.N, self.Gamma0 = params, N, Gamma0

    def identify(self, history: Sequence[Trial], previous: DdpilcModel | None) -> DdpilcModel:
        p, N, k = self.p, self.N, history[-1].trial
        if previous is None or len(history) < 2:
            Xi = np.full((N, p.n_p), p.G0)  # Xi_k, history filled with G_0
            Gamma = np.tile(self.Gamma0, (N, 1))
            G, reset, estimated = np.full(N, p.G0), np.zeros(N, dtype=bool), False
        else:
            Xi, Gamma = previous.Xi, previous.Gamma
            du, dy = trial_differences(history)
            G = projection_update(previous.G[:, None], du[:, None], dy, p.eta, p.mu)[:, 0]
            reset = reset_mask(G, np.full(N, p.G0), np.abs(du), p.eps_reset)
            G[reset] = p.G0
            estimated = True
        # predictor: Gamma_{k+1} from Xi_k and the new estimate G_{k+1} (eq. 65)
        Gamma = Gamma + p.kappa * Xi * ((G - np.sum(Xi * Gamma, axis=1)) / (p.nu + np.sum(Xi * Xi, axis=1)))[:, None]
        predicted_first = np.sum(Xi * Gamma, axis=1)
        Xi_next = np.column_stack([G, Xi[:, :-1]])  # Xi_{k+1}
        horizon = [G if p.first == "estimator" else predicted_first]
        xi = np.column_stack([horizon[0], Xi[:, :-1]])
        for _ in range(1, p.m):
            g = np.sum(xi * Gamma, axis=1)  # eq. 63, predictions fed back into Xi
            horizon.append(g)
            xi = np.column_stack([g, xi[:, :-1]])
        return DdpilcModel(
            trial=k, G=G, reset=reset, Xi=Xi_next, Gamma=Gamma, Gm=np.column_stack(horizon), estimated=estimated
        )

    def design(self, model: DdpilcModel) -> DdpilcGain:
        p = self.p
        Gm = model.Gm
        return DdpilcGain(trial=model.trial, gain=p.gamma * p.q * Gm[:, 0] / (p.r + p.q * np.sum(Gm * Gm, axis=1)))

    def update(self, trial: Trial, gain: DdpilcGain) -> NextInput:
        return NextInput(trial=trial.trial, u=trial.u + gain.gain[:, None] * trial.e)


def build(params: DdpilcParams, setup: Setup) -> Ddpilc:
    single_input_output("ddpilc", setup)
    if params.Gamma0 == "persistence":
        Gamma0 = np.zeros(params.n_p)  # [1, 0, .., 0], without an (n_p, n_p) identity
        Gamma0[0] = 1.0
    elif params.Gamma0 == "zero":
        Gamma0 = np.zeros(params.n_p)
    else:
        Gamma0 = np.asarray(params.Gamma0, dtype=float)
        if Gamma0.shape != (params.n_p,):
            raise ParameterError(
                "ddpilc.Gamma0",
                f"a list of {len(Gamma0)} values",
                f"'persistence', 'zero' or a list of n_p={params.n_p} values",
            )
    return Ddpilc(params, setup.N, Gamma0)


def lifted(trial: Trial, model: DdpilcModel, gain: DdpilcGain) -> tuple[FloatArray, FloatArray]:
    """``diag(G)`` (the per-sample data model as a lifted matrix) and ``diag(gain)``."""
    return np.diag(model.G), np.diag(gain.gain)


def predict(model: DdpilcModel, gain: DdpilcGain, previous: Trial | None, u: FloatArray) -> FloatArray | None:
    """``y_{k-1}(t+1) + G(t) (u(t) - u_{k-1}(t))``: needs the previous trial."""
    if previous is None:
        return None
    return previous.y + model.G[:, None] * (u - previous.u)


def footprint(params: DdpilcParams, dims: Dims) -> list[tuple[str, str, int]]:
    """``Xi`` and ``Gamma`` of the previous and the new model, ``(N, n_p)`` each, and the horizon ``(N, m)``."""
    return [
        ("ddpilc.n_p", "Xi and Gamma of two models, (N, ddpilc.n_p) each", 4 * dims.N * params.n_p),
        ("ddpilc.m", "the horizon G^m, (N, ddpilc.m)", dims.N * params.m),
    ]


SPEC: DesignSpec[DdpilcParams, DdpilcModel, DdpilcGain] = DesignSpec(
    name="ddpilc",
    params=DdpilcParams,
    build=build,
    model=DdpilcModel,
    gain=DdpilcGain,
    summary="data-driven predictive ILC, per time step, with a trial-direction predictor (eqs. 60-65)",
    lifted=lifted,
    predict=predict,
    footprint=footprint,
)
