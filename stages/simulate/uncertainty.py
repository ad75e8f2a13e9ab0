"""What makes a simulated trial unlike the last: noise, disturbances, initial states, drift.

The paper's trials repeat exactly; a machine's do not.  :class:`Uncertainty` draws, for
trial ``k``, everything that differs from the noise-free trial, and :meth:`Uncertainty.run`
simulates it:

- ``x_k(0) = x0 + x0_std * N(0, I)`` (stream ``uncertainty.x0_std``, child ``[k]``);
- ``x(t+1) = f_k(x(t), u(t)) + w(t)`` with ``w = d_state + process_noise * N(0, I)`` (stream
  ``uncertainty.process_noise``, child ``[k]``), ``d_state`` the repeating state disturbance;
- the true output ``y(t) = h(x(t)) + d_out(t)``, ``d_out`` the repeating output disturbance;
- the measured output ``y(t) + v(t)``, ``v = output_noise * N(0, I)`` for ``t = 0..N`` (stream
  ``uncertainty.output_noise``, child ``[k]``);
- ``f_k``: the plant with its drifting coefficient scaled by ``1 + drift * k``
  (:meth:`stages.simulate.plants.Plant.drifted`).

The repeating disturbance is the same on every trial (drawn once, stream
``uncertainty.repeating_disturbance``, for ``signal: random``).  Each model draws from its own
stream, and trial ``k`` from child ``[k]`` of it, so that trial ``k`` of every design meets the
same noise (common random numbers), a resumed run draws what the uninterrupted one drew, and
turning one model on never changes another's draws.

The :class:`~stages.artifacts.Trial` a design sees holds the *measured* output and the error
against it (``e = r - y_measured``), and the plant's true linearisation; the
:class:`Realisation` beside it in the log (topic ``/uncertainty``) holds every draw and the
true output, from which analysis takes the error the design controls.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from stages._types import FloatArray
from stages.artifacts import Artifact, Trial, artifact
from stages.errors import ParameterError, PlantError
from stages.simulate.plants import Plant, plant_error

__all__ = [
    "DISTURBANCE_STREAM",
    "Realisation",
    "Uncertainty",
    "STREAMS",
    "from_params",
    "repeating_disturbance",
    "spread",
]

#: the per-trial streams of the models drawn afresh each trial (child ``[k]`` for trial ``k``)
STREAMS = {"x0": "uncertainty.x0_std", "w": "uncertainty.process_noise", "v": "uncertainty.output_noise"}
#: the stream of a ``signal: random`` repeating disturbance (drawn once)
DISTURBANCE_STREAM = "uncertainty.repeating_disturbance"


@artifact
class Realisation(Artifact):
    """The uncertainty of simulated trial ``trial`` as drawn, logged on ``/uncertainty`` before its ``/trial``.

    - ``x0``: the trial's initial state ``x_k(0)``, ``(n,)``.
    - ``w``: what was added to each state step, ``x(t+1) = f(x(t), u(t)) + w(t)``, ``(N, n)``: process
      noise plus a repeating state disturbance.
    - ``d``: the repeating output disturbance added to ``y(1..N)``, ``(N, m)``.
    - ``v``: the measurement noise on ``y(0..N)`` (row 0 is ``y(0)``), ``(N+1, m)``.
    - ``scale``: the factor ``1 + drift * k`` of the plant's drifting coefficient.
    - ``y0_true``, ``y_true``: the true output ``y(0)`` (``(m,)``) and ``y(1..N)`` (``(N, m)``),
      disturbance included, noise not: the trial's ``y`` is ``y_true + v[1:]``.

    A model that is off contributes zeros (``scale`` 1).
    """

    trial: int
    x0: FloatArray
    w: FloatArray
    d: FloatArray
    v: FloatArray
    scale: float
    y0_true: FloatArray
    y_true: FloatArray


def drifted_plant(plant: Plant, scale: float, k: int = 0) -> Plant:
    """``plant.drifted(scale)``, checked: a :class:`PlantError` of trial ``k`` when it raises or returns no
    plant of ``plant``'s ``n``, ``l``, ``m`` with ``step`` and ``output``."""
    try:
        new = plant.drifted(scale)
    except Exception as exc:
        raise plant_error(exc, k, 0, "drifted") from None
    dims = tuple(getattr(new, a, None) for a in ("n", "l", "m"))
    if dims != (plant.n, plant.l, plant.m) or not all(callable(getattr(new, f, None)) for f in ("step", "output")):
        raise PlantError(
            k,
            0,
            "drifted",
            f"returned {type(new).__name__}, not a plant with step(), output() and "
            f"(n, l, m) = {(plant.n, plant.l, plant.m)}",
        )
    return new


def spread(key: str, value: float | list[float], size: int, what: str) -> FloatArray:
    """A standard deviation per channel from one number or a list of ``size`` (``ParameterError`` naming ``key``)."""
    if isinstance(value, (list, tuple)):
        if len(value) != size:
            raise ParameterError(key, f"{len(value)} values", f"one number, or {size} values (one per {what})")
        return np.asarray(value, dtype=float)
    return np.full(size, float(value))


def repeating_disturbance(
    signal: str, size: float, period: float, N: int, channels: int, first: int, rng: Callable[[], np.random.Generator]
) -> FloatArray:
    """``d(t)`` for ``t = first .. first + N - 1`` on ``channels`` channels, ``(N, channels)``:
    ``size * sin(2 pi t / period)`` (``sine``) or ``size`` times standard normals from ``rng()`` (``random``)."""
    if signal == "sine":
        t = np.arange(first, first + N, dtype=float)
        return np.repeat((size * np.sin(2 * np.pi * t / period))[:, None], channels, axis=1)
    return size * rng().standard_normal((N, channels))


@dataclass(frozen=True)
class Uncertainty:
    """The uncertainty models of a run (see the module docstring); arrays are per channel.

    ``output_noise`` ``(m,)``, ``process_noise`` and ``x0_std`` ``(n,)``: standard deviations;
    ``d_state`` ``(N, n)`` and ``d_out`` ``(N, m)``: the repeating disturbance (zeros when off);
    ``drift``: per-trial fraction; ``trial_rng(name, k)``: child ``[k]`` of stream ``name``.
    """

    output_noise: FloatArray
    process_noise: FloatArray
    x0_std: FloatArray
    d_state: FloatArray
    d_out: FloatArray
    drift: float
    trial_rng: Callable[[str, int], np.random.Generator]

    def per_trial_streams(self) -> list[str]:
        """The names of the per-trial streams this uncertainty draws from (:data:`STREAMS` of the models on)."""
        spreads = {"x0": self.x0_std, "w": self.process_noise, "v": self.output_noise}
        return [STREAMS[what] for what, std in spreads.items() if np.any(std > 0)]

    def plant_scale(self, k: int) -> float:
        """The drift factor ``1 + drift * k`` of trial ``k``."""
        return 1.0 if self.drift == 0 else 1.0 + self.drift * k

    def plant(self, plant: Plant, k: int) -> tuple[Plant, float]:
        """The plant of trial ``k`` and its drift factor (:meth:`plant_scale`); what ``drifted`` raises, or a
        result that is not a plant of the same dimensions, is a :class:`~stages.errors.PlantError` of trial ``k``."""
        if self.drift == 0:
            return plant, 1.0
        scale = self.plant_scale(k)
        return drifted_plant(plant, scale, k), scale

    def draw(self, k: int, x0: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(x_k(0), w, v)`` of trial ``k`` (see :class:`Realisation`)."""
        N, n = self.d_state.shape
        m = self.d_out.shape[1]
        x0k = np.array(x0, dtype=float)
        if np.any(self.x0_std > 0):
            x0k = x0k + self.x0_std * self.trial_rng(STREAMS["x0"], k).standard_normal(n)
        w = self.d_state.copy()
        if np.any(self.process_noise > 0):
            w = w + self.process_noise * self.trial_rng(STREAMS["w"], k).standard_normal((N, n))
        v = np.zeros((N + 1, m))
        if np.any(self.output_noise > 0):
            v = self.output_noise * self.trial_rng(STREAMS["v"], k).standard_normal((N + 1, m))
        return x0k, w, v

    def run(
        self,
        simulate: Simulate,
        plant: Plant,
        u: FloatArray,
        x0: FloatArray,
        r: FloatArray,
        k: int,
        bound: float,
    ) -> tuple[Trial, Realisation]:
        """Simulate trial ``k`` under this uncertainty: the trial as measured, and its realisation.

        ``simulate`` is :func:`stages.simulate.simulate` (passed in: this module sits below it).
        """
        plant_k, scale = self.plant(plant, k)
        x0k, w, v = self.draw(k, x0)
        true = simulate(plant_k, u, x0k, r, k, bound, w=w, d=self.d_out)
        y0, y = true.y0 + v[0], true.y + v[1:]
        measured = dataclasses.replace(true, y0=y0, y=y, e=true.r - y)
        realisation = Realisation(trial=k, x0=x0k, w=w, d=self.d_out, v=v, scale=scale, y0_true=true.y0, y_true=true.y)
        return measured, realisation


class Simulate(Protocol):
    """The signature of :func:`stages.simulate.simulate`, which :meth:`Uncertainty.run` is given."""

    def __call__(
        self,
        plant: Plant,
        u: FloatArray,
        x0: FloatArray,
        r: FloatArray,
        trial: int,
        bound: float = ...,
        w: FloatArray | None = None,
        d: FloatArray | None = None,
    ) -> Trial: ...


class DisturbanceSection(Protocol):
    """What :func:`from_params` reads of ``uncertainty.repeating_disturbance``
    (``pipeline.config.RepeatingDisturbanceParams``)."""

    @property
    def size(self) -> float: ...
    @property
    def to(self) -> str: ...
    @property
    def signal(self) -> str: ...
    @property
    def period(self) -> float: ...


class UncertaintySection(Protocol):
    """What :func:`from_params` reads of the ``uncertainty`` section (``pipeline.config.UncertaintyParams``)."""

    @property
    def output_noise(self) -> float | list[float]: ...
    @property
    def process_noise(self) -> float | list[float]: ...
    @property
    def x0_std(self) -> float | list[float]: ...
    @property
    def repeating_disturbance(self) -> DisturbanceSection: ...
    @property
    def drift(self) -> float: ...
    @property
    def active(self) -> bool: ...


def from_params(
    params: UncertaintySection,
    N: int,
    n: int,
    m: int,
    rng: Callable[[str], np.random.Generator],
    child: Callable[[str, int], np.random.Generator],
) -> Uncertainty | None:
    """The :class:`Uncertainty` of an ``uncertainty`` parameter section (``output_noise``, ``process_noise``,
    ``x0_std``: a number or one per channel; ``repeating_disturbance``: ``size``, ``to``, ``signal``,
    ``period``; ``drift``) for trials of ``N`` samples of a plant with ``n`` states and ``m`` outputs;
    None when every model is off (``params.active`` false).  ``rng(name)`` is the run's stream ``name``,
    ``child(name, k)`` its child ``[k]``.  A list of the wrong length is a :class:`ParameterError` naming its
    key, whether its model is on or off."""
    output_noise = spread("uncertainty.output_noise", params.output_noise, m, "output channel")
    process_noise = spread("uncertainty.process_noise", params.process_noise, n, "state")
    x0_std = spread("uncertainty.x0_std", params.x0_std, n, "state")
    if not params.active:
        return None
    rd = params.repeating_disturbance
    d_state, d_out = np.zeros((N, n)), np.zeros((N, m))
    if rd.size > 0:
        if rd.to == "output":
            d_out = repeating_disturbance(rd.signal, rd.size, rd.period, N, m, 1, lambda: rng(DISTURBANCE_STREAM))
        else:
            d_state = repeating_disturbance(rd.signal, rd.size, rd.period, N, n, 0, lambda: rng(DISTURBANCE_STREAM))
    return Uncertainty(
        output_noise=output_noise,
        process_noise=process_noise,
        x0_std=x0_std,
        d_state=d_state,
        d_out=d_out,
        drift=float(params.drift),
        trial_rng=child,
    )
