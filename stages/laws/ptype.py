"""P-type ILC (paper eq. 66; docs/decisions.md, "P-type"): ``u_{k+1}(t) = u_k(t) + alpha e_k(t+1)``.

The model is empty and the gain is ``alpha`` times a one-step shift of the error
(the plant has relative degree one: read literally as ``e_k(t)`` the law does not
converge).  Needs as many inputs as outputs.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Annotated

import numpy as np
from pydantic import Field

from stages._types import FloatArray
from stages.artifacts import Artifact, NextInput, Trial, artifact
from stages.errors import ParameterError
from stages.laws.base import Design, DesignSpec, Params, Setup
from stages.update import ptype_update


class PTypeParams(Params):
    """``ptype.*``: ``alpha``, the learning gain (0.02 in the paper)."""

    alpha: Annotated[float, Field(allow_inf_nan=False)] = 0.02


@artifact
class PTypeModel(Artifact):
    """P-type has no model: this records only that trial ``trial`` was seen."""

    trial: int


@artifact
class PTypeGain(Artifact):
    """``alpha``: the scalar gain; ``shift``: samples of look-ahead in ``e_k(t + shift)`` (1)."""

    trial: int
    alpha: float
    shift: int


class PType(Design[PTypeModel, PTypeGain]):
    name = "ptype"

    def __init__(self, params: PTypeParams) -> None:
        self.alpha = params.alpha

    def identify(self, history: Sequence[Trial], previous: PTypeModel | None) -> PTypeModel:
        return PTypeModel(trial=history[-1].trial)

    def design(self, model: PTypeModel) -> PTypeGain:
        return PTypeGain(trial=model.trial, alpha=self.alpha, shift=1)

    def update(self, trial: Trial, gain: PTypeGain) -> NextInput:
        return NextInput(trial=trial.trial, u=ptype_update(trial.u, trial.e, gain.alpha))


def build(params: PTypeParams, setup: Setup) -> PType:
    if setup.l != setup.m:
        raise ParameterError(
            "plant.name",
            f"a plant with l={setup.l} inputs and m={setup.m} outputs",
            "as many inputs as outputs for design 'ptype'",
        )
    return PType(params)


def lifted(trial: Trial, model: PTypeModel, gain: PTypeGain) -> tuple[None, FloatArray]:
    """No model; ``L = alpha I`` on super-vectors (row ``t`` of ``e`` is ``e(t+1)``)."""
    return None, gain.alpha * np.eye(trial.u.size)


SPEC: DesignSpec[PTypeParams, PTypeModel, PTypeGain] = DesignSpec(
    name="ptype",
    params=PTypeParams,
    build=build,
    model=PTypeModel,
    gain=PTypeGain,
    summary="P-type ILC, u(t) += alpha e(t+1) (eq. 66)",
    lifted=lifted,
)
