"""The run log: one MCAP file per design (see ``docs/log-format.md``).

Writing: :class:`LogWriter` appends every artifact of a trial as one protobuf
message on its topic, then a ``/trial_end`` marker, then closes the MCAP chunk and
flushes it to disk (``fsync``), so each trial is one CRC-checked chunk on disk
before the next trial starts.  ``log_time`` is a synthetic clock: trial ``k`` at
``k`` seconds, the ``i``-th message of the trial at ``+i`` nanoseconds, so logs
of equal runs are equal and rerun/Foxglove show the trial index as time.

Reading: :func:`read_log` makes one linear pass with every checksum checked
(each chunk's, the metadata record's own, and, in a finished file, the data
section's and the summary's) and returns the complete trials; a trial without
its end marker is never returned.  A file that merely ends early (a killed run)
gives its complete trials and says so; anything else that is wrong raises
:class:`~pipeline.errors.LogError` naming the file, the design and the last
complete trial.

Resuming: :meth:`LogWriter.resume` writes the complete trials of an interrupted
log to a new file, renames it over the old one and goes on appending to it.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, cast

from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.reader import FOOTER_SIZE
from mcap.records import Channel, DataEnd, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import MCAP0_MAGIC, CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from pipeline import LOG_FORMAT_VERSION, __version__
from pipeline.errors import LogError
from pipeline.store.atomic import create_new, named, temporary_name
from pipeline.store.schema import artifact_classes, decode, encode, message_class, schema_name
from stages.artifacts import Artifact, NextInput, Trial, TrialEnd

if TYPE_CHECKING:
    from stages.measure import Provenance
    from stages.simulate import Realisation

#: topic -> attribute of :class:`TrialRecord`, in the order a trial writes them
TOPICS = {"/trial": "trial", "/model": "model", "/gain": "gain", "/input": "input"}
#: the topic of a measured trial's provenance (:class:`stages.measure.Provenance`), written before its
#: ``/trial``; a simulated trial has none
MEASUREMENT_TOPIC = "/measurement"
#: the topic of a simulated trial's uncertainty as drawn (:class:`stages.simulate.Realisation`), written
#: before its ``/trial`` when any ``uncertainty.*`` model is on; a noise-free trial has none
UNCERTAINTY_TOPIC = "/uncertainty"
#: optional topics -> attribute of :class:`TrialRecord`
OPTIONAL_TOPICS = {MEASUREMENT_TOPIC: "measurement", UNCERTAINTY_TOPIC: "uncertainty"}
END_TOPIC = "/trial_end"
METADATA_NAME = "poilc.run"
NS_PER_TRIAL = 1_000_000_000
#: refuse records larger than this when reading (a damaged length field)
RECORD_SIZE_LIMIT = 2**31


#: metadata key holding the CRC-32 of the other keys (MCAP does not checksum metadata records)
METADATA_CRC = "crc32"
#: the MCAP magic (start and end of every file) and the size of the footer record, as the mcap package defines them
MAGIC = MCAP0_MAGIC


def log_path(run_dir: Path, design: str) -> Path:
    return Path(run_dir) / f"{design}.mcap"


def metadata_crc(metadata: dict[str, str]) -> str:
    """CRC-32 of the metadata's canonical JSON (every key but :data:`METADATA_CRC`)."""
    body = {k: v for k, v in metadata.items() if k != METADATA_CRC}
    return f"{zlib.crc32(json.dumps(body, sort_keys=True).encode()):08x}"


class LogWriter:
    """Appends the artifacts of one design's trials to ``path`` (created anew)."""

    def __init__(self, path: Path, design: str, metadata: dict[str, str], *, _file=None):
        self.path = Path(path)
        self._file = _file if _file is not None else create_new(self.path)
        self._writer = Writer(self._file, chunk_size=2**40, compression=CompressionType.ZSTD, enable_data_crcs=True)
        self._writer.start(profile="", library=f"poilc-pipeline {__version__}")
        meta = {"format_version": str(LOG_FORMAT_VERSION), "design": design, **metadata}
        meta[METADATA_CRC] = metadata_crc(meta)
        self._writer.add_metadata(METADATA_NAME, meta)
        self._channels: dict[str, int] = {}
        self._schemas: dict[type, int] = {}
        self._trial: int | None = None
        self._pending: list[tuple[str, type[Artifact], bytes]] = []
        #: the file's length after its last complete trial (its head, before the first), and whether a
        #: write failed: the file is then cut back to that length and gets no end records
        self._whole = self._file.tell()
        self._broken = False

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
        """Add ``obj`` on ``topic`` to the trial in progress; all messages of a trial carry its index.

        Nothing reaches the file before :meth:`end_trial`: a trial whose stages
        fail (or a process that dies) leaves no part of it in the log.
        """
        if self._trial is None:
            self._trial, self._pending = obj.trial, []
        elif obj.trial != self._trial:
            raise ValueError(f"message of trial {obj.trial} written inside trial {self._trial}")
        self._pending.append((topic, type(obj), encode(obj.for_log())))

    def end_trial(self) -> None:
        """Write the trial's messages and its end marker as one chunk, and make it durable."""
        if self._trial is None:
            raise ValueError("end_trial() with no trial in progress")
        # mypy sees no __init__ of an @artifact class until stages.artifacts.artifact is a dataclass_transform
        marker = TrialEnd(trial=self._trial, messages=len(self._pending))
        self.write(END_TOPIC, marker)
        try:
            for i, (topic, cls, data) in enumerate(self._pending):
                time = self._trial * NS_PER_TRIAL + i
                self._writer.add_message(
                    channel_id=self._channel(topic, cls), log_time=time, publish_time=time, data=data, sequence=i
                )
            self._writer.flush()
            os.fsync(self._file.fileno())
        except OSError as exc:  # a full disk, the file-size limit: back to the last whole trial, named
            self._broken = True
            try:
                self._file.truncate(self._whole)
            except OSError:
                pass  # the reader stops at the last whole chunk all the same
            raise named(exc, self.path) from exc
        self._whole = self._file.tell()
        self._trial, self._pending = None, []

    def write_record(self, rec: TrialRecord) -> None:
        """Write one complete trial (its provenance first when it was measured) and end it."""
        for topic, attr in OPTIONAL_TOPICS.items():
            if getattr(rec, attr) is not None:
                self.write(topic, getattr(rec, attr))
        for topic, attr in TOPICS.items():
            self.write(topic, getattr(rec, attr))
        self.end_trial()

    @classmethod
    def rewrite(cls, path: Path, design: str, metadata: dict[str, str], records: list[TrialRecord]) -> None:
        """Write ``records`` as the finished log at ``path`` in one step: a temporary file beside it,
        synced, then renamed over it, so that ``path`` holds either its old trials or these."""
        cls._replace(path, design, metadata, records, finish=True)

    def abandon_trial(self) -> None:
        """Drop the trial in progress (its stages failed): it is not written."""
        self._trial, self._pending = None, []

    @classmethod
    def resume(cls, path: Path, design: str, metadata: dict[str, str], records: list[TrialRecord]) -> LogWriter:
        """A writer on ``path`` holding ``records`` (the complete trials of an interrupted log), ready for the next trial.

        The records are written to a temporary file next to ``path``, one
        checksummed, synced chunk per trial, which then replaces ``path``: at
        every moment ``path`` holds every complete trial, and the writer goes on
        appending to the renamed file.
        """
        return cls._replace(path, design, metadata, records, finish=False)

    @classmethod
    def _replace(
        cls, path: Path, design: str, metadata: dict[str, str], records: list[TrialRecord], finish: bool
    ) -> LogWriter:
        """A writer holding ``records`` on a temporary file beside ``path`` (closed first when
        ``finish``), renamed over ``path``; on any failure the temporary file is removed."""
        path = Path(path)
        tmp = temporary_name(path)
        f = create_new(tmp)
        try:
            writer = cls(path, design, metadata, _file=f)
            for rec in records:
                writer.write_record(rec)
            if finish:
                writer.close()
            os.replace(tmp, path)
        except BaseException:
            f.close()
            tmp.unlink(missing_ok=True)
            raise
        return writer

    def close(self) -> None:
        """Write the summary and footer; the file is then a finished MCAP."""
        if self._file.closed:
            return
        if self._broken:  # no end records after a failed write: the log ends early, after its last whole trial
            self._file.close()
            return
        self.abandon_trial()  # a trial not ended is never written
        try:
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()
        except OSError as exc:
            raise named(exc, self.path) from exc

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
    #: a measured trial's provenance (:class:`stages.measure.Provenance`); None for a simulated trial
    measurement: Provenance | None = None
    #: a simulated trial's uncertainty as drawn (:class:`stages.simulate.Realisation`); None when noise-free
    uncertainty: Realisation | None = None
    #: not logged: per-trial analysis columns the restoration of a digest-only gain computed on the
    #: way (:meth:`stages.laws.base.Design.restore`; POILC: norms from its decomposition)
    known: dict = field(default_factory=dict, compare=False)


@dataclass
class DesignLog:
    """A decoded design log: metadata, complete trials in order, and what was wrong."""

    path: Path
    metadata: dict[str, str]
    trials: list[TrialRecord] = field(default_factory=list)
    #: human-readable description of an incomplete tail (None when the file is finished)
    incomplete: str | None = None
    #: per complete trial, the SHA-256 of its messages (topic and bytes of each, in order, the end
    #: marker included): what a cache of results computed from the trial is keyed by
    digests: list[str] = field(default_factory=list)
    #: trials before this index were not decoded (:func:`read_log`'s ``decode_from``): their records
    #: are :data:`NOT_DECODED`, only their digests are known
    decoded_from: int = 0

    @property
    def design(self) -> str:
        return self.metadata.get("design", self.path.stem)


#: the record of a trial that :func:`read_log` did not decode (``decode_from``)
NOT_DECODED = None


def read_log(path: Path, design: str | None = None, decode_from: int = 0) -> DesignLog:
    """Decode every complete trial of the log at ``path`` (from trial ``decode_from`` on: the
    trials before it are read, their chunks' checksums checked and their digests taken, but not
    decoded; their records are :data:`NOT_DECODED` and their content is checked by nothing but
    those digests, which a caller must compare with the digests of a full read).

    Raises :class:`LogError` (naming the file, the design and the last complete
    trial) for a missing file, a checksum error, a record that cannot be decoded,
    a trial that is out of sequence or an incompatible format version.  A file
    that merely ends early (a run that was killed) gives the complete trials and
    ``incomplete`` set.
    """
    path = Path(path)
    name = design or path.stem
    if not path.is_file():
        what = "not found" if not os.path.lexists(path) else "not a regular file"
        raise LogError(f"{path}: log of design {name!r} {what}")
    reader = _LogReader(path, name, decode_from)
    finished, truncated = reader.read()
    log = reader.log
    if not log.metadata and not (truncated and not log.trials):
        raise reader.fail(f"no {METADATA_NAME!r} metadata record: not a log written by this package")
    if reader.pending or not finished:
        log.incomplete = "the file ends inside a trial" if reader.pending else "the file ends before its footer"
    log.decoded_from = min(decode_from, len(log.trials))
    return log


class _LogReader:
    """The state of one :func:`read_log` pass: the records read so far and the trial being gathered."""

    def __init__(self, path: Path, name: str, decode_from: int):
        self.path, self.name, self.decode_from = path, name, decode_from
        self.classes = artifact_classes()
        self.log = DesignLog(path=path, metadata={})
        self.schemas: dict[int, type[Artifact]] = {}
        self.channels: dict[int, tuple[str, type[Artifact]]] = {}
        #: the artifacts of the trial in progress, by attribute of :class:`TrialRecord`
        self.pending: dict[str, Artifact | None] = {}  # by attribute; None in a trial not decoded
        self.digest = hashlib.sha256()
        self.footer: Footer | None = None
        self.data_end = False

    def fail(self, what: str) -> LogError:
        """The error for ``what``, naming the file, the design and the last complete trial."""
        last = len(self.log.trials) - 1 if self.log.trials else None
        where = f"last complete trial {last}" if last is not None else "no complete trial"
        return LogError(f"{self.path}: design {self.name!r}: {what} ({where})")

    def read(self) -> tuple[bool, bool]:
        """Read the file's whole records: ``(finished, truncated)``; raises :class:`LogError` for any damage."""
        finished = False
        try:
            with open(self.path, "rb") as f:
                cut, truncated = _whole_records(f)
                if truncated and _ends_like_a_finished_file(f):
                    raise self.fail("damaged MCAP file: a record's length runs past the end of the data")
                f.seek(0)
                stream = io.BufferedReader(_Prefix(f, cut))
                for record in StreamReader(stream, validate_crcs=True, record_size_limit=RECORD_SIZE_LIMIT).records:
                    self.take(record)
                finished = True
                self.refuse_bad_footer(f)
        except LogError:
            raise
        except FileNotFoundError:
            raise LogError(f"{self.path}: log of design {self.name!r} not found") from None
        except McapError as exc:
            if not (truncated and _is_truncation(exc)):
                raise self.fail(f"damaged MCAP file: {type(exc).__name__}: {exc}") from None
        except Exception as exc:  # struct, zlib, zstandard, protobuf and numpy each raise their own types
            raise self.fail(f"damaged MCAP file: {type(exc).__name__}: {exc}") from None
        return finished, truncated

    def take(self, record) -> None:
        """Take one MCAP record into account (records of other kinds and other metadata are skipped)."""
        if isinstance(record, Footer):
            self.footer = record
        elif isinstance(record, DataEnd):
            if record.data_section_crc == 0:
                raise self.fail("the data section has no checksum (not written by this package)")
            self.data_end = True
        elif isinstance(record, Schema):
            if record.encoding != SchemaEncoding.Protobuf or record.name not in self.classes:
                raise self.fail(f"unknown schema {record.name!r} (encoding {record.encoding!r})")
            self.schemas[record.id] = self.classes[record.name]
        elif isinstance(record, Channel):
            if record.schema_id not in self.schemas:
                raise self.fail(f"channel {record.topic!r} refers to an unknown schema")
            self.channels[record.id] = (record.topic, self.schemas[record.schema_id])
        elif isinstance(record, Metadata) and record.name == METADATA_NAME:
            self.take_metadata(record)
        elif isinstance(record, Message):
            self.take_message(record)

    def take_metadata(self, record: Metadata) -> None:
        """Check the package's metadata record (the only one, this format version, its CRC) and keep it."""
        if self.log.metadata:
            raise self.fail(f"a second {METADATA_NAME!r} metadata record")
        meta = dict(record.metadata)
        version = meta.get("format_version")
        if version != str(LOG_FORMAT_VERSION):
            raise self.fail(
                f"log format version {version!r}, this package reads version {LOG_FORMAT_VERSION}"
                " (written by another version of poilc-pipeline)"
            )
        if meta.get(METADATA_CRC) != metadata_crc(meta):
            raise self.fail(f"checksum mismatch in the {METADATA_NAME!r} metadata record")
        self.log.metadata = meta

    def take_message(self, record: Message) -> None:
        """Add a message to the trial in progress and its digest (decoded from ``decode_from`` on)."""
        if record.channel_id not in self.channels:
            raise self.fail("message on an unknown channel")
        topic, cls = self.channels[record.channel_id]
        self.digest.update(b"%d\0%s\0" % (len(record.data), topic.encode()))
        self.digest.update(record.data)
        skip = len(self.log.trials) < self.decode_from and topic != END_TOPIC
        obj = None if skip else decode(cls, record.data)
        if topic == END_TOPIC:
            self.end_trial(obj)
        elif topic in TOPICS or topic in OPTIONAL_TOPICS:
            attr = TOPICS.get(topic) or OPTIONAL_TOPICS[topic]
            if attr in self.pending:
                raise self.fail(f"two messages on {topic} in trial {len(self.log.trials)}")
            self.pending[attr] = obj
        else:
            raise self.fail(f"unknown topic {topic!r}")

    def end_trial(self, end: Artifact | None) -> None:
        """Check the trial in progress against its end marker, append it and its digest, and start the next."""
        log = self.log
        if len(log.trials) < self.decode_from:
            log.trials.append(_counted(self.pending, end, self.fail, log))
        else:
            # a trial from decode_from on has every message decoded: no None in pending
            log.trials.append(_complete(cast("dict[str, Artifact]", self.pending), end, self.fail, log))
        log.digests.append(self.digest.hexdigest())
        self.pending, self.digest = {}, hashlib.sha256()

    def refuse_bad_footer(self, f) -> None:
        """In a finished file: a data-end record came before the footer, and the summary's CRC is right."""
        if self.footer is not None:
            if not self.data_end:  # an unknown record, skipped by the reader, where the data section ends
                raise self.fail("damaged MCAP file: no data-end record before the footer")
            _refuse_bad_summary(f, self.footer, self.fail)


def _is_truncation(exc: McapError) -> bool:
    return isinstance(exc, EndOfFile)


def _whole_records(f) -> tuple[int, bool]:
    """``(end, truncated)``: where the last whole MCAP record ends, and whether the file stops inside one.

    Walks the record framing (opcode, 8-byte length) from the magic without
    decoding anything.  A file killed while writing ends inside its last record:
    the reader then stops at ``end`` and reports the file as ending early.  A
    length field damaged in an unfinished file looks the same, and loses the
    trials after it to the resume (which recomputes them) but never misreads one.
    """
    f.seek(0, os.SEEK_END)
    size = f.tell()
    if size < len(MAGIC):
        return 0, True
    pos = len(MAGIC)
    while pos < size:
        if size - pos == len(MAGIC):
            f.seek(pos)
            if f.read(len(MAGIC)) == MAGIC:
                return size, False  # the closing magic
        if size - pos < 9:
            return pos, True
        f.seek(pos)
        _, length = struct.unpack("<BQ", f.read(9))
        if pos + 9 + length > size:
            return pos, True
        pos += 9 + length
    return pos, True  # ends at a record boundary without the closing magic


def _ends_like_a_finished_file(f) -> bool:
    """Whether the file ends with a footer record and the closing magic."""
    f.seek(0, os.SEEK_END)
    size = f.tell()
    if size < 2 * len(MAGIC) + FOOTER_SIZE:
        return False
    f.seek(size - len(MAGIC) - FOOTER_SIZE)
    tail = f.read()
    return tail.endswith(MAGIC) and tail[0] == Opcode.FOOTER and struct.unpack("<Q", tail[1:9])[0] == FOOTER_SIZE - 9


class _Prefix(io.RawIOBase):
    """The first ``limit`` bytes of a binary file, as a readable raw stream."""

    def __init__(self, f, limit: int):
        self._f, self._left = f, limit

    def readable(self) -> bool:
        return True

    def readinto(self, buffer) -> int:
        n = min(len(buffer), self._left)
        if n <= 0:
            return 0
        data = self._f.read(n)
        buffer[: len(data)] = data
        self._left -= len(data)
        return len(data)


def _refuse_bad_summary(f, footer: Footer, fail) -> None:
    """The summary section's CRC (the MCAP reader does not check it)."""
    if footer.summary_crc == 0:
        raise fail("the footer has no summary checksum (not written by this package)")
    f.seek(0, os.SEEK_END)
    end = f.tell() - len(MAGIC) - FOOTER_SIZE
    start = footer.summary_start or end
    if not 0 < start <= end:
        raise fail(f"damaged footer (summary start {footer.summary_start})")
    f.seek(start)
    crc = zlib.crc32(f.read(end - start))
    crc = zlib.crc32(
        struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, footer.summary_start, footer.summary_offset_start), crc
    )
    if crc != footer.summary_crc:
        raise fail("checksum mismatch in the summary section")


def _end_marker(obj: Artifact | None) -> TrialEnd:
    """The artifact :func:`read_log` decoded on :data:`END_TOPIC` (never skipped: not None), as the
    :class:`TrialEnd` its channel's schema is in a log of this package (the reader does not check it: in
    another file, the marker's missing ``messages`` fails as a damaged file)."""
    return cast(TrialEnd, obj)


def _complete(pending: dict[str, Artifact], end: Artifact | None, fail, log: DesignLog) -> TrialRecord:
    end = _end_marker(end)
    missing = [attr for attr in TOPICS.values() if attr not in pending]
    if missing:
        raise fail(f"trial {end.trial} ends without {', '.join(missing)}")
    if end.messages != len(pending):
        raise fail(f"trial {end.trial}: end marker counts {end.messages} messages, found {len(pending)}")
    if any(obj.trial != end.trial for obj in pending.values()):
        raise fail(f"trial {end.trial} holds artifacts of another trial")
    expected = len(log.trials)  # every trial before it was checked to be in sequence from 0
    if end.trial != expected:
        raise fail(f"trial {end.trial} found where trial {expected} was expected")
    # each topic's artifact has the class of its channel's schema, which is the one the writer gives the
    # topic (the reader does not check it)
    return TrialRecord(
        trial=cast(Trial, pending["trial"]),
        model=pending["model"],
        gain=pending["gain"],
        input=cast(NextInput, pending["input"]),
        measurement=cast("Provenance | None", pending.get("measurement")),
        uncertainty=cast("Realisation | None", pending.get("uncertainty")),
    )


def _counted(pending: dict, end: Artifact | None, fail, log: DesignLog):
    """A trial read but not decoded: its topics and the end marker's count and index are checked."""
    end = _end_marker(end)
    missing = [attr for attr in TOPICS.values() if attr not in pending]
    if missing:
        raise fail(f"trial {end.trial} ends without {', '.join(missing)}")
    if end.messages != len(pending) or end.trial != len(log.trials):
        raise fail(
            f"trial {end.trial}: found where trial {len(log.trials)} was expected, or its end marker "
            f"counts {end.messages} messages, found {len(pending)}"
        )
    return NOT_DECODED
