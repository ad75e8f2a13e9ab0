"""DDOILC: data-driven norm-optimal ILC (paper eqs. 67-68; docs/decisions.md, "DDOILC"), lifted form.

Data model ``Delta y_k = Phi_k Delta u_k`` with ``Phi_k`` lower triangular
``N x N``: row ``t``, ``phi_k(t)`` (length ``t+1``), maps
``DeltaU_k(t) = [Delta u_k(0) .. Delta u_k(t)]`` to ``Delta y_k(t+1)``.

- identify (eq. 68), after trial ``k`` with the differences between trials ``k``
  and ``k-1``: ``phi(t) <- phi(t) + eta (Delta y(t+1) - phi(t) DeltaU(t)) DeltaU(t)^T
  / (mu + ||DeltaU(t)||^2)``, each row reset to ``Phi_0``'s when its diagonal entry
  is at most ``eps_reset`` in magnitude or changed sign, or ``||DeltaU(t)|| <= eps_reset``.
  After trial 0 there is no difference yet: the model is ``Phi_0``.
- design (eq. 67): ``L = rho Phi^T / (lambda + ||Phi||^2)``, spectral norm by default.
- update: ``u_{k+1} = u_k + L e_k``.

Single input, single output only.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Annotated, Literal

import numpy as np
from pydantic import Field

from stages._types import BoolArray, FloatArray
from stages.artifacts import Artifact, NextInput, Trial, artifact
from stages.identify.estimators import projection_update, reset_mask, trial_differences
from stages.laws.base import Design, DesignSpec, Dims, Params, Setup, single_input_output
from stages.update import lifted_update

Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class DdoilcParams(Params):
    """``ddoilc.*``: the paper's ``rho, lambda, eta, mu`` and our choices (docs/decisions.md, "DDOILC")."""

    rho: Positive = 1.5
    lam: Positive = Field(1.1, alias="lambda")
    eta: Annotated[float, Field(gt=0, lt=2)] = 1.5
    mu: Positive = 2.0
    phi0: Annotated[float, Field(allow_inf_nan=False)] = 1.0
    eps_reset: Annotated[float, Field(ge=0)] = 1e-4
    norm: Literal["spectral", "frobenius"] = "spectral"


@artifact
class DdoilcModel(Artifact):
    """The estimate ``Phi_{k+1}`` after trial ``k`` (used for ``u_{k+1}``).

    ``Phi``: ``(N, N)`` lower triangular; ``reset``: ``(N,)`` bool, rows reset on this
    trial; ``estimated``: False after trial 0 (``Phi = Phi_0``, no data yet).
    """

    trial: int
    Phi: FloatArray
    reset: BoolArray
    estimated: bool


@artifact
class DdoilcGain(Artifact):
    """``L = rho Phi^T / (lambda + ||Phi||^2)``, ``(N, N)``; ``Phi_norm`` and its ``norm`` kind."""

    trial: int
    L: FloatArray
    Phi_norm: float
    norm: str


class Ddoilc(Design[DdoilcModel, DdoilcGain]):
    name = "ddoilc"
    memory = 2  # identify needs the last two trials

    def __init__(self, params: DdoilcParams, N: int) -> None:
        self.p = params
        self.Phi0 = params.phi0 * np.eye(N)

    def identify(self, history: Sequence[Trial], previous: DdoilcModel | None) -> DdoilcModel:
        k = history[-1].trial
        N = self.Phi0.shape[0]
        if previous is None or len(history) < 2:
            return DdoilcModel(trial=k, Phi=self.Phi0, reset=np.zeros(N, dtype=bool), estimated=False)
        du, dy = trial_differences(history)
        mask = np.tril(np.ones((N, N), dtype=bool))
        dU = np.where(mask, du[None, :], 0.0)  # row t holds DeltaU(t) = du(0..t), zeros beyond
        Phi = np.where(mask, projection_update(previous.Phi, dU, dy, self.p.eta, self.p.mu), 0.0)
        reset = reset_mask(np.diag(Phi), np.diag(self.Phi0), np.linalg.norm(dU, axis=1), self.p.eps_reset)
        Phi[reset] = self.Phi0[reset]
        return DdoilcModel(trial=k, Phi=Phi, reset=reset, estimated=True)

    def design(self, model: DdoilcModel) -> DdoilcGain:
        norm = np.linalg.norm(model.Phi, 2 if self.p.norm == "spectral" else "fro")
        return DdoilcGain(
            trial=model.trial,
            L=self.p.rho * model.Phi.T / (self.p.lam + norm**2),
            Phi_norm=float(norm),
            norm=self.p.norm,
        )

    def update(self, trial: Trial, gain: DdoilcGain) -> NextInput:
        return NextInput(trial=trial.trial, u=lifted_update(trial.u, trial.e, gain.L))


def build(params: DdoilcParams, setup: Setup) -> Ddoilc:
    single_input_output("ddoilc", setup)
    return Ddoilc(params, setup.N)


def lifted(trial: Trial, model: DdoilcModel, gain: DdoilcGain) -> tuple[FloatArray, FloatArray]:
    """The data model ``Phi`` (a lifted ``G`` of trial differences) and ``L``."""
    return model.Phi, gain.L


def predict(model: DdoilcModel, gain: DdoilcGain, previous: Trial | None, u: FloatArray) -> FloatArray | None:
    """``y_{k-1} + Phi (u - u_{k-1})``: needs the previous trial."""
    if previous is None:
        return None
    return previous.y + (model.Phi @ (u - previous.u).reshape(-1)).reshape(previous.y.shape)


def footprint(params: DdoilcParams, dims: Dims) -> list[tuple[str, str, int]]:
    """``Phi_0``, ``Phi_k`` and ``L_k``: three ``(N, N)`` matrices."""
    return [("N", "Phi_0, Phi_k and L_k, (N, N) each", 3 * dims.N * dims.N)]


SPEC: DesignSpec[DdoilcParams, DdoilcModel, DdoilcGain] = DesignSpec(
    name="ddoilc",
    params=DdoilcParams,
    build=build,
    model=DdoilcModel,
    gain=DdoilcGain,
    summary="data-driven norm-optimal ILC with a lifted lower-triangular Phi_k (eqs. 67-68)",
    lifted=lifted,
    predict=predict,
    footprint=footprint,
)
