"""Delay coordinates: what POILC lifts when the plant's state is not measured.

With ``d`` delays the "state" fed to the lifting ``psi`` at sample ``t = 0..N`` is

    z(t) = [y(t), y(t-1), .., y(t-d+1), u(t-1), .., u(t-d+1)]     (d*m + (d-1)*l entries)

(``d = 1``: ``y(t)`` alone), with ``y(0) = Trial.y0``, ``y(1..N) = Trial.y`` and
``u(0..N-1) = Trial.u``.  ``z(N)`` needs no input beyond ``u(N-1)``.

Before ``t = 0`` the machine is at rest, as ILC assumes (every trial starts from the same
state): ``y(-j) := y(0)`` and ``u(-j) := 0``.  For a linear plant that starts at its
equilibrium ``x(0) = 0`` this is the true history, so a linear model in ``z`` is exact
from ``t = 0`` on; otherwise the padded entries are a fixed fiction, the same on every
trial, which the identified model absorbs like any other part of the initial condition.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from stages._types import FloatArray
from stages.artifacts import Trial
from stages.errors import ParameterError


def delay_size(d: int, l: int, m: int) -> int:  # noqa: E741
    """The length ``d*m + (d-1)*l`` of a delay vector of ``d`` delays (``l`` inputs, ``m`` outputs)."""
    return d * m + (d - 1) * l


def delay_vectors(trial: Trial, d: int) -> FloatArray:
    """The delay vectors ``z(0..N)`` of ``trial``, shape ``(N+1, d*m + (d-1)*l)``, one row per sample.

    Row ``t`` is ``[y(t), .., y(t-d+1), u(t-1), .., u(t-d+1)]`` with the at-rest history
    ``y(-j) = y(0)``, ``u(-j) = 0`` (see the module docstring).
    """
    if isinstance(d, bool) or not isinstance(d, int) or d < 1:
        raise ParameterError("delays", repr(d), "an integer d >= 1")
    u = trial.u
    N, l = u.shape  # noqa: E741
    y = np.vstack([trial.y0[None, :], trial.y])  # y(0..N)
    m = y.shape[1]
    # the histories padded at rest: row t + d - 1 holds y(t) (t = -(d-1)..N), u(t) (t = -(d-1)..N-1)
    y_past = np.vstack([np.repeat(y[:1], d - 1, axis=0), y])
    u_past = np.vstack([np.zeros((d - 1, l)), u])
    Z = np.empty((N + 1, delay_size(d, l, m)))
    for j in range(d):  # y(t - j)
        Z[:, j * m : (j + 1) * m] = y_past[d - 1 - j : d - j + N]
    for j in range(1, d):  # u(t - j)
        Z[:, d * m + (j - 1) * l : d * m + j * l] = u_past[d - 1 - j : d - j + N]
    return Z


def delay_trial(trial: Trial, d: int) -> Trial:
    """``trial`` as EDMD sees it with ``d`` delays: ``x`` replaced by :func:`delay_vectors`.

    Only ``x`` changes (EDMD reads ``x``, ``u``, ``y0`` and ``y``); the step Jacobians keep
    the plant's state dimension, so this is an identification view, not a trial of a plant.
    """
    return dataclasses.replace(trial, x=delay_vectors(trial, d))
