"""The run log: one MCAP file per design (see ``docs/log-format.md``).

Writing: :class:`LogWriter` appends every artifact of a trial as one protobuf
message on its topic, then a ``/trial_end`` marker, then closes the MCAP chunk and
flushes it to disk (``fsync``), so each trial is one CRC-checked chunk on disk
before the next trial starts.  ``log_time`` is a synthetic clock: trial ``k`` at
``k`` seconds, the ``i``-th message of the trial at ``+i`` nanoseconds, so logs
of equal runs are equal and rerun/Foxglove show the trial index as time.

Reading: :func:`read_log` makes one linear pass with chunk CRCs checked and
returns the complete trials; a trial without its end marker is never returned.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from pipeline import LOG_FORMAT_VERSION, __version__
from pipeline.errors import LogError
from pipeline.schema import artifact_classes, encode, decode, message_class, schema_name
from stages.artifacts import Artifact, NextInput, Trial, TrialEnd

#: topic -> attribute of :class:`TrialRecord`, in the order a trial writes them
TOPICS = {"/trial": "trial", "/model": "model", "/gain": "gain", "/input": "input"}
END_TOPIC = "/trial_end"
METADATA_NAME = "poilc.run"
NS_PER_TRIAL = 1_000_000_000
#: refuse records larger than this when reading (a damaged length field)
RECORD_SIZE_LIMIT = 2**31


def log_path(run_dir: Path, design: str) -> Path:
    return Path(run_dir) / f"{design}.mcap"


class LogWriter:
    """Appends the artifacts of one design's trials to ``path`` (created anew)."""

    def __init__(self, path: Path, design: str, metadata: dict[str, str]):
        self.path = Path(path)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=2**40, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=f"poilc-pipeline {__version__}")
        meta = {"format_version": str(LOG_FORMAT_VERSION), "design": design, **metadata}
        self._writer.add_metadata(METADATA_NAME, meta)
        self._channels: dict[str, int] = {}
        self._schemas: dict[type, int] = {}
        self._trial: int | None = None
        self._count = 0

    def _channel(self, topic: str, cls: type[Artifact]) -> int:
        if topic not in self._channels:
            if cls not in self._schemas:
                fds = build_file_descriptor_set(message_class(cls))
                self._schemas[cls] = self._writer.register_schema(
                    name=schema_name(cls), encoding=SchemaEncoding.Protobuf, data=fds.SerializeToString()
                )
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding=MessageEncoding.Protobuf, schema_id=self._schemas[cls]
            )
        return self._channels[topic]

    def write(self, topic: str, obj: Artifact) -> None:
        """Append ``obj`` on ``topic``; all messages of a trial carry its index."""
        if self._trial is None:
            self._trial, self._count = obj.trial, 0
        elif obj.trial != self._trial:
            raise ValueError(f"message of trial {obj.trial} written inside trial {self._trial}")
        time = self._trial * NS_PER_TRIAL + self._count
        self._writer.add_message(
            channel_id=self._channel(topic, type(obj)), log_time=time, publish_time=time,
            data=encode(obj), sequence=self._count,
        )
        self._count += 1

    def end_trial(self) -> None:
        """Write the end marker, close the trial's chunk and make it durable."""
        if self._trial is None:
            raise ValueError("end_trial() with no trial in progress")
        self.write(END_TOPIC, TrialEnd(trial=self._trial, messages=self._count))
        self._writer.flush()
        os.fsync(self._file.fileno())
        self._trial = None

    def close(self) -> None:
        """Write the summary and footer; the file is then a finished MCAP."""
        if self._file.closed:
            return
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


@dataclass
class TrialRecord:
    """The artifacts of one complete trial of one design."""

    trial: Trial
    model: Artifact
    gain: Artifact
    input: NextInput


@dataclass
class DesignLog:
    """A decoded design log: metadata, complete trials in order, and what was wrong."""

    path: Path
    metadata: dict[str, str]
    trials: list[TrialRecord] = field(default_factory=list)
    #: human-readable description of an incomplete tail (None when the file is finished)
    incomplete: str | None = None

    @property
    def design(self) -> str:
        return self.metadata.get("design", self.path.stem)


def read_log(path: Path, design: str | None = None) -> DesignLog:
    """Decode every complete trial of the log at ``path``.

    Raises :class:`LogError` (naming the file, the design and the last complete
    trial) for a missing file, a checksum error, a record that cannot be decoded,
    a trial that is out of sequence or an incompatible format version.  A file
    that merely ends early (a run that was killed) gives the complete trials and
    ``incomplete`` set.
    """
    path = Path(path)
    name = design or path.stem
    if not path.is_file():
        raise LogError(f"{path}: log of design {name!r} not found")
    classes = artifact_classes()
    log = DesignLog(path=path, metadata={})
    schemas: dict[int, type[Artifact]] = {}
    channels: dict[int, tuple[str, type[Artifact]]] = {}
    pending: dict[str, Artifact] = {}
    finished = False

    def fail(what: str) -> LogError:
        last = log.trials[-1].trial.trial if log.trials else None
        where = f"last complete trial {last}" if last is not None else "no complete trial"
        return LogError(f"{path}: design {name!r}: {what} ({where})")

    try:
        with open(path, "rb") as f:
            for record in StreamReader(f, validate_crcs=True, record_size_limit=RECORD_SIZE_LIMIT).records:
                if isinstance(record, Schema):
                    if record.encoding != SchemaEncoding.Protobuf or record.name not in classes:
                        raise fail(f"unknown schema {record.name!r} (encoding {record.encoding!r})")
                    schemas[record.id] = classes[record.name]
                elif isinstance(record, Channel):
                    if record.schema_id not in schemas:
                        raise fail(f"channel {record.topic!r} refers to an unknown schema")
                    channels[record.id] = (record.topic, schemas[record.schema_id])
                elif isinstance(record, Metadata) and record.name == METADATA_NAME:
                    log.metadata = dict(record.metadata)
                    version = log.metadata.get("format_version")
                    if version != str(LOG_FORMAT_VERSION):
                        raise fail(f"log format version {version!r}, this package reads version {LOG_FORMAT_VERSION}")
                elif isinstance(record, Message):
                    if record.channel_id not in channels:
                        raise fail("message on an unknown channel")
                    topic, cls = channels[record.channel_id]
                    obj = decode(cls, record.data)
                    if topic == END_TOPIC:
                        log.trials.append(_complete(pending, obj, fail, log))
                        pending = {}
                    elif topic in TOPICS:
                        if TOPICS[topic] in pending:
                            raise fail(f"two messages on {topic} in trial {obj.trial}")
                        pending[TOPICS[topic]] = obj
                    else:
                        raise fail(f"unknown topic {topic!r}")
            finished = True
    except LogError:
        raise
    except FileNotFoundError:
        raise LogError(f"{path}: log of design {name!r} not found") from None
    except McapError as exc:
        if _is_truncation(exc):
            finished = False
        else:
            raise fail(f"damaged MCAP file: {type(exc).__name__}: {exc}") from None
    except Exception as exc:  # struct, zlib, zstandard, protobuf and numpy each raise their own types
        raise fail(f"damaged MCAP file: {type(exc).__name__}: {exc}") from None
    if not log.metadata:
        raise fail(f"no {METADATA_NAME!r} metadata record: not a log written by this package")
    if pending or not finished:
        log.incomplete = "the file ends inside a trial" if pending else "the file ends before its footer"
    return log


def _is_truncation(exc: McapError) -> bool:
    return type(exc).__name__ == "EndOfFile"


def _complete(pending: dict[str, Artifact], end: TrialEnd, fail, log: DesignLog) -> TrialRecord:
    missing = [attr for attr in TOPICS.values() if attr not in pending]
    if missing:
        raise fail(f"trial {end.trial} ends without {', '.join(missing)}")
    if end.messages != len(TOPICS):
        raise fail(f"trial {end.trial}: end marker counts {end.messages} messages, found {len(TOPICS)}")
    if any(obj.trial != end.trial for obj in pending.values()):
        raise fail(f"trial {end.trial} holds artifacts of another trial")
    expected = log.trials[-1].trial.trial + 1 if log.trials else 0
    if end.trial != expected:
        raise fail(f"trial {end.trial} found where trial {expected} was expected")
    return TrialRecord(**pending)
