"""What every ILC design supplies, and what it may know of the case.

A design is one module of :mod:`stages.laws` that defines

- a pydantic model of its ``params.yaml`` section (``Params``),
- its artifact types (model and gain), and
- a :class:`Design` subclass with ``identify``, ``design`` and ``update``,
- optionally, for analysis from the log, ``lifted`` (the lifted matrices ``G_k``
  and ``L_k`` its artifacts stand for) and ``predict`` (its model's output for
  a given input), which are pure functions of logged artifacts,

and registers a :class:`DesignSpec` in :data:`stages.laws.DESIGNS`.  Adding a
design means adding one module and one line there; nothing else changes.

:func:`step` is the one sequence of a design's stages on a trial (identify -> design ->
update, with :meth:`Design.window` choosing the trials identify sees): the trial loop, the
recording of a measured trial and the replay of a run all go through it or its window.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Annotated, Generic, NamedTuple, TypeVar, cast

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from stages._types import FloatArray
from stages.artifacts import Artifact, NextInput, Trial
from stages.errors import ParameterError

#: a float parameter that must be finite (no ``inf``, ``nan``): the one definition used by
#: every design's ``Params`` and by :mod:`pipeline.config`
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]


class Params(BaseModel):
    """Base of a design's parameter section: unknown keys are errors, values are strict."""

    #: no float may be inf or NaN (the manifest, strict JSON, could not record it): a limit
    #: such as ``poilc.max_condition`` is a finite number, ``1e300`` for practically none
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)


@dataclass(frozen=True)
class Setup:
    """What a design may know when it is built.

    ``N``, ``n``, ``l``, ``m``: trial length and plant dimensions; ``x0``: initial
    state; ``rng(name)``: the independent random stream of that name;
    ``load_array(key, path)``: reads a ``.npy``/``.csv`` array named by parameter
    ``key`` (the runner's, so that designs do no I/O themselves).
    """

    N: int
    n: int
    l: int  # noqa: E741
    m: int
    x0: FloatArray
    rng: Callable[[str], np.random.Generator]
    load_array: Callable[[str, str], FloatArray]


#: what :meth:`Design.window` chooses from: trials, or records that hold them
ItemT = TypeVar("ItemT")

#: a design's parameter section, model artifact and gain artifact (the type parameters of
#: :class:`Design` and :class:`DesignSpec`)
ParamsT = TypeVar("ParamsT", bound=Params)
ModelT = TypeVar("ModelT", bound=Artifact)
GainT = TypeVar("GainT", bound=Artifact)


class Design(ABC, Generic[ModelT, GainT]):
    """One ILC law: its identify, design and update stages, on its model type ``ModelT`` and gain type ``GainT``."""

    name: str

    @property
    def memory(self) -> int | None:
        """How many of the latest trials ``identify`` needs in ``history`` (None: all of them); 1 unless a
        design says otherwise (a class attribute, or a property of its parameters)."""
        return 1

    def window(self, trials: Sequence[ItemT]) -> list[ItemT]:
        """The last :attr:`memory` of ``trials`` (all of them when it is None): the data-window rule, the
        one place it is written.  ``trials`` are in trial order, of any kind (trials, log records)."""
        memory = self.memory
        items = list(trials)
        if memory is None:
            return items
        if memory < 1:
            raise ValueError(f"design {self.name!r}: memory {memory}, not a positive number of trials")
        return items[max(0, len(items) - memory) :]

    @abstractmethod
    def identify(self, history: Sequence[Trial], previous: ModelT | None) -> ModelT:
        """The model after trial ``history[-1].trial``; ``previous`` is the last model (or None)."""

    @abstractmethod
    def design(self, model: ModelT) -> GainT:
        """The learning gain designed from ``model``."""

    @abstractmethod
    def update(self, trial: Trial, gain: GainT) -> NextInput:
        """The next input from the trial's input and error and the gain."""

    def restore(self, model: ModelT, logged: GainT) -> tuple[GainT, dict[str, float]]:
        """The full gain of a trial whose ``logged`` gain is digest-only (:meth:`Artifact.digest_only`):
        the design stage on ``model`` again, by default; a design may take from ``logged`` what
        needs no recomputing to check the digests (POILC: its Riccati residual).  With it, the
        per-trial analysis columns (``metrics.parquet`` names) the design computed on the way
        (POILC: norms from its decomposition), ``{}`` by default."""
        return self.design(model), {}


#: the stages :func:`step` runs, in order, by the names it reports them under
STAGES = ("identify", "design", "update")


class Step(NamedTuple, Generic[ModelT, GainT]):
    """What one :func:`step` made: the model after the trial, the gain designed from it, the next input."""

    model: ModelT
    gain: GainT
    input: NextInput


#: ``on_stage(stage, artifact)``: called by :func:`step` with each stage's name and artifact as soon as it
#: is made, before the next stage starts (the trial loop logs and times each stage there)
OnStage = Callable[[str, Artifact], None]


def step(
    design: Design[ModelT, GainT],
    history: Sequence[Trial],
    previous: ModelT | None,
    trial: Trial,
    on_stage: OnStage | None = None,
) -> Step[ModelT, GainT]:
    """Identify, design and update on ``trial``: the one place the stages are sequenced.

    ``history`` holds the trials before ``trial`` (as many as there are: :meth:`Design.window` keeps
    those the design's ``identify`` needs), ``previous`` the model after the trial before (None for
    the first).  Each artifact is given to ``on_stage`` when it is made.  A stage's exception
    propagates unchanged; the stage that raised is the first of :data:`STAGES` not yet reported."""
    model = design.identify(design.window([*history, trial]), previous)
    if on_stage is not None:
        on_stage("identify", model)
    gain = design.design(model)
    if on_stage is not None:
        on_stage("design", gain)
    nxt = design.update(trial, gain)
    if on_stage is not None:
        on_stage("update", nxt)
    return Step(model, gain, nxt)


#: ``lifted(trial, model, gain) -> (G, L)``: the design's lifted model ``G_k``
#: (``(N*m, N*l)``, None when it has none) and learning matrix ``L_k``
#: (``(N*l, N*m)``) such that its update on ``trial`` is ``u_{k+1} = u_k + L_k e_k``
LiftedHook = Callable[[Trial, ModelT, GainT], tuple[FloatArray | None, FloatArray]]
#: ``predict(model, gain, previous, u) -> y``: the model's output ``y(1..N)``,
#: ``(N, m)``, for the input ``u`` (``(N, l)``); ``previous`` is the trial before
#: the predicted one (None for trial 0).  Returns None when the model cannot
#: predict (e.g. a data model of trial differences with no previous trial).
PredictHook = Callable[[ModelT, GainT, Trial | None, FloatArray], FloatArray | None]
#: ``footprint(params, dims) -> [(keys, what, elements), ...]``: the float64 arrays the design
#: certainly holds at once during a trial (a lower bound of its memory), each with the parameter
#: keys that size it (``"N"``, ``"ddpilc.n_p"``) and what it is; pure arithmetic on Python ints,
#: so that a configuration too large for the machine is refused before anything is allocated
FootprintHook = Callable[[ParamsT, "Dims"], list[tuple[str, str, int]]]


@dataclass(frozen=True)
class Dims:
    """The sizes a footprint depends on: ``N``, the plant's ``n``, ``l``, ``m`` and the ``trials`` per design."""

    N: int
    n: int
    l: int  # noqa: E741
    m: int
    trials: int


@dataclass(frozen=True)
class DesignSpec(Generic[ParamsT, ModelT, GainT]):
    """A registered design: its name, parameter model, builder, artifact types and analysis hooks.

    Typed by the design's own parameter, model and gain classes; :func:`registered` is the entry of
    :data:`stages.laws.DESIGNS` it makes."""

    name: str
    params: type[ParamsT]
    build: Callable[[ParamsT, Setup], Design[ModelT, GainT]]
    model: type[ModelT]
    gain: type[GainT]
    summary: str
    lifted: LiftedHook[ModelT, GainT] | None = None
    predict: PredictHook[ModelT, GainT] | None = None
    footprint: FootprintHook[ParamsT] | None = None


#: an entry of the registry :data:`stages.laws.DESIGNS`: a :class:`DesignSpec` typed by the base classes
RegisteredSpec = DesignSpec[Params, Artifact, Artifact]


def registered(spec: DesignSpec[ParamsT, ModelT, GainT]) -> RegisteredSpec:
    """``spec`` itself, typed as an entry of the registry, which holds the designs side by side.

    Each design pairs its own classes with functions of them (POILC's ``lifted`` takes a
    ``KoopmanModel``), a pairing the registry's one value type cannot state: the entry is typed by
    :class:`Params` and :class:`~stages.artifacts.Artifact`, and its callers keep the pairing, as
    they do: they give a spec's functions only the section its ``params`` parsed and the artifacts
    its own design made or its ``model`` and ``gain`` classes decoded."""
    return cast(RegisteredSpec, spec)


def refuse_bad_range(low_key: str, low: float, high_key: str, high: float) -> None:
    """Refuse a range ``[low, high)`` to draw from (``initial_input``, ``poilc.lifting.centers_*``) that is
    empty or whose width ``high - low`` overflows: :class:`ParameterError` naming ``high_key``."""
    if not low < high:
        raise ParameterError(high_key, repr(high), f"a value above {low_key}={low}")
    if not np.isfinite(high - low):
        width = f"{high_key.rpartition('.')[2]} - {low_key.rpartition('.')[2]}"
        raise ParameterError(
            high_key,
            f"{high!r} with {low_key}={low!r}",
            f"a range {width} below {np.finfo(float).max:.4g}, the largest float",
        )


def single_input_output(name: str, setup: Setup) -> None:
    """Refuse plants with more than one input or output (data-driven SISO laws)."""
    if setup.l != 1 or setup.m != 1:
        raise ParameterError(
            "plant.name",
            f"a plant with l={setup.l} inputs and m={setup.m} outputs",
            f"a single-input single-output plant for design {name!r}",
        )
