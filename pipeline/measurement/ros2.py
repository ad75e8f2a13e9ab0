"""Reading a measured trial from a ROS 2 bag in MCAP: :func:`read_bag`.

A bag is a ``.mcap`` file, or a rosbag2 directory holding ``metadata.yaml`` and exactly one
``.mcap`` file (a split bag of several files, or a bag in another storage, is refused naming its
files).  The messages are read with ``mcap`` and decoded by ``mcap-ros2-support`` from the message
definitions the bag carries; chunk compression (zstd, lz4) and rosbag2's per-message zstd
compression are read.

``measurement.y`` (always), ``measurement.x`` (when ``plant.n > 0``) and ``measurement.u``
(optional; needed by ``start: input``) name a ``topic`` and a ``field`` path in its message:
attribute names separated by dots, each optionally followed by ``[i]`` or ``[i:j]`` (``data``,
``position``, ``position[1]``, ``position[0:2]``, ``layout.data_offset``, ``points[0].x``).  The
field is a number (one channel) or an array of numbers, one per channel, as many as the campaign
declares (``plant.m``, ``plant.n``, ``plant.l``).

All the signals of a trial are timed by one clock, in integer nanoseconds: ``header.stamp``
(``clock: header``; a signal whose message has no header is refused), the time the bag logged the
message (``log``), or (``auto``) the header stamps when every signal read has a header and the log
times of all of them otherwise.  Never a mix: the log time is the header stamp plus the recording
delay, so signals on different clocks would be shifted against each other by that delay, while on
the log clock they all carry the same delay (the recorder's, the same for every topic of one
recorder).  The clock taken is :attr:`Measurement.clock` (logged in the provenance), and the line
``record`` prints is :attr:`Measurement.notes`.  :func:`stages.measure.align.align` puts the
messages onto the trial's samples (the rule is in its docstring and in ``docs/rig.md``).

Every problem is a :class:`~pipeline.errors.MeasurementError` of one line that begins with the
file's path; the file is only read.
"""

from __future__ import annotations

import hashlib
import os
import re
import stat
from dataclasses import dataclass
from dataclasses import field as dataclass_field
from pathlib import Path

import numpy as np

from pipeline.errors import MeasurementError
from pipeline.measurement.data import Measurement, TrialShape
from pipeline.store.regular_files import kind
from stages.errors import AlignmentError
from stages.measure.align import INT64_MAX, Signal, align, seconds, seconds_to_ns

FORMAT = "ros2-mcap"
NS = 1_000_000_000
#: the largest message decompressed (rosbag2's per-message zstd): a measured sample is a few numbers
MAX_MESSAGE_BYTES = 16 << 20
#: the first bytes of a zstd frame: a message rosbag2 compressed one by one (``--compression-mode message``)
ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"
#: the first and the last bytes of an MCAP file
MCAP_MAGIC = b"\x89MCAP0\r\n"

_NAME = r"[A-Za-z_][A-Za-z0-9_]*"
_SEGMENT = re.compile(rf"({_NAME})(?:\[(\d+)\]|\[(\d*):(\d*)\])?")
FIELD_GRAMMAR = (
    "attribute names separated by dots, each optionally followed by [i] or [i:j], e.g. data, "
    "position[1], position[0:2], layout.data_offset"
)


@dataclass(frozen=True)
class _Step:
    name: str
    index: int | None = None
    slice: tuple[int | None, int | None] | None = None

    def __str__(self) -> str:
        if self.index is not None:
            return f"{self.name}[{self.index}]"
        if self.slice is not None:
            lo, hi = self.slice
            return f"{self.name}[{'' if lo is None else lo}:{'' if hi is None else hi}]"
        return self.name


@dataclass
class _Source:
    """One signal to read: ``name`` (y, x, u), its ``topic``, ``field`` path, ``channels`` expected."""

    name: str
    topic: str
    field: str
    steps: list[_Step]
    channels: int
    what: str  # "plant.m = 1 output", for messages
    # dataclass_field: in the class body, mypy takes ``field`` for the field above
    stamps: list[int] = dataclass_field(default_factory=list)  # by the trial's clock, once it is chosen
    values: list[list[float]] = dataclass_field(default_factory=list)


@dataclass
class _Times:
    """The times of one topic's messages: ``header`` whether its type has a header, ``log`` the log
    times and ``stamps`` the header stamps, each read when that clock may be taken; ``problems`` the
    first problem with a clock's times (under ``clock: auto``, raised only when that clock is taken)."""

    header: bool
    log: list[int] = dataclass_field(default_factory=list)
    stamps: list[int] = dataclass_field(default_factory=list)
    problems: dict[str, str] = dataclass_field(default_factory=dict)


class _FieldError(Exception):
    """The field path does not give numbers in a message; the text says why."""


def parse_field(text: str) -> list[_Step]:
    """The steps of a field path (see the module docstring); raises ValueError naming the grammar."""
    steps = []
    for part in text.split("."):
        match = _SEGMENT.fullmatch(part.strip())
        if not match:
            raise ValueError(f"{text!r} is not a field path ({FIELD_GRAMMAR})")
        name, index, lo, hi = match.groups()
        if index is not None:
            steps.append(_Step(name, index=int(index)))
        elif lo is not None or hi is not None:
            start, stop = (int(lo) if lo else None), (int(hi) if hi else None)
            if start is not None and stop is not None and stop <= start:
                raise ValueError(f"{text!r}: the slice [{lo}:{hi}] selects nothing")
            steps.append(_Step(name, slice=(start, stop)))
        else:
            steps.append(_Step(name))
    if any(step.slice is not None for step in steps[:-1]):
        raise ValueError(f"{text!r}: a slice [i:j] may only end the path (index one element with [i] to go on)")
    return steps


def _fields(obj) -> list[str]:
    return list(getattr(type(obj), "__slots__", ()) or ())


def _type_name(obj) -> str:
    name = getattr(obj, "_type", None) or type(obj).__name__
    if isinstance(name, str) and name.count("/") == 1:  # mcap_ros2 names nested types pkg/Type
        pkg, _, short = name.partition("/")
        name = f"{pkg}/msg/{short}"
    return name


def _is_message(obj) -> bool:
    return bool(_fields(obj)) and hasattr(obj, "_type")


def _is_number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _describe(value) -> str:
    if isinstance(value, (bool, np.bool_)):
        return "a boolean"
    if _is_number(value):
        return f"a number ({value!r})"
    if isinstance(value, str):
        return f"text ({value[:30]!r})"
    if _is_message(value):
        return f"a message of type {_type_name(value)} (fields {', '.join(_fields(value))})"
    if isinstance(value, (list, tuple)):
        if value and _is_message(value[0]):
            return f"a list of {_type_name(value[0])} messages"
        bad = next((v for v in value if not _is_number(v)), None)
        return f"a list holding {_describe(bad)}" if bad is not None else "a list"
    return f"a value of type {type(value).__name__}"


def extract(message, steps: list[_Step], path_text: str) -> list[float]:
    """The numbers the field path ``steps`` selects in the decoded ``message``; raises
    :class:`_FieldError` saying where the path does not fit the message."""
    obj = message
    done: list[str] = []
    for step in steps:
        names = _fields(obj)
        if not _is_message(obj) or step.name not in names:
            at = ".".join(done) or "the message"
            if _is_message(obj):
                raise _FieldError(
                    f"no field {step.name!r} in {at} of type {_type_name(obj)} (its fields: "
                    f"{', '.join(names) or 'none'})"
                )
            raise _FieldError(f"{at} is {_describe(obj)}, which has no field {step.name!r}")
        obj = getattr(obj, step.name)
        if isinstance(obj, (bytes, bytearray, memoryview)):  # uint8[] and byte[] arrays
            obj = list(bytes(obj))
        if step.index is not None or step.slice is not None:
            if not isinstance(obj, (list, tuple)):
                raise _FieldError(
                    f"{'.'.join([*done, step.name])} is {_describe(obj)}, not an array to index with "
                    f"{str(step)[len(step.name) :]}"
                )
            size = len(obj)
            if step.index is not None:
                if step.index >= size:
                    raise _FieldError(
                        f"{step} is out of range: {'.'.join([*done, step.name])} has {size} "
                        f"element{'s' if size != 1 else ''}"
                    )
                obj = obj[step.index]
            else:
                assert step.slice is not None  # an index or a slice
                lo, hi = step.slice
                if (hi if hi is not None else 0) > size or (lo if lo is not None else 0) >= size:
                    raise _FieldError(
                        f"{step} is out of range: {'.'.join([*done, step.name])} has {size} "
                        f"element{'s' if size != 1 else ''}"
                    )
                obj = obj[lo:hi]
        done.append(str(step))
    if _is_number(obj):
        return [float(obj)]
    if isinstance(obj, (list, tuple)) and all(_is_number(v) for v in obj):
        return [float(v) for v in obj]
    raise _FieldError(f"{path_text} is {_describe(obj)}, not a number or an array of numbers")


def _open_regular(path: Path):
    """``path`` opened for reading when it is a regular file (a FIFO or a device is refused unopened)."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise MeasurementError(f"{path}: file not found") from None
    except OSError as exc:
        raise MeasurementError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    if not stat.S_ISREG(mode):
        raise MeasurementError(f"{path}: {kind(mode)}, not a regular file")
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        raise MeasurementError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):  # replaced between the stat and the open
        os.close(fd)
        raise MeasurementError(f"{path}: {kind(st.st_mode)}, not a regular file")
    return os.fdopen(fd, "rb")


def bag_file(path: Path) -> Path:
    """The ``.mcap`` file of the bag at ``path``: the file itself, or the one ``.mcap`` file of a
    rosbag2 directory (with its ``metadata.yaml``)."""
    if not path.is_dir():
        return path
    try:
        entries = sorted(path.iterdir())
    except OSError as exc:
        raise MeasurementError(f"{path}: cannot list the bag directory ({exc.strerror or exc})") from None
    names = [p.name for p in entries]
    mcaps = [p for p in entries if p.name.lower().endswith(".mcap")]
    if "metadata.yaml" not in names:
        found = f"; it holds {', '.join(names[:8])}{', ..' if len(names) > 8 else ''}" if names else "; it is empty"
        raise MeasurementError(f"{path}: not a ROS 2 bag directory (no metadata.yaml){found}")
    if len(mcaps) > 1:
        raise MeasurementError(
            f"{path}: a bag of {len(mcaps)} .mcap files ({', '.join(p.name for p in mcaps)}); "
            f"record reads a bag of one file: give one of them, or merge them (ros2 bag convert)"
        )
    if not mcaps:
        others = [n for n in names if n != "metadata.yaml"]
        if any(n.endswith(".db3") for n in others):
            hint = "a bag in sqlite3 storage; record it with --storage mcap, or convert it (ros2 bag convert)"
        elif any(n.lower().endswith((".mcap.zstd", ".mcap.zst")) for n in others):
            hint = "a file-compressed bag; decompress its .mcap file first (zstd -d)"
        else:
            hint = "record reads bags in MCAP storage"
        listed = f" (it holds {', '.join(others[:8])}{', ..' if len(others) > 8 else ''})" if others else ""
        raise MeasurementError(f"{path}: no .mcap file in the bag directory{listed}: {hint}")
    return mcaps[0]


def refuse_bad_bag_settings(dims: TrialShape, spec) -> None:
    """Refuse (:class:`MeasurementError`, naming the key) bag settings (``measurement.*``) under which no
    bag of a campaign of ``dims`` could be read: checked when the campaign starts, since they are
    fixed for its life.  With no signal set the campaign reads CSV only: nothing to check."""
    if all(getattr(spec, signal, None) is None for signal in ("y", "x", "u")):
        return
    _sources("measurement", dims, spec)
    if seconds_to_ns(dims.dt, "plant.dt") < 1:
        raise MeasurementError(f"plant.dt = {dims.dt!r} s is less than a nanosecond, the resolution of a bag's stamps")


#: stamps in another unit than nanoseconds look like a rate this many times off (ms as ns: 1e-6)
_UNITS = {1e-3: "microseconds", 1e-6: "milliseconds", 1e-9: "seconds", 1e3: "picoseconds"}


def rate_hint(signals, dt: float) -> str:
    """``"; ..."`` naming each signal whose messages do not come about once per ``plant.dt`` (their
    median period more than 1.5 times off): the cause of a gap or a missing sample the alignment
    reports, which then names only its symptom; and stamps that look like another unit than
    nanoseconds.  ``""`` when every signal's rate is ``plant.dt``'s."""
    parts = []
    for signal in signals:
        stamps = np.sort(np.asarray(signal.stamps, dtype=np.int64))
        if stamps.size < 3:
            continue
        period = float(np.median(np.diff(stamps)))  # ns
        ratio = period / (dt * NS)
        if 1 / 1.5 <= ratio <= 1.5:
            continue
        said = f"{signal.topic} ({signal.name}) has a message every {period / NS:.4g} s (median), plant.dt = {dt:g} s"
        unit = next((name for r, name in _UNITS.items() if 0.8 * r <= ratio <= 1.25 * r), None)
        if unit is not None:
            said += f"; its stamps look like {unit} written as nanoseconds"
        parts.append(said)
    return "".join(f"; {p}" for p in parts)


def _sources(where: str, dims: TrialShape, spec) -> list[_Source]:
    """The signals to read, checked against the campaign before the file is opened."""
    y, x, u = (getattr(spec, key, None) for key in ("y", "x", "u"))
    if y is None:
        raise MeasurementError(
            f"{where}: a ROS 2 bag needs to know where the outputs are, and this campaign was "
            "started without measurement.y: record its trials as CSV, or start the campaign with "
            "--set 'measurement.y={topic: /joint_states, field: position[0]}' (docs/rig.md)"
        )
    if dims.n > 0 and x is None:
        raise MeasurementError(
            f"{where}: the campaign measures {dims.n} state{'s' if dims.n != 1 else ''} "
            f"(plant.n = {dims.n}): set measurement.x.topic and measurement.x.field"
        )
    if dims.n == 0 and x is not None:
        raise MeasurementError(
            f"{where}: measurement.x is set but the campaign measures no states (plant.n = 0): "
            f"remove measurement.x or declare plant.n"
        )
    start = getattr(spec, "start", "input")
    if start == "input" and u is None:
        raise MeasurementError(
            f"{where}: measurement.start: input starts the trial at the first applied input "
            f"message: set measurement.u.topic and measurement.u.field, or measurement.start: time "
            f"with measurement.start_time"
        )
    out = []
    for name, source, count, what in (
        ("y", y, dims.m, f"plant.m = {dims.m} output"),
        ("x", x if dims.n else None, dims.n, f"plant.n = {dims.n} state"),
        ("u", u, dims.l, f"plant.l = {dims.l} input"),
    ):
        if source is None:
            continue
        try:
            steps = parse_field(source.field)
        except ValueError as exc:
            raise MeasurementError(f"{where}: measurement.{name}.field: {exc}") from None
        out.append(_Source(name, source.topic, source.field, steps, count, what + ("s" if count != 1 else "")))
    return out


def _topic_list(channels: dict, schemas: dict, lead: str = "the bag has ") -> str:
    seen: dict[str, str] = {}
    for ch in channels.values():
        schema = schemas.get(ch.schema_id)
        seen.setdefault(ch.topic, schema.name if schema is not None else "no schema")
    if not seen:
        return "the bag has no topics"
    items = [f"{t} ({s})" for t, s in sorted(seen.items())]
    return lead + ", ".join(items[:20]) + (f" and {len(items) - 20} more" if len(items) > 20 else "")


def _refuse_bad_channels(where: str, sources: list[_Source], channels: dict, schemas: dict) -> None:
    """Refuse a file that is not a ROS 2 bag, a topic it does not have, a topic of several types or
    one whose messages this reader cannot decode."""
    ros2 = [ch for ch in channels.values() if ch.message_encoding == "cdr"]
    if channels and not ros2:
        encodings = sorted({ch.message_encoding or "no encoding" for ch in channels.values()})
        names = sorted({s.name for s in schemas.values()})
        ours = any(n.startswith("poilc.") for n in names)
        raise MeasurementError(
            f"{where}: not a ROS 2 bag: its messages are {', '.join(encodings)}, not CDR "
            f"({_topic_list(channels, schemas, 'its topics: ')})"
            + ("; this is a log written by this package's run, not a measured trial" if ours else "")
        )
    for topic in dict.fromkeys(s.topic for s in sources):
        names = [s.name for s in sources if s.topic == topic]
        of = [ch for ch in channels.values() if ch.topic == topic]
        keys = ", ".join(f"measurement.{n}.topic" for n in names)
        if not of:
            raise MeasurementError(f"{where}: no topic {topic!r} ({keys}); {_topic_list(channels, schemas)}")
        types = {(schemas[ch.schema_id].name if ch.schema_id in schemas else None) for ch in of}
        if len(types) > 1:
            raise MeasurementError(
                f"{where}: topic {topic!r} carries messages of several types "
                f"({', '.join(sorted(str(t) for t in types))}); record one type per topic"
            )
        for ch in of:
            schema = schemas.get(ch.schema_id)
            if ch.message_encoding != "cdr":
                raise MeasurementError(
                    f"{where}: topic {topic!r} carries {ch.message_encoding or 'unencoded'} "
                    f"messages, not ROS 2 (CDR) messages"
                )
            if schema is None:
                raise MeasurementError(
                    f"{where}: topic {topic!r} has no message definition in the bag; it cannot be decoded"
                )
            if schema.encoding != "ros2msg":
                raise MeasurementError(
                    f"{where}: topic {topic!r} ({schema.name}) has its message definition as "
                    f"{schema.encoding or 'unknown'!r}; this reader decodes ros2msg definitions "
                    f"(record with a ROS 2 distribution that stores .msg definitions)"
                )


def _damaged(where: str, exc: BaseException) -> MeasurementError:
    text = " ".join(str(exc).split())[:160] or type(exc).__name__
    return MeasurementError(f"{where}: a damaged MCAP file ({text})")


def read_bag(path: Path, dims: TrialShape, spec) -> Measurement:
    """The measured trial in the ROS 2 bag at ``path`` (a ``.mcap`` file or a bag directory), for a
    campaign of ``dims`` reading the signals ``spec`` (:class:`pipeline.config.MeasurementParams`)
    names.  Raises :class:`MeasurementError`; writes nothing."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path = Path(path)
    mcap = bag_file(path)
    where = str(mcap)
    with _open_regular(mcap) as f:
        before = os.fstat(f.fileno())
        sha = hashlib.file_digest(f, "sha256").hexdigest()
        f.seek(0)
        head = f.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC:
            what = "an empty file" if not head else "not an MCAP file (it does not begin with the MCAP magic bytes)"
            raise MeasurementError(f"{where}: {what}; expected a ROS 2 bag recorded in MCAP (ros2 bag record -s mcap)")
        f.seek(max(0, before.st_size - len(MCAP_MAGIC)))
        if before.st_size < 2 * len(MCAP_MAGIC) or f.read() != MCAP_MAGIC:
            raise MeasurementError(
                f"{where}: an incomplete MCAP file (it does not end with the MCAP magic bytes: "
                f"truncated, or still being recorded?)"
            )
        sources = _sources(where, dims, spec)  # a file that is no MCAP at all is said so first
        f.seek(0)
        try:
            reader = make_reader(f, validate_crcs=True)
            summary = reader.get_summary()
        except Exception as exc:  # the library's errors on a damaged file are of many kinds
            raise _damaged(where, exc) from None
        channels = dict(summary.channels) if summary is not None else {}
        schemas = dict(summary.schemas) if summary is not None else {}
        if summary is None or not summary.channels:  # no index, or a summary without channels: read through
            try:
                for schema, channel, _ in reader.iter_messages(log_time_order=False):
                    channels.setdefault(channel.id, channel)
                    if schema is not None:
                        schemas.setdefault(schema.id, schema)
            except Exception as exc:
                raise _damaged(where, exc) from None
        _refuse_bad_channels(where, sources, channels, schemas)
        by_topic: dict[str, list[_Source]] = {}
        for source in sources:
            by_topic.setdefault(source.topic, []).append(source)
        clock = getattr(spec, "clock", "auto")
        times: dict[str, _Times] = {}
        count = _read_messages(where, reader, by_topic, clock, times, DecoderFactory())
        use = _one_clock(clock, times)
        after = os.fstat(f.fileno())
    if (before.st_size, before.st_mtime_ns) != (after.st_size, after.st_mtime_ns):
        raise MeasurementError(f"{where}: the file changed while it was read (is it still being recorded?)")
    for s in sources:
        s.stamps = (times[s.topic].stamps if use == "header" else times[s.topic].log) if s.topic in times else []
    signals = {
        s.name: Signal(
            s.name,
            s.topic,
            np.array(s.stamps, dtype=np.int64),
            np.array(s.values, dtype=float).reshape(len(s.stamps), s.channels),
        )
        for s in sources
    }
    try:
        aligned = align(
            signals["y"],
            signals.get("x"),
            signals.get("u"),
            N=dims.N,
            dt=dims.dt,
            start=getattr(spec, "start", "input"),
            start_time=getattr(spec, "start_time", None),
            max_gap=getattr(spec, "max_gap", 2.5),
        )
    except AlignmentError as exc:
        raise MeasurementError(f"{where}: {exc}{rate_hint(signals.values(), dims.dt)}") from None
    x = aligned.x if aligned.x is not None else np.zeros((dims.N + 1, 0))
    return Measurement(
        y=aligned.y,
        x=x,
        u=aligned.u,
        path=path.resolve(),
        sha256=sha,
        format=FORMAT,
        topics=";".join(f"{s.name}={s.topic}:{s.field}" for s in sources),
        t_start=aligned.t0 / NS,
        t_end=aligned.t_end / NS,
        max_gap=aligned.max_gap,
        messages=count,
        clock=use,
        notes=(_clock_note(use, clock, sources, times),),
    )


def _read_messages(
    where: str, reader, by_topic: dict[str, list[_Source]], clock: str, times: dict[str, _Times], factory
) -> int:
    """Decode the messages of the topics of ``by_topic`` into its sources' values and ``times`` (per
    topic: the times ``clock`` may take, see :func:`_one_clock`); the number of messages read."""
    decoders: dict[int, object] = {}
    count = 0
    seen: dict[str, int] = {}
    items = reader.iter_messages(topics=list(by_topic))
    while True:
        try:
            schema, channel, message = next(items)
        except StopIteration:
            break
        except Exception as exc:
            raise _damaged(where, exc) from None
        topic = channel.topic
        number = seen[topic] = seen.get(topic, 0) + 1
        count += 1
        at = f"message {number} on {topic!r} (log time {seconds(message.log_time)})"
        decoder = decoders.get(channel.id)
        if decoder is None:
            decoder = decoders[channel.id] = _decoder(where, factory, channel, schema)
        decoded = _decode(where, at, decoder, schema, message.data)
        _times(where, at, decoded, message, schema, topic, clock, times)
        for source in by_topic[topic]:
            _take_values(where, at, source, decoded)
    return count


def _decoder(where: str, factory, channel, schema):
    """The ROS 2 decoder of ``channel``'s messages, made from its message definition ``schema``."""
    topic = channel.topic
    try:
        decoder = factory.decoder_for(channel.message_encoding, schema)
    except Exception as exc:
        raise MeasurementError(
            f"{where}: the message definition of {topic!r} ({schema.name}) cannot be "
            f"parsed ({' '.join(str(exc).split())[:120]})"
        ) from None
    if decoder is None:
        raise MeasurementError(f"{where}: the messages of {topic!r} cannot be decoded as ROS 2 messages")
    return decoder


def _decode(where: str, at: str, decoder, schema, data: bytes):
    """The message ``data`` decoded (decompressed first when rosbag2 compressed it alone)."""
    try:
        if data[:4] == ZSTD_MAGIC:  # rosbag2's per-message compression
            import zstandard

            with zstandard.ZstdDecompressor().stream_reader(data) as reader:
                out = b""
                while len(out) <= MAX_MESSAGE_BYTES:
                    chunk = reader.read(MAX_MESSAGE_BYTES + 1 - len(out))
                    if not chunk:
                        break
                    out += chunk
            if len(out) > MAX_MESSAGE_BYTES:
                raise MeasurementError(
                    f"{where}: {at} decompresses to more than {MAX_MESSAGE_BYTES >> 20} MiB, more than a message "
                    "of a measured trial holds; not decompressed further"
                )
            data = out
        return decoder(data)
    except MeasurementError:
        raise
    except Exception as exc:
        raise MeasurementError(
            f"{where}: {at} cannot be decoded as {schema.name} "
            f"({' '.join(str(exc).split())[:120] or type(exc).__name__})"
        ) from None


def _times(where: str, at: str, decoded, message, schema, topic: str, clock: str, times: dict[str, _Times]) -> None:
    """Add the message's times (ns) to its topic's ``times``: the log time unless ``clock`` is
    ``header``, the header stamp unless it is ``log`` (and the type has a header).  A time that
    cannot be read is refused, under ``auto`` only once its clock is taken (:func:`_one_clock`)."""
    topic_times = times.get(topic)
    if topic_times is None:  # one message type per topic: its first message says whether it has a header
        topic_times = times[topic] = _Times(header="header" in _fields(decoded))
        if clock == "header" and not topic_times.header:
            raise MeasurementError(
                f"{where}: topic {topic!r} ({schema.name}) has no header to take the stamp "
                f"from (measurement.clock: header); set measurement.clock: log or auto"
            )
    if clock != "header":
        topic_times.log.append(_in_range(where, at, int(message.log_time), "log", clock, topic_times))
    if clock != "log" and topic_times.header:
        try:
            stamp = decoded.header.stamp
            t = int(stamp.sec) * NS + int(stamp.nanosec)
        except (AttributeError, TypeError, ValueError):
            t = _problem(f"{where}: {at} has no header.stamp (sec, nanosec)", "header", clock, topic_times)
        topic_times.stamps.append(_in_range(where, at, t, "header", clock, topic_times))


def _in_range(where: str, at: str, t: int, kind: str, clock: str, topic_times: _Times) -> int:
    if -INT64_MAX <= t <= INT64_MAX:
        return t
    return _problem(f"{where}: {at} has the time {t} ns, beyond what a stamp holds", kind, clock, topic_times)


def _problem(text: str, kind: str, clock: str, topic_times: _Times) -> int:
    """Refuse a ``kind`` time (``header``, ``log``) that cannot be read: now when ``clock`` takes it;
    under ``auto`` the first such problem is kept for :func:`_one_clock` (0 stands in for the time)."""
    if clock != "auto":
        raise MeasurementError(text)
    topic_times.problems.setdefault(kind, text)
    return 0


def _one_clock(clock: str, times: dict[str, _Times]) -> str:
    """The clock every signal is timed by: ``clock``, or under ``auto`` the header stamps when every
    topic read has a header and the log times otherwise (never a mix: see the module docstring).
    Refuses a time of that clock that could not be read."""
    use = clock if clock != "auto" else "header" if all(t.header for t in times.values()) else "log"
    for topic_times in times.values():
        if use in topic_times.problems:
            raise MeasurementError(topic_times.problems[use])
    return use


def _clock_note(use: str, clock: str, sources: list[_Source], times: dict[str, _Times]) -> str:
    """The line ``record`` prints: ``clock: log times for y, x, u (u has no header)``."""
    line = f"clock: {'header stamps' if use == 'header' else 'log times'} for {', '.join(s.name for s in sources)}"
    bare = [s.name for s in sources if s.topic in times and not times[s.topic].header]
    if clock != "auto":
        return f"{line} (measurement.clock: {clock})"
    if len(bare) == 1:
        return f"{line} ({bare[0]} has no header)"
    if bare:
        return f"{line} ({', '.join(bare[:-1])} and {bare[-1]} have no header)"
    return line


def _take_values(where: str, at: str, source: _Source, decoded) -> None:
    """Append the numbers ``source`` reads from the decoded message to its values."""
    topic = source.topic
    try:
        values = extract(decoded, source.steps, source.field)
    except _FieldError as exc:
        raise MeasurementError(
            f"{where}: measurement.{source.name}.field {source.field!r} on {topic!r}: {exc}"
        ) from None
    if len(values) != source.channels:
        got = f"{len(values)} number{'s' if len(values) != 1 else ''}"
        if source.values:
            raise MeasurementError(
                f"{where}: measurement.{source.name}.field {source.field!r}: {at} gives "
                f"{got}, the earlier messages {len(source.values[0])}"
            )
        hint = (
            f" (select them with an index or a slice, e.g. {source.steps[-1].name}[0:{source.channels}])"
            if len(values) > source.channels and source.steps[-1].slice is None
            else ""
        )
        raise MeasurementError(
            f"{where}: measurement.{source.name}.field {source.field!r} on {topic!r} gives "
            f"{got} per message; the campaign declares {source.what}{hint}"
        )
    source.values.append(values)
