"""The case a run solves, resolved from its configuration before anything is written: the plant,
the reference, the initial state and input, the random streams and the built designs."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline import config as cfg
from pipeline.errors import ConfigError
from pipeline.resources import refuse_beyond_memory
from pipeline.seeds import Streams
from stages.errors import ParameterError, PlantError
from stages.laws import DESIGNS, Design, Setup
from stages.laws.base import refuse_bad_range
from stages.measure import ExternalPlant
from stages.simulate import Plant, Uncertainty, resolve_plant, resolve_reference, vector
from stages.simulate.uncertainty import drifted_plant, from_params
from stages.update import update_rule, with_update_rule


@dataclass
class Case:
    """Everything a run needs, resolved and validated."""

    config: Any
    #: the simulated plant, or a campaign's :class:`~stages.measure.ExternalPlant` (its dimensions only)
    plant: Plant | ExternalPlant
    r: np.ndarray
    x0: np.ndarray
    u0: np.ndarray
    designs: dict[str, Design]
    streams: Streams
    #: the uncertainty models of a simulated run (``uncertainty.*``), None when all are off
    uncertainty: Uncertainty | None = None


def prepare(config) -> Case:
    """Resolve and check the whole configuration; raises :class:`ConfigError`."""
    try:
        return _prepare(config)
    except ParameterError as exc:
        raise ConfigError(str(exc)) from None


def _prepare(config) -> Case:
    external = config.plant.name == cfg.EXTERNAL
    plant: Plant | ExternalPlant
    simulated: Plant | None = None  # the plant when it is simulated
    if external:  # a campaign on a machine: only the declared dimensions (pipeline.execution.recording)
        plant = ExternalPlant(n=config.plant.n, l=config.plant.l, m=config.plant.m)
    else:
        plant = simulated = resolve_plant(config.plant.name)
    N, n, l, m = config.N, plant.n, plant.l, plant.m
    refuse_beyond_memory(config, n, l, m)
    r = resolve_reference(config.reference.name, N, m)
    if config.plant.x0 is None:
        x0 = np.zeros(n)
    else:
        x0 = np.asarray(config.plant.x0, dtype=float)
        if x0.shape != (n,):
            raise ParameterError("plant.x0", f"{len(x0)} values", f"{n} values (the plant's state dimension n)")
    streams = Streams(config.seed, config.spawn_key)
    ii = config.initial_input
    if ii.file is not None:
        u0 = cfg.load_array("initial_input.file", ii.file)
        if u0.ndim == 1 and l == 1:
            u0 = u0[:, None]
        if u0.shape != (N, l):
            raise ParameterError(
                "initial_input.file", f"{ii.file!r} of shape {u0.shape}", f"shape ({N},) or ({N}, {l}) for N={N}, l={l}"
            )
    else:
        refuse_bad_range("initial_input.low", ii.low, "initial_input.high", ii.high)
        u0 = streams("initial_input").uniform(ii.low, ii.high, size=(N, l))
    if simulated is not None:
        refuse_misdeclared_plant(simulated, config.plant.name, x0, u0[0])
    setup = Setup(N=N, n=n, l=l, m=m, x0=x0, rng=streams, load_array=cfg.load_array)
    rule = update_rule(config.update, N)
    designs = {
        name: with_update_rule(DESIGNS[name].build(getattr(config, name), setup), rule) for name in config.designs
    }
    uncertainty = None if simulated is None else build_uncertainty(config, simulated, streams, x0)
    return Case(
        config=config, plant=plant, r=r, x0=x0, u0=u0, designs=designs, streams=streams, uncertainty=uncertainty
    )


def build_uncertainty(config, plant: Plant, streams: Streams, x0: np.ndarray | None = None) -> Uncertainty | None:
    """The :class:`~stages.simulate.Uncertainty` of ``config.uncertainty`` (None when every model is off), its
    per-trial streams recorded in ``streams.used``; :class:`ParameterError` naming the key of a list of the
    wrong length or of a drift the plant cannot do."""
    unc = config.uncertainty
    x0 = np.zeros(plant.n) if x0 is None else x0
    built = from_params(unc, config.N, plant.n, plant.m, streams, streams.child)  # checks the lists' lengths, on or off
    if built is None:
        return None
    if unc.drift != 0:
        if (
            getattr(plant, "drift_parameter", None) is None
            and getattr(type(plant), "drifted", Plant.drifted) is Plant.drifted
        ):
            raise ParameterError(
                "uncertainty.drift",
                repr(unc.drift),
                f"0 for plant {config.plant.name!r}, which declares no drift_parameter (docs/robustness.md)",
            )
        last = 1.0 + unc.drift * (config.trials - 1)
        if not last > 0:
            raise ParameterError(
                "uncertainty.drift",
                repr(unc.drift),
                f"a drift that keeps the factor 1 + drift * k positive up to trial {config.trials - 1} (it reaches {last:g})",
            )
        try:  # the plant of the last trial, once, before anything is written
            refuse_misdeclared_plant(
                drifted_plant(plant, last, config.trials - 1), config.plant.name, x0, np.zeros(plant.l)
            )
        except (PlantError, ParameterError) as exc:
            raise ParameterError(
                "uncertainty.drift",
                repr(unc.drift),
                f"a drift plant {config.plant.name!r} can do: its drifted({last:g}) fails ({exc})",
            ) from None
    for name in built.per_trial_streams():  # recorded in the manifest before any trial draws from them
        streams.child_key(name)
    return built


def refuse_misdeclared_plant(plant: Plant, name: str, x0: np.ndarray, u: np.ndarray) -> None:
    """Call the plant once and check the shapes it returns against its declared n, m."""
    for method, args, size in (("step", (x0, u), plant.n), ("output", (x0,), plant.m)):
        try:
            with np.errstate(all="ignore"):
                value = getattr(plant, method)(*args)
        except Exception as exc:  # a user plant failing on its first call is a parameter problem
            raise ParameterError(
                "plant.name", f"{name!r} whose {method}() raised {type(exc).__name__}: {exc}", "a working plant"
            ) from None
        shape = np.shape(value) if isinstance(value, np.ndarray) else None
        if shape is not None and shape != (size,):
            raise ParameterError("plant.name", f"{name!r} whose {method}() returns shape {shape}", f"shape ({size},)")
        try:
            vector(value, (size,), 0, 0, method)
        except PlantError as exc:
            raise ParameterError(
                "plant.name", f"{name!r} whose {method}() {exc.what}", f"real numbers of shape ({size},)"
            ) from None
