"""Projection (normalised least-mean-squares) estimators of the data-driven baselines.

Both DDOILC (eq. 68) and DDPILC (eq. 62) update a parameter vector ``phi`` from
the change of input ``dU`` and of output ``dy`` between two consecutive trials:

    phi <- phi + eta (dy - phi . dU) dU / (mu + ||dU||^2)

and reset it to its initial value (a choice: docs/decisions.md, "The reset rule") when, after the
update, its leading coefficient is at most ``eps`` in magnitude or has changed sign
from its initial value, or when the data ``||dU||`` is at most ``eps``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from stages._types import BoolArray, FloatArray
from stages.artifacts import Trial


def projection_update(phi: FloatArray, dU: FloatArray, dy: FloatArray, eta: float, mu: float) -> FloatArray:
    """One projection step for each row: ``phi``, ``dU``: ``(rows, p)``, ``dy``: ``(rows,)``."""
    innovation = dy - np.sum(phi * dU, axis=1)
    updated: FloatArray = phi + (eta * innovation / (mu + np.sum(dU * dU, axis=1)))[:, None] * dU
    return updated


def reset_mask(lead: FloatArray, lead0: FloatArray, data_norm: FloatArray, eps: float) -> BoolArray:
    """Rows to reset: ``|lead| <= eps``, ``data_norm <= eps``, or ``sign(lead) != sign(lead0)``."""
    reset: BoolArray = (np.abs(lead) <= eps) | (data_norm <= eps) | (np.sign(lead) != np.sign(lead0))
    return reset


def trial_differences(history: Sequence[Trial]) -> tuple[FloatArray, FloatArray]:
    """``(Delta u(0..N-1), Delta y(1..N))`` between the last two trials of a SISO plant."""
    last, before = history[-1], history[-2]
    return last.u[:, 0] - before.u[:, 0], last.y[:, 0] - before.y[:, 0]
