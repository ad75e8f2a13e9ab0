"""Update stage: the next input from the last input, error and gain.

``lifted_update`` is eq. 24, ``u_{k+1} = u_k + L_k e_k`` on super-vectors;
``ptype_update`` is eq. 66 aligned one step ahead (docs/decisions.md, "P-type"),
``u_{k+1}(t) = u_k(t) + alpha e_k(t+1)``.

:class:`UpdateRule` is what the update stage may do to any design's next input
(parameters ``update.*``, docs/robustness.md): scale the change the design asks for by an
iteration-varying learning rate ``a_k`` and pass it, or the whole next input, through a
zero-phase low-pass Q-filter (:func:`q_filter_matrix`).  :func:`with_update_rule` wraps a
design so that every caller of its ``update`` (the trial loop, a campaign, replay) applies it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Generic, Protocol, TypeVar, cast, overload

import numpy as np

from stages._types import FloatArray
from stages.artifacts import Artifact, NextInput, Trial
from stages.errors import ParameterError

if TYPE_CHECKING:  # (not at run time: stages.laws imports this module)
    from stages.laws.base import Design

#: the model and gain types of the design a :class:`RuledDesign` wraps
ModelT = TypeVar("ModelT", bound=Artifact)
GainT = TypeVar("GainT", bound=Artifact)


def lifted_update(u: FloatArray, e: FloatArray, L: FloatArray) -> FloatArray:
    """``u + L e`` with ``u``: ``(N, l)``, ``e``: ``(N, m)``, ``L``: ``(N*l, N*m)``; returns ``(N, l)``."""
    return u + (L @ e.reshape(-1)).reshape(u.shape)


def ptype_update(u: FloatArray, e: FloatArray, alpha: float) -> FloatArray:
    """``u(t) + alpha e(t+1)`` for ``t = 0..N-1``.

    ``e`` holds ``e(1..N)``, so row ``t`` of ``e`` is ``e(t+1)``: the error one step
    ahead, which the input at ``t`` changes first (relative degree one).  Needs
    ``l == m``.
    """
    return u + alpha * e


def butterworth(cutoff: float, order: int) -> FloatArray:
    """The digital Butterworth low-pass of ``order`` with cut-off ``cutoff`` (a fraction of Nyquist), in
    second-order sections (``scipy.signal.butter(..., output="sos")``: well conditioned at any cut-off)."""
    from scipy.signal import butter

    sos: FloatArray = butter(order, cutoff, output="sos")  # (scipy has no type information)
    return sos


def q_filter_matrix(N: int, cutoff: float, order: int) -> FloatArray:
    """The ``(N, N)`` matrix ``Q`` of the zero-phase Q-filter on a signal of ``N`` samples: ``Q @ s`` is
    ``scipy.signal.sosfiltfilt(sos, s)`` of :func:`butterworth` (forwards, then backwards, odd extension
    at each end of scipy's default length, shortened to ``N - 1`` for short signals).

    Away from the ends its frequency response is :func:`q_response`, real and non-negative (no phase
    shift); it passes a constant (the odd extension of a constant is that constant, and each pass starts
    in its steady state).  Near the ends it is not a contraction: ``||Q||_2`` is a little above 1
    (docs/robustness.md).
    """
    from scipy.signal import sosfiltfilt

    sos = butterworth(cutoff, order)
    padlen = 3 * (2 * len(sos) + 1 - min((sos[:, 2] == 0).sum(), (sos[:, 5] == 0).sum()))  # sosfiltfilt's default
    Q: FloatArray = sosfiltfilt(sos, np.eye(N), axis=0, padlen=min(padlen, N - 1))
    return Q


@overload
def q_response(omega: float, cutoff: float, order: int) -> float: ...
@overload
def q_response(omega: FloatArray, cutoff: float, order: int) -> FloatArray: ...
def q_response(omega: float | FloatArray, cutoff: float, order: int) -> float | FloatArray:
    """The response ``|H(e^{j omega})|^2`` the Q-filter claims at ``omega`` (radians per sample, ``0..pi``):
    the squared magnitude of :func:`butterworth`, ``1 / (1 + (tan(omega/2) / tan(pi cutoff / 2))^(2 order))``."""
    omega = np.asarray(omega, dtype=float)
    # (a float64 scalar for a number omega: numpy's ufuncs return scalars for 0-d arrays)
    response: float | FloatArray = 1.0 / (1.0 + (np.tan(omega / 2) / np.tan(np.pi * cutoff / 2)) ** (2 * order))
    return response


@dataclass(frozen=True)
class UpdateRule:
    """``u_{k+1} = u_k + a_k Q du_k`` (``target: update``) or ``Q (u_k + a_k du_k)`` (``target: input``), where
    ``du_k = u_{k+1} - u_k`` is the change the design asks for, ``Q`` the Q-filter matrix (None: no filter)
    and ``a_k`` :meth:`rate`."""

    learning_rate: float = 1.0
    decay_after: int | None = None
    Q: FloatArray | None = None
    target: str = "update"

    def rate(self, k: int) -> float:
        """``a_k`` for the update after trial ``k``: ``learning_rate`` up to ``decay_after``, then
        ``learning_rate * decay_after / k``."""
        if self.decay_after is None or k <= self.decay_after:
            return self.learning_rate
        return self.learning_rate * self.decay_after / k

    def apply(self, u: FloatArray, proposed: FloatArray, k: int) -> FloatArray:
        """The next input from ``u_k`` and the design's ``proposed`` ``u_{k+1}`` (both ``(N, l)``)."""
        a = self.rate(k)
        if self.Q is None:
            return proposed if a == 1.0 else u + a * (proposed - u)
        if self.target == "update":
            return u + a * (self.Q @ (proposed - u))
        return self.Q @ (proposed if a == 1.0 else u + a * (proposed - u))

    @property
    def lifted_form(self) -> bool:
        """Whether the update applied is ``u_k + L' e_k`` when the design's is ``u_k + L e_k``: always but for a
        Q-filter on the whole input (``target: input``, ``u_{k+1} = Q u_k + ...``)."""
        return self.Q is None or self.target == "update"

    def effective_gain(self, L: FloatArray, k: int, l: int) -> FloatArray | None:  # noqa: E741
        """The learning matrix of the update actually applied, ``a_k (Q kron I_l) L`` for a design whose own update
        is ``u + L e`` (``target: update``); None for ``target: input``, whose ``u_{k+1} = Q u_k + ...`` is not of that form."""
        if not self.lifted_form:
            return None
        a = self.rate(k)
        if self.Q is None:
            return L if a == 1.0 else a * L
        QL = np.kron(self.Q, np.eye(l)) @ L
        return a * QL


class QFilterSection(Protocol):
    """What :func:`update_rule` reads of the ``update.q_filter`` section (``pipeline.config.QFilterParams``)."""

    @property
    def cutoff(self) -> float | None: ...
    @property
    def order(self) -> int: ...
    @property
    def target(self) -> str: ...


class UpdateSection(Protocol):
    """What :func:`update_rule` reads of the ``update`` section (``pipeline.config.UpdateParams``)."""

    @property
    def learning_rate(self) -> float: ...
    @property
    def decay_after(self) -> int | None: ...
    @property
    def q_filter(self) -> QFilterSection: ...


def update_rule(params: UpdateSection, N: int) -> UpdateRule | None:
    """The :class:`UpdateRule` of the ``update`` parameter section (``learning_rate``, ``decay_after``,
    ``q_filter.cutoff/order/target``), None when it leaves every design's update as it is."""
    q = params.q_filter
    if params.learning_rate == 1.0 and params.decay_after is None and q.cutoff is None:
        return None
    Q = None
    if q.cutoff is not None:
        what = f"a cut-off whose filter passes a constant over N={N} samples: a higher cut-off or lower order"
        try:
            with np.errstate(all="ignore"):
                Q = q_filter_matrix(N, q.cutoff, q.order)
                dc = float(np.max(np.abs(Q @ np.ones(N) - 1.0)))
        except (np.linalg.LinAlgError, ValueError) as exc:  # a pole at 1 to working precision
            raise ParameterError(
                "update.q_filter.cutoff", f"{q.cutoff!r} with order {q.order}", f"{what} (scipy cannot build it: {exc})"
            ) from None
        if not (np.all(np.isfinite(Q)) and dc <= 1e-6):
            raise ParameterError(
                "update.q_filter.cutoff",
                f"{q.cutoff!r} with order {q.order}",
                f"{what} (this one is {dc:.3g} away from 1)",
            )
    return UpdateRule(learning_rate=params.learning_rate, decay_after=params.decay_after, Q=Q, target=q.target)


class RuledDesign(Generic[ModelT, GainT]):
    """A design whose next input is its own passed through an :class:`UpdateRule`; everything else is the design's."""

    def __init__(self, design: Design[ModelT, GainT], rule: UpdateRule) -> None:
        self.inner, self.rule = design, rule

    def __getattr__(self, name: str) -> object:
        # only for what __init__ did not set (never inner itself: copy and pickle ask first)
        if name in ("inner", "rule") or name.startswith("__"):
            raise AttributeError(name)
        return getattr(self.inner, name)

    def identify(self, history: Sequence[Trial], previous: ModelT | None) -> ModelT:
        return self.inner.identify(history, previous)

    def design(self, model: ModelT) -> GainT:
        return self.inner.design(model)

    def update(self, trial: Trial, gain: GainT) -> NextInput:
        proposed = self.inner.update(trial, gain)
        u = self.rule.apply(trial.u, proposed.u, trial.trial)
        return type(proposed)(trial=proposed.trial, u=u)


def with_update_rule(design: Design[ModelT, GainT], rule: UpdateRule | None) -> Design[ModelT, GainT]:
    """``design`` itself when ``rule`` is None, else the design with its update passed through ``rule``."""
    if rule is None:
        return design
    # a RuledDesign is a Design to its callers: identify, design and update of its own, everything else (name,
    # memory, restore, ...) the design's (__getattr__); it does not derive from Design, whose members (memory)
    # would hide the design's own
    return cast("Design[ModelT, GainT]", RuledDesign(design, rule))
