"""Configuration: one typed source (``params.yaml``), overridable from the command line.

Precedence, lowest first: the defaults of the models below (which ``params.yaml``
repeats, so that it documents them), the file given by ``--params`` (or
``./params.yaml``), then each ``--set KEY=VALUE`` in order.  Values given with
``--set`` are parsed as YAML (``--set trials=5``, ``--set designs=[poilc]``,
``--set poilc.Q=2.0``).  Unknown keys, wrong types and out-of-range values are
:class:`~pipeline.errors.ConfigError` naming the dotted key, the value found and
what was expected.

Each design's section (``poilc``, ``ptype``, ...) is that design's own ``Params``
model from :data:`stages.laws.DESIGNS`.
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model, field_validator, model_validator

from pipeline.errors import ConfigError
from stages.laws import DESIGNS
from stages.laws.base import FiniteFloat

if TYPE_CHECKING:
    from pydantic_core import ErrorDetails

DEFAULT_PARAMS = Path("params.yaml")


class _DuplicateKey(yaml.constructor.ConstructorError):
    """A mapping in YAML text has the same key twice (YAML forbids it; PyYAML would keep the last)."""


class _Alias(yaml.composer.ComposerError):
    """YAML text uses an alias (``*name``), which parameters do not read (see :class:`_Loader`)."""


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader, reading ``1e-6`` as a float as YAML 1.2 does (1.1 reads a string),
    refusing a key given twice in one mapping (:class:`_DuplicateKey`, naming the key and both
    lines), and refusing aliases (``*name``): an alias of its own anchor is a structure without end,
    and nested aliases grow exponentially ("billion laughs") in everything that reads the values."""

    def compose_node(self, parent, index):
        if self.check_event(yaml.events.AliasEvent):
            event = self.peek_event()
            raise _Alias(
                None,
                None,
                f"an alias (*{event.anchor}): anchors and aliases are not read in parameters; write the value out",
                event.start_mark,
            )
        return super().compose_node(parent, index)

    def construct_document(self, node):
        _refuse_duplicate_keys(node, ())
        return super().construct_document(node)

    def construct_yaml_int(self, node):
        try:
            return super().construct_yaml_int(node)
        except ValueError:  # Python refuses to read an integer of more than 4300 digits
            raise yaml.constructor.ConstructorError(
                None, None, f"an integer of {len(node.value)} characters is too long to read", node.start_mark
            ) from None


_Loader.add_constructor("tag:yaml.org,2002:int", _Loader.construct_yaml_int)


def _refuse_duplicate_keys(node, path: tuple) -> None:
    """Walk the composed YAML tree; a key twice in one mapping is a :class:`_DuplicateKey`."""
    if isinstance(node, yaml.MappingNode):
        seen: dict = {}
        for key, value in node.value:
            name = key.value if isinstance(key, yaml.ScalarNode) else None
            if name is not None and key.tag != "tag:yaml.org,2002:merge":
                if name in seen:
                    dotted = ".".join((*path, str(name)))
                    first = seen[name]
                    raise _DuplicateKey(
                        None,
                        None,
                        f"key {dotted!r} given twice (line {first.line + 1}, column {first.column + 1} and line "
                        f"{key.start_mark.line + 1}, column {key.start_mark.column + 1})",
                        key.start_mark,
                    )
                seen[name] = key.start_mark
            _refuse_duplicate_keys(value, (*path, str(name)))
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _refuse_duplicate_keys(item, (*path[:-1], f"{path[-1]}[{i}]") if path else (f"[{i}]",))


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+][0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


#: the deepest nesting of lists and mappings read from a parameter file, a ``--set`` value, a manifest or
#: a sweep record: the parameters nest five levels; deeper data would exhaust Python's recursion limit in
#: the parsers and validators that read it, whose RecursionError is no message for a user
MAX_NESTING = 64


def nesting_problem(data: Any, limit: int = MAX_NESTING) -> str | None:
    """Why ``data`` (decoded YAML or JSON) nests lists and mappings deeper than ``limit``, or None;
    counted without recursion."""
    stack = [(data, 1)]
    while stack:
        node, depth = stack.pop()
        if isinstance(node, dict | list):
            if depth > limit:
                return f"nested more than {limit} levels deep (lists and mappings)"
            stack.extend((child, depth + 1) for child in (node.values() if isinstance(node, dict) else node))
    return None


def parse_yaml(text: str):
    """Parse YAML text with :class:`_Loader`."""
    return yaml.load(text, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass


def is_dotted_key(key: str) -> bool:
    """Whether ``key`` is a dotted parameter key (``trials``, ``poilc.lifting.sigma``)."""
    return bool(key) and all(part.isidentifier() for part in key.split("."))


class Section(BaseModel):
    #: no float may be inf or NaN: the manifest (strict JSON) could not record it
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)


#: ``plant.name`` of a plant the pipeline does not simulate: its trials are measured on a machine and
#: recorded one at a time (``python -m pipeline record``, :mod:`pipeline.execution.recording`)
EXTERNAL = "external"


class PlantParams(Section):
    """``plant.*``: ``name`` (registry key, ``module:attribute``, or ``external`` for a machine whose
    trials are measured), ``x0`` (default zeros), ``bound`` on ``max |x(t)|`` and ``max |y(t)|``
    beyond which a trial has diverged; for ``external`` only, the declared channel counts ``n``
    (measured states, may be 0), ``l`` (inputs), ``m`` (outputs), and ``dt``, the sample period in
    seconds (the time grid a ROS 2 bag is resampled onto)."""

    name: str = "case_study"
    x0: list[FiniteFloat] | None = None
    bound: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 1e6
    n: Annotated[int, Field(ge=0)] | None = None
    l: Annotated[int, Field(ge=1)] | None = None  # noqa: E741
    m: Annotated[int, Field(ge=1)] | None = None
    dt: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 1.0

    @model_validator(mode="after")
    def _dimensions_of_external_only(self) -> PlantParams:
        given = [key for key in ("n", "l", "m") if getattr(self, key) is not None]
        if self.name == EXTERNAL:
            missing = [key for key in ("n", "l", "m") if getattr(self, key) is None]
            if missing:
                raise ValueError(
                    f"plant.name: external needs the declared channel counts; set "
                    f"{', '.join('plant.' + k for k in missing)} (n may be 0: no measured state)"
                )
        elif given:
            raise ValueError(
                f"{', '.join('plant.' + k for k in given)}: declared only for plant.name: external "
                f"(plant {self.name!r} declares its own dimensions); remove them"
            )
        return self


class SignalSource(Section):
    """Where one measured signal is in a ROS 2 bag: the ``topic`` and the ``field`` path in its message
    (attribute names and indices, e.g. ``data``, ``position``, ``position[1]``, ``position[0:2]``):
    a number or an array of numbers, one per channel."""

    topic: Annotated[str, Field(min_length=1)]
    field: Annotated[str, Field(min_length=1)]

    @field_validator("field")
    @classmethod
    def _field_path(cls, value: str) -> str:
        if not FIELD_PATH.fullmatch(value):
            raise ValueError(
                f"{value!r} is not a field path: attribute names separated by dots, each optionally "
                "indexed [i] or sliced [i:j], e.g. data, position[1], position[0:2]"
            )
        return value


#: a field path in a ROS 2 message (``position``, ``position[1]``, ``position[0:2]``, ``points[0].x``)
FIELD_PATH = re.compile(r"[A-Za-z_]\w*(\[\d*(:\d*)?\])?(\.[A-Za-z_]\w*(\[\d*(:\d*)?\])?)*")


class MeasurementParams(Section):
    """``measurement.*``: how ``record`` reads a measured trial of ``plant.name: external`` from a ROS 2
    bag (a CSV names its columns itself; see ``docs/rig.md``).

    ``y`` (required for a bag), ``x`` (when states are measured, ``plant.n > 0``) and ``u`` (the
    applied input, optional) are :class:`SignalSource`.  ``start``: sample 0 is the first message of
    ``u`` (``input``) or ``start_time`` seconds on the bag's clock (``time``).  ``clock``: the one
    clock all the signals of a trial are timed by: the messages' ``header.stamp`` (``header``; a
    signal without a header is refused), the bag's receive time (``log``), or (``auto``) the header
    stamps when every signal read has a header and the log times of all of them otherwise.  Never a
    mix: the log time lags the stamp by the recording delay, so signals on two clocks would be
    shifted against each other (on ``log`` they all carry the delay, the same for the topics of one
    recorder).  ``max_gap``: the longest gap between two messages a sample may be interpolated
    across, in sample periods.  ``u_tolerance``: a measured applied input must equal the logged one
    to ``u_tolerance * max(1, |u|)``, else the trial is refused."""

    y: SignalSource | None = None
    x: SignalSource | None = None
    u: SignalSource | None = None
    start: Literal["input", "time"] = "input"
    start_time: FiniteFloat | None = None
    clock: Literal["auto", "header", "log"] = "auto"
    max_gap: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 2.5
    u_tolerance: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 1e-6

    @model_validator(mode="after")
    def _start_time_with_time(self) -> MeasurementParams:
        if self.start == "time" and self.start_time is None:
            raise ValueError("measurement.start: time needs measurement.start_time (seconds on the bag's clock)")
        return self


class ReferenceParams(Section):
    """``reference.*``: ``name`` (registry key or ``module:attribute``)."""

    name: str = "case_study"


class InitialInputParams(Section):
    """``initial_input.*``: ``file`` (``.npy``/``.csv``, shape ``(N,)`` or ``(N, l)``), or
    ``u_0 ~ U[low, high]`` drawn from the ``initial_input`` stream when no file is given."""

    file: str | None = None
    low: FiniteFloat = -0.5
    high: FiniteFloat = 0.5


#: a standard deviation: one number for every channel, or one per channel
Spread = Annotated[float, Field(ge=0, allow_inf_nan=False)] | list[Annotated[float, Field(ge=0, allow_inf_nan=False)]]


class RepeatingDisturbanceParams(Section):
    """``uncertainty.repeating_disturbance.*``: a disturbance ``d(t)``, the same on every trial, added to
    the plant's output (``to: output``, ``y(t) = h(x(t)) + d(t)``) or state (``to: state``,
    ``x(t+1) = f(x(t), u(t)) + d(t)``).  ``signal: sine`` is ``size * sin(2 pi t / period)`` on every
    channel (``t = 1..N`` for the output, ``0..N-1`` for the state); ``signal: random`` is ``size`` times
    standard normal numbers, drawn once from the stream ``uncertainty.repeating_disturbance``.
    ``size: 0`` is off.  A number given for the whole key is its ``size``."""

    size: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.0
    to: Literal["output", "state"] = "output"
    signal: Literal["sine", "random"] = "sine"
    period: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 20.0


class UncertaintyParams(Section):
    """``uncertainty.*``: what makes a simulated trial unlike the last (docs/robustness.md); every model is
    off by default, and a run with all of them off is the noise-free run, bit for bit.

    ``output_noise``: the standard deviation of Gaussian noise on the measured output ``y(0..N)`` (a number,
    or one per output channel), fresh each trial: the designs see the noisy output, ``rmse`` is against
    the true one.  ``repeating_disturbance``: see :class:`RepeatingDisturbanceParams`.  ``process_noise``:
    the standard deviation of a Gaussian ``w(t)`` added to every state step, fresh each trial (a number or
    one per state).  ``x0_std``: ``x_k(0) = plant.x0 + x0_std * N(0, I)``, fresh each trial.  ``drift``:
    the plant's drifting coefficient (its ``drift_parameter``) is scaled by ``1 + drift * k`` on trial
    ``k``.  Trial ``k``'s draws come from the child ``[k]`` of the model's named stream, the same for
    every design (common random numbers)."""

    output_noise: Spread = 0.0
    repeating_disturbance: RepeatingDisturbanceParams = RepeatingDisturbanceParams()
    process_noise: Spread = 0.0
    x0_std: Spread = 0.0
    drift: FiniteFloat = 0.0

    @field_validator("repeating_disturbance", mode="before")
    @classmethod
    def _size_alone(cls, value):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return {"size": float(value)}
        return value

    @property
    def active(self) -> bool:
        """Whether any model is on (a trial then logs its realisation on ``/uncertainty``)."""

        def on(spread) -> bool:
            return any(v > 0 for v in spread) if isinstance(spread, list) else spread > 0

        return (
            on(self.output_noise)
            or self.repeating_disturbance.size > 0
            or on(self.process_noise)
            or on(self.x0_std)
            or self.drift != 0
        )


class QFilterParams(Section):
    """``update.q_filter.*``: a zero-phase low-pass Q-filter on every design's input: a Butterworth filter
    of ``order`` with cut-off ``cutoff`` (a fraction of the Nyquist frequency, ``0 < cutoff < 1``) run
    forwards and backwards (``scipy.signal.filtfilt``, odd extension at the ends), so its response is
    ``|H(e^jw)|^2``, real and non-negative: no phase shift.  ``target: update`` filters the change the design
    asks for (``u_{k+1} = u_k + a_k Q du_k``); ``target: input`` filters the whole next input, the textbook
    robust form (``u_{k+1} = Q (u_k + a_k du_k)``).  ``cutoff: null`` is off."""

    cutoff: Annotated[float, Field(gt=0, lt=1, allow_inf_nan=False)] | None = None
    order: Annotated[int, Field(ge=1, le=8)] = 2
    target: Literal["update", "input"] = "update"


class UpdateParams(Section):
    """``update.*``: what the update stage does to every design's next input (docs/robustness.md).

    The design asks for ``du_k = u_{k+1} - u_k``; the input applied next is ``u_k + a_k Q du_k`` (or
    ``Q (u_k + a_k du_k)``, see :class:`QFilterParams`), with the learning rate ``a_k =
    learning_rate`` up to trial ``decay_after`` and ``learning_rate * decay_after / k`` from then on
    (a harmonic decay: the sum of the ``a_k`` diverges, so learning never stops, the sum of their
    squares does not, so noise stops accumulating).  The defaults (``1``, ``null``, no filter) leave every
    design's update as it is, bit for bit."""

    learning_rate: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 1.0
    decay_after: Annotated[int, Field(ge=1)] | None = None
    q_filter: QFilterParams = QFilterParams()


class AnalysisParams(Section):
    """``analysis.*``: ``horizon``, the longest span (in trials) whose products the bound checks
    (conditions 42 and 50) compute exactly; longer spans are bounded above by a sub-multiplicative
    chain of exact blocks (:func:`pipeline.analysis.spans.chain_bound`), and the report's row says
    which.  The default keeps the case study's 100 trials exact (docs/performance.md, section 7)."""

    horizon: Annotated[int, Field(ge=1)] = 100


class CommonParams(Section):
    seed: Annotated[int, Field(ge=0)] = 0
    #: the run's place below the root ``seed``: ``[]`` for a single run, ``[i]`` for seed ``i`` of a sweep
    spawn_key: list[Annotated[int, Field(ge=0)]] = []
    trials: Annotated[int, Field(ge=1)] = 100
    N: Annotated[int, Field(ge=2)] = 50
    designs: list[str] = ["poilc", "ptype", "ddoilc", "ddpilc"]
    out: Annotated[str, Field(min_length=1, pattern=r"\S")] = "data/runs/paper"  # never empty: "" is not "."
    plant: PlantParams = PlantParams()
    reference: ReferenceParams = ReferenceParams()
    initial_input: InitialInputParams = InitialInputParams()
    measurement: MeasurementParams = MeasurementParams()
    uncertainty: UncertaintyParams = UncertaintyParams()
    update: UpdateParams = UpdateParams()
    analysis: AnalysisParams = AnalysisParams()

    @model_validator(mode="after")
    def _measured_states_declared(self):
        if self.measurement.x is not None and self.plant.name == EXTERNAL and self.plant.n == 0:
            raise ValueError("measurement.x: set, but plant.n = 0 declares no measured state; remove it or set plant.n")
        if self.plant.name == EXTERNAL and self.uncertainty.active:
            raise ValueError(
                "uncertainty.*: simulated uncertainty is for simulated plants; a campaign's trials are "
                "measured on the machine, with its own noise (set every uncertainty key to 0)"
            )
        return self

    @field_validator("designs")
    @classmethod
    def _known_designs(cls, value: list[str]) -> list[str]:
        if not value:
            raise ValueError("at least one design is needed")
        for name in value:
            if name not in DESIGNS:
                raise ValueError(f"unknown design {name!r}; known designs are {sorted(DESIGNS)}")
        if len(set(value)) != len(value):
            raise ValueError("a design is listed twice")
        return value


class SweepParams(Section):
    """``sweep.*``: the defaults of ``python -m pipeline sweep`` (its options override them); a run ignores them.

    ``seeds`` runs per grid point, ``grid`` a mapping of dotted keys to lists of
    values (their Cartesian product), ``out`` the sweep directory, ``workers`` the
    size of the local Dask cluster (null: one per core).
    """

    seeds: Annotated[int, Field(ge=1)] = 8
    grid: dict[str, list[Any]] = {}
    out: Annotated[str, Field(min_length=1, pattern=r"\S")] = "data/sweeps/seeds"
    workers: Annotated[int, Field(ge=1)] | None = None

    @field_validator("grid")
    @classmethod
    def _dotted_keys(cls, value: dict[str, list[Any]]) -> dict[str, list[Any]]:
        for key, values in value.items():
            if not is_dotted_key(key):
                raise ValueError(f"grid key {key!r} is not a dotted parameter key such as poilc.gamma")
            if not values:
                raise ValueError(f"grid key {key!r} has no values")
        return value


#: the whole configuration: the common keys and one section per registered design
# (mypy matches **sections against create_model's own keywords too, __config__, __doc__, ...: no design is named so)
Config = create_model(  # type: ignore[call-overload]
    "Config",
    __base__=CommonParams,
    **{name: (spec.params, spec.params()) for name, spec in DESIGNS.items()},
)


#: the largest parameter file read (``params.yaml`` is about 10 kB; matrices go in files of their own)
PARAMS_MAX_BYTES = 64 << 20


def read_yaml(path: Path) -> dict[str, Any]:
    """The mapping in a YAML parameter file; errors name the file (and the line).  Only a regular
    file of at most :data:`PARAMS_MAX_BYTES` is read (a FIFO would wait for a writer for ever,
    ``/dev/zero`` fill the memory)."""
    import os
    import stat

    try:
        mode = os.stat(path).st_mode
        if not stat.S_ISREG(mode):
            what = (
                "a directory"
                if stat.S_ISDIR(mode)
                else "a FIFO"
                if stat.S_ISFIFO(mode)
                else "a socket"
                if stat.S_ISSOCK(mode)
                else "a device"
                if stat.S_ISCHR(mode) or stat.S_ISBLK(mode)
                else "not a file"
            )
            raise ConfigError(f"{path}: the parameter file is {what}, not a regular file")
        with open(path, "rb") as f:  # (a regular file: opening it does not block)
            data = f.read(PARAMS_MAX_BYTES + 1)
        if len(data) > PARAMS_MAX_BYTES:
            raise ConfigError(
                f"{path}: the parameter file is larger than {PARAMS_MAX_BYTES >> 20} MiB; give large "
                "matrices as files of their own"
            )
        text = data.decode("utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: parameter file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read the parameter file ({exc})") from None
    try:
        data = parse_yaml(text)
    except RecursionError:
        raise ConfigError(f"{path}: not valid YAML: nested too deep to read") from None
    except yaml.YAMLError as exc:
        where = ""
        mark = getattr(exc, "problem_mark", None)
        if mark is not None:
            where = f" at line {mark.line + 1}, column {mark.column + 1}"
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{path}: not valid YAML{where}: {problem}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of parameters at the top level, found {type(data).__name__}")
    problem = nesting_problem(data)
    if problem:
        raise ConfigError(f"{path}: {problem}")
    return data


def _shown(assignment: str, width: int = 60) -> str:
    """``assignment`` quoted for a message, cut to ``width`` characters."""
    return repr(assignment) if len(assignment) <= width else repr(assignment[:width]) + "..."


def apply_override(data: dict[str, Any], assignment: str) -> None:
    """Apply one ``KEY=VALUE`` (dotted key, YAML value) to the nested dict ``data``."""
    key, sep, raw = assignment.partition("=")
    key = key.strip()
    if not sep or not is_dotted_key(key):
        raise ConfigError(f"--set {assignment!r}: expected KEY=VALUE with a dotted KEY such as poilc.gamma=0.9")
    try:
        value = parse_yaml(raw) if raw.strip() else None
    except (_DuplicateKey, _Alias) as exc:
        raise ConfigError(f"--set {assignment!r}: {exc.problem}") from None
    except RecursionError:
        raise ConfigError(f"--set {_shown(assignment)}: the value is nested too deep to read") from None
    except yaml.YAMLError as exc:
        if raw.strip()[:1] in ("{", "["):  # meant as a mapping or a list: say why it is not one
            problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
            raise ConfigError(
                f"--set {_shown(assignment)}: the value is not valid YAML ({problem}); inside {{...}} or [...] "
                'quote a value that holds brackets, braces or commas, e.g. field: "position[1]"'
            ) from None
        value = raw  # not YAML: take the text as a string, the schema decides
    problem = nesting_problem(value)
    if problem:
        raise ConfigError(f"--set {_shown(assignment)}: the value is {problem}")
    node = data
    parts = key.split(".")
    for i, part in enumerate(parts[:-1]):
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ConfigError(f"--set {assignment!r}: {'.'.join(parts[: i + 1])} is not a section (it is {child!r})")
        node = child
    node[parts[-1]] = value


def _key_path(model: type[BaseModel], loc: tuple) -> tuple[str, tuple]:
    """Split a pydantic error location into the dotted key and the rest (union tags)."""
    keys: list[str] = []
    current: Any = model
    for i, part in enumerate(loc):
        if isinstance(current, type) and issubclass(current, BaseModel) and isinstance(part, str):
            keys.append(part)
            field = current.model_fields.get(part)
            current = _optional_model(field.annotation) if field is not None else None
        elif isinstance(part, int):
            if keys:
                keys[-1] += f"[{part}]"
            else:
                keys.append(f"[{part}]")
        else:
            return ".".join(keys), loc[i:]
    return ".".join(keys), ()


def _optional_model(annotation):
    """``Model`` for an annotation ``Model | None`` (pydantic's error locations walk into it), else the annotation."""
    import types
    import typing

    if isinstance(annotation, types.UnionType) or typing.get_origin(annotation) is typing.Union:
        models = [a for a in typing.get_args(annotation) if isinstance(a, type) and issubclass(a, BaseModel)]
        if len(models) == 1 and type(None) in typing.get_args(annotation):
            return models[0]
    return annotation


def format_validation_error(exc: ValidationError, source: str) -> str:
    """One line naming the dotted key, the value found and what was expected."""
    grouped: dict[str, list[ErrorDetails]] = {}
    for err in exc.errors():
        key, _ = _key_path(Config, tuple(err["loc"]))
        grouped.setdefault(key, []).append(err)
    key, errs = next(iter(grouped.items()))
    found = errs[0].get("input")
    if errs[0]["type"] == "extra_forbidden":
        return f"{source}: unknown parameter {key!r} (value {found!r}); check the spelling against params.yaml"
    if errs[0]["type"] == "invalid_key":  # a key YAML read as another type (true, 1, null): its location is no name
        section = ".".join(str(part) for part in errs[0]["loc"][:-1] if isinstance(part, str)) or "the top level"
        return (
            f"{source}: {section}: the key {found!r} is not a parameter name (YAML reads true, false, yes, no, "
            "on, off, null and numbers unquoted as such: quote a name that looks like one)"
        )
    expected = "; or ".join(dict.fromkeys(e["msg"].removeprefix("Value error, ") for e in errs))
    more = f" (and {len(grouped) - 1} more invalid parameter(s))" if len(grouped) > 1 else ""
    if errs[0]["type"] == "value_error" and isinstance(
        found, dict
    ):  # a check across a section: its message names the keys
        return f"{source}: {expected}{more}"
    return f"{source}: {key or 'parameters'} = {found!r}: {expected}{more}"


#: top-level sections of a parameter file that configure a command rather than a run
COMMAND_SECTIONS = ("sweep",)


def load_config(params: str | Path | None = None, overrides: Sequence[str] = ()) -> tuple[Any, str]:
    """The validated :data:`Config` and a description of where it came from.

    ``params`` None means ``./params.yaml`` when it exists, else the built-in
    defaults (which ``params.yaml`` repeats).  The ``sweep`` section is not part
    of a run's configuration (:func:`load_sweep_params` reads it).
    """
    data, source = _read_params(params)
    for name in COMMAND_SECTIONS:
        data.pop(name, None)
    for assignment in overrides:
        apply_override(data, assignment)
    if overrides:
        source += " with --set " + " ".join(overrides)
    try:
        return Config.model_validate(data), source
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, str(params) if params is not None else "parameters")) from None


def _read_params(params: str | Path | None) -> tuple[dict[str, Any], str]:
    if params is None and DEFAULT_PARAMS.exists():
        params = DEFAULT_PARAMS
    data = read_yaml(Path(params)) if params is not None else {}
    return data, str(params) if params is not None else "built-in defaults"


def load_sweep_params(params: str | Path | None = None) -> SweepParams:
    """The ``sweep`` section of the parameter file (defaults when absent); errors name ``sweep.KEY``."""
    data, source = _read_params(params)
    section = data.get("sweep", {})
    if section is None:
        section = {}
    if not isinstance(section, dict):
        raise ConfigError(f"{source}: sweep = {section!r}: expected a mapping of sweep options")
    try:
        return SweepParams.model_validate(section)
    except ValidationError as exc:
        err = exc.errors()[0]
        key = ".".join(str(part) for part in ("sweep", *err["loc"]))
        raise ConfigError(
            f"{source}: {key} = {err.get('input')!r}: {err['msg'].removeprefix('Value error, ')}"
        ) from None


def config_from_params(params: dict[str, Any], source: str, overrides: Sequence[str] = ()) -> Any:
    """The :data:`Config` of a parameter mapping recorded earlier (a run's manifest), with ``--set`` overrides."""
    import copy

    data = copy.deepcopy(params)
    for assignment in overrides:
        apply_override(data, assignment)
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, source)) from None


def load_array(key: str, path: str | Path) -> np.ndarray:
    """Read a ``.npy`` or ``.csv`` array named by parameter ``key``; must be finite.

    Relative paths are taken from the current directory.
    """
    p = Path(path)
    if p.suffix not in (".npy", ".csv"):
        raise ConfigError(f"{key}: {str(path)!r} must be a .npy or .csv file")
    if not p.is_file():
        raise ConfigError(f"{key}: file {str(path)!r} not found")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # loadtxt's "input contained no data": an empty array, refused below
            if p.suffix == ".npy":
                array = np.load(p, allow_pickle=False)
            else:
                array = np.loadtxt(p, delimiter=",", ndmin=1)
    except (OSError, ValueError, TypeError) as exc:
        raise ConfigError(f"{key}: cannot read {str(path)!r} as a numeric array ({exc})") from None
    if not isinstance(array, np.ndarray):  # an .npz archive
        raise ConfigError(f"{key}: {str(path)!r} is not a single array")
    if array.dtype.kind not in "iuf":  # never drop an imaginary part or read booleans, text or records as numbers
        raise ConfigError(
            f"{key}: {str(path)!r} holds values of type {array.dtype} ({_KINDS.get(array.dtype.kind, 'not numbers')}); "
            "expected real numbers (float or integer)"
        )
    if array.size == 0:
        raise ConfigError(f"{key}: {str(path)!r} holds no values")
    with np.errstate(all="ignore"):  # a float128 beyond float64's range becomes inf, refused below
        array = array.astype(float)
    if not np.all(np.isfinite(array)):
        raise ConfigError(f"{key}: {str(path)!r} contains non-finite values (NaN or inf)")
    return array


_KINDS = {
    "c": "complex numbers",
    "b": "booleans",
    "U": "text",
    "S": "bytes",
    "V": "records",
    "O": "objects",
    "M": "dates",
    "m": "time spans",
}


def with_defaults(params: Any) -> Any:
    """A recorded parameter mapping (a manifest's, a sweep record's) with the sections and keys this version
    added filled in with their defaults, as this version dumps a configuration; the mapping itself when
    it does not validate (the comparison then names what differs).  A run made before a section existed
    (``uncertainty``, ``update``) ran with what are now its defaults."""
    if not isinstance(params, dict):
        return params
    try:
        return Config.model_validate(params).model_dump(mode="json", by_alias=True)
    except ValidationError:
        return params


def differing_keys(a: Any, b: Any, prefix: str = "") -> list[str]:
    """The dotted keys where two parameter mappings differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for key in sorted(set(a) | set(b)):
            out += differing_keys(a.get(key, "<absent>"), b.get(key, "<absent>"), f"{prefix}{key}.")
        return out
    return [] if a == b else [prefix.rstrip(".")]


#: parameters that say where a run goes, not what it computes
LOCATION_KEYS = ("out",)
