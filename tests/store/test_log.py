"""The MCAP log: bit-exact round trips, generic decoding, trial grouping."""

from __future__ import annotations

import re
import struct
from itertools import pairwise

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.well_known import SchemaEncoding
from mcap.writer import CompressionType, Writer
from mcap_protobuf.decoder import DecoderFactory
from mcap_protobuf.schema import build_file_descriptor_set

from pipeline import LOG_FORMAT_VERSION
from pipeline.errors import LogError
from pipeline.store.log import (
    END_TOPIC,
    MAGIC,
    METADATA_CRC,
    METADATA_NAME,
    TOPICS,
    LogWriter,
    metadata_crc,
    read_log,
)
from pipeline.store.reading import read_run
from pipeline.store.schema import artifact_classes, decode, encode, from_message, message_class, schema_name
from stages.artifacts import NextInput, TrialEnd, field_kinds

FLOATS = st.floats(allow_nan=True, allow_infinity=True, width=64)


def arrays(dtype=np.float64):
    return hnp.arrays(
        dtype,
        hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=4),
        elements=FLOATS if dtype == np.float64 else None,
    )


def artifact_strategy(cls):
    values = {}
    for name, kind in field_kinds(cls).items():
        if name == "trial":
            values[name] = st.integers(0, 2**40)
        elif kind is np.ndarray:
            values[name] = arrays()
        elif kind is float:
            values[name] = FLOATS
        elif kind is int:
            values[name] = st.integers(-(2**62), 2**62)
        elif kind is bool:
            values[name] = st.booleans()
        else:
            values[name] = st.text(max_size=20)
    return st.builds(cls, **values)


ALL = sorted(artifact_classes().items())


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_every_artifact_type_round_trips_bit_for_bit(data):
    for _, cls in ALL:
        obj = data.draw(artifact_strategy(cls))
        back = decode(cls, encode(obj))
        assert back == obj
        for name, kind in field_kinds(cls).items():
            if kind is np.ndarray:
                a, b = getattr(obj, name), getattr(back, name)
                assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def test_a_provenance_logged_before_its_clock_field_reads_with_an_empty_clock():
    """``Provenance.clock`` came within log version 4, declared last (protobuf field 11): a message
    of the schema before it (a campaign recorded then) decodes with ``clock`` empty and every other
    field as logged, and a message with the clock decodes under that older schema (an older reader)
    with the other fields, the clock skipped."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    from stages.measure import Provenance

    ours = message_class(Provenance).DESCRIPTOR
    files = [descriptor_pb2.FileDescriptorProto(), descriptor_pb2.FileDescriptorProto()]
    ours.file.dependencies[0].CopyToProto(files[0])
    ours.file.CopyToProto(files[1])
    fields = files[1].message_type[0].field
    assert (fields[-1].name, fields[-1].number) == ("clock", 11)
    del fields[-1]
    pool = descriptor_pool.DescriptorPool()
    for fd in files:
        pool.Add(fd)
    before = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name(Provenance)))
    values = {
        "trial": 3,
        "file": "trial3.mcap",
        "sha256": "ab" * 32,
        "format": "ros2-mcap",
        "topics": "y=/arm/y:position;u=/arm/u:data",
        "t_start": 1.76e9,
        "t_end": 1.76e9 + 0.5,
        "max_gap": 0.0,
        "messages": 107,
        "input_measured": True,
    }
    assert decode(Provenance, before(**values).SerializeToString(deterministic=True)) == Provenance(**values, clock="")
    older = before.FromString(encode(Provenance(**values, clock="log")))
    assert {name: getattr(older, name) for name in values} == values


def test_equality_is_bitwise_not_numeric():
    from stages.artifacts import NextInput

    a = NextInput(trial=0, u=np.array([0.0]))
    assert a != NextInput(trial=0, u=np.array([-0.0]))
    assert NextInput(trial=0, u=np.array([np.nan])) == NextInput(trial=0, u=np.array([np.nan]))
    assert a != NextInput(trial=0, u=np.array([0.0], dtype=np.float32))


def test_artifacts_are_read_only(small_run):
    log = read_log(small_run / "poilc.mcap")
    u = log.trials[0].trial.u
    assert not u.flags.writeable


def test_generic_decoder_reads_every_message_of_a_real_run(small_run):
    """A reader with no knowledge of this package (mcap_protobuf's decoder) decodes everything."""
    classes = artifact_classes()
    for design in ("poilc", "ptype", "ddoilc", "ddpilc"):
        ours = read_log(small_run / f"{design}.mcap")
        by_topic: dict[str, list] = {}
        with open(small_run / f"{design}.mcap", "rb") as f:
            reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
            for schema, channel, _message, proto in reader.iter_decoded_messages(log_time_order=False):
                assert schema.encoding == "protobuf" and proto.DESCRIPTOR.full_name == schema.name
                by_topic.setdefault(channel.topic, []).append(from_message(classes[schema.name], proto))
        assert set(by_topic) == set(TOPICS) | {END_TOPIC}
        for topic, attr in TOPICS.items():
            assert by_topic[topic] == [getattr(rec, attr) for rec in ours.trials]
        assert [m.trial for m in by_topic[END_TOPIC]] == list(range(4))


def test_manifest_and_logs_of_a_run(small_run):
    manifest, logs = read_run(small_run)
    assert manifest.status == "complete" and manifest.ended
    assert manifest.params["trials"] == 4 and manifest.config().trials == 4
    assert set(manifest.seeds.streams) == {"initial_input", "poilc.centers"}
    for name, log in logs.items():
        assert log.incomplete is None
        assert [r.trial.trial for r in log.trials] == [0, 1, 2, 3]
        assert log.metadata["design"] == name and log.metadata["format_version"] == str(LOG_FORMAT_VERSION)
        # the input of trial k+1 is the update logged on trial k
        for a, b in pairwise(log.trials):
            assert np.array_equal(a.input.u, b.trial.u)
    # every design starts from the same u_0
    assert set(logs) == {"poilc", "ptype", "ddoilc", "ddpilc"}
    for log in logs.values():
        assert np.array_equal(log.trials[0].trial.u, logs["poilc"].trials[0].trial.u)


def test_log_time_is_the_trial_clock(small_run):
    with open(small_run / "ptype.mcap", "rb") as f:
        times = [(c.topic, m.log_time) for _, c, m in make_reader(f).iter_messages(log_time_order=False)]
    assert times[:5] == [("/trial", 0), ("/model", 1), ("/gain", 2), ("/input", 3), (END_TOPIC, 4)]
    assert times[5] == ("/trial", 1_000_000_000)


def test_an_unfinished_trial_is_never_returned(tmp_path, small_run):
    """A file cut after the last trial's messages but before its end marker has one trial fewer."""
    src = read_log(small_run / "ptype.mcap")
    path = tmp_path / "ptype.mcap"
    writer = LogWriter(path, "ptype", {})
    for rec in src.trials[:2]:
        for topic, attr in TOPICS.items():
            writer.write(topic, getattr(rec, attr))
        writer.end_trial()
    for i, (topic, attr) in enumerate(list(TOPICS.items())[:2]):
        # the writer never writes half a trial itself: put one in the file as a foreign writer could
        obj = getattr(src.trials[2], attr)
        writer._writer.add_message(
            channel_id=writer._channel(topic, type(obj)),
            log_time=2 * 10**9 + i,
            publish_time=2 * 10**9 + i,
            data=encode(obj),
            sequence=i,
        )
    writer._writer.flush()
    writer._file.flush()
    log = read_log(path)
    assert [r.trial.trial for r in log.trials] == [0, 1]
    assert log.incomplete


def test_a_trial_that_is_not_ended_never_reaches_the_file(tmp_path, small_run):
    src = read_log(small_run / "ptype.mcap")
    path = tmp_path / "ptype.mcap"
    with LogWriter(path, "ptype", {}) as writer:
        for topic, attr in TOPICS.items():
            writer.write(topic, getattr(src.trials[0], attr))
        writer.end_trial()
        writer.write("/trial", src.trials[1].trial)  # the stages of trial 1 then fail
    log = read_log(path)
    assert [r.trial.trial for r in log.trials] == [0] and log.incomplete is None


def test_schema_names_are_stable():
    names = [schema_name(c) for _, c in ALL]
    assert "poilc.v1.Trial" in names and "poilc.v1.KoopmanModel" in names and "poilc.v1.PoilcGain" in names


# ---------------------------------------------------------------------------- the reader's checks, message by message
# Small crafted files whose artifacts are all NextInput: read_log checks a trial's topics, counts and indices,
# not which artifact type each topic holds.


def _artifact(k: int) -> NextInput:
    return NextInput(trial=k, u=np.zeros(1))


def _trial(k: int, messages: int = 4) -> list:
    return [*((topic, _artifact(k)) for topic in TOPICS), (END_TOPIC, TrialEnd(trial=k, messages=messages))]


def _mcap(path, *messages, metadata=None, **options) -> bytes:
    """A finished MCAP file holding ``messages`` ((topic, artifact or raw bytes)), a channel per topic, the
    package's metadata (or ``metadata``), written with the mcap writer's ``options``."""
    if metadata is None:
        metadata = {"format_version": str(LOG_FORMAT_VERSION), "design": "d"}
        metadata[METADATA_CRC] = metadata_crc(metadata)
    with open(path, "wb") as f:
        writer = Writer(f, chunk_size=2**40, **{"enable_data_crcs": True, **options})
        writer.start()
        if metadata:
            writer.add_metadata(METADATA_NAME, metadata)
        schemas, channels = {}, {}
        for i, (topic, obj) in enumerate(messages):
            cls = TrialEnd if topic == END_TOPIC else NextInput
            if cls not in schemas:
                fds = build_file_descriptor_set(message_class(cls)).SerializeToString()
                schemas[cls] = writer.register_schema(name=schema_name(cls), encoding=SchemaEncoding.Protobuf, data=fds)
            if topic not in channels:
                channels[topic] = writer.register_channel(
                    topic=topic, message_encoding="protobuf", schema_id=schemas[cls]
                )
            data = obj if isinstance(obj, bytes) else encode(obj)
            writer.add_message(channel_id=channels[topic], log_time=i, publish_time=i, data=data, sequence=i)
        writer.finish()
    return path.read_bytes()


def _patched(data: bytes, at: int, fmt: str, value: int) -> bytes:
    out = bytearray(data)
    struct.pack_into(fmt, out, at, value)
    return bytes(out)


def _footer(data: bytes) -> int:
    """Offset of the footer record (opcode, length, summary start, summary offset start, summary CRC)."""
    return len(data) - len(MAGIC) - (1 + 8 + 8 + 8 + 4)


def _record_at(data: bytes, opcode: int) -> int:
    """Offset of the first record with ``opcode``."""
    pos = len(MAGIC)
    while data[pos] != opcode:
        pos += 9 + struct.unpack_from("<Q", data, pos + 1)[0]
    return pos


def _cut(path, *messages, **options):
    """The file of :func:`_mcap` cut where its data section ends (a run killed after its last chunk)."""
    data = _mcap(path, *messages, **options)
    path.write_bytes(data[: _record_at(data, Opcode.DATA_END)])


def _foreign_schema(path):
    with LogWriter(path, "d", {}) as writer:
        schema = writer._writer.register_schema(name="other.Thing", encoding="protobuf", data=b"")
        writer._writer.register_channel(topic="/x", message_encoding="protobuf", schema_id=schema)


def _channel_without_schema(path):
    with LogWriter(path, "d", {}) as writer:
        writer._writer.register_channel(topic="/x", message_encoding="protobuf", schema_id=99)


def _second_metadata(path):
    with LogWriter(path, "d", {}) as writer:
        meta = {"format_version": str(LOG_FORMAT_VERSION), "design": "d"}
        writer._writer.add_metadata(METADATA_NAME, {**meta, METADATA_CRC: metadata_crc(meta)})


def _message_without_channel(path):
    with LogWriter(path, "d", {}) as writer:
        writer._writer.add_message(channel_id=99, log_time=0, publish_time=0, data=b"", sequence=0)


def _flipped_chunk(path):
    data = bytearray(_mcap(path, *_trial(0), compression=CompressionType.NONE))
    data[_record_at(data, Opcode.CHUNK) + 60] ^= 0x10
    path.write_bytes(bytes(data))


def _data_end_hidden(path):
    data = bytearray(_mcap(path, *_trial(0), *_trial(1)))
    data[_record_at(data, Opcode.DATA_END)] = 0x80  # an opcode the reader skips
    path.write_bytes(bytes(data))


def _footer_field(at: int, fmt: str, value):
    def make(path):
        data = _mcap(path, *_trial(0), *_trial(1))
        path.write_bytes(_patched(data, _footer(data) + at, fmt, len(data) if value is None else value))

    return make


def _chunk_length_past_the_end(path):
    data = _mcap(path, *_trial(0))
    path.write_bytes(_patched(data, _record_at(data, Opcode.CHUNK) + 1, "<Q", 10**9))


NO_TRIAL, TRIAL_0, TRIAL_1 = "(no complete trial)", "(last complete trial 0)", "(last complete trial 1)"
READ_LOG_ERRORS = {  # case: (what writes the file, decode_from, the message after "{path}: design 'd': ")
    "foreign schema": (_foreign_schema, 0, f"unknown schema 'other.Thing' (encoding 'protobuf') {NO_TRIAL}"),
    "channel without schema": (_channel_without_schema, 0, f"channel '/x' refers to an unknown schema {NO_TRIAL}"),
    "second metadata record": (_second_metadata, 0, f"a second 'poilc.run' metadata record {NO_TRIAL}"),
    "other format version": (
        lambda path: LogWriter(path, "d", {"format_version": "0"}).close(),
        0,
        f"log format version '0', this package reads version {LOG_FORMAT_VERSION} (written by another version"
        f" of poilc-pipeline) {NO_TRIAL}",
    ),
    "metadata checksum": (
        lambda path: _mcap(path, *_trial(0), metadata={"format_version": str(LOG_FORMAT_VERSION), METADATA_CRC: "0"}),
        0,
        f"checksum mismatch in the 'poilc.run' metadata record {NO_TRIAL}",
    ),
    "no metadata": (
        lambda path: _mcap(path, *_trial(0), *_trial(1), metadata={}),
        0,
        f"no 'poilc.run' metadata record: not a log written by this package {TRIAL_1}",
    ),
    "no metadata, cut": (
        lambda path: _cut(path, *_trial(0), metadata={}),
        0,
        f"no 'poilc.run' metadata record: not a log written by this package {TRIAL_0}",
    ),
    "message without channel": (_message_without_channel, 0, f"message on an unknown channel {NO_TRIAL}"),
    "two messages on a topic": (
        lambda path: _mcap(path, *_trial(0), ("/trial", _artifact(1)), ("/trial", _artifact(1))),
        0,
        f"two messages on /trial in trial 1 {TRIAL_0}",
    ),
    "unknown topic": (
        lambda path: _mcap(path, *_trial(0), ("/other", _artifact(1))),
        0,
        f"unknown topic '/other' {TRIAL_0}",
    ),
    "missing topics": (
        lambda path: _mcap(path, *_trial(0), ("/trial", _artifact(1)), (END_TOPIC, TrialEnd(trial=1, messages=1))),
        0,
        f"trial 1 ends without model, gain, input {TRIAL_0}",
    ),
    "missing topics, not decoded": (
        lambda path: _mcap(path, *_trial(0), ("/trial", _artifact(1)), (END_TOPIC, TrialEnd(trial=1, messages=1))),
        5,
        f"trial 1 ends without model, gain, input {TRIAL_0}",
    ),
    "end marker count": (
        lambda path: _mcap(path, *_trial(0), *_trial(1, messages=5)),
        0,
        f"trial 1: end marker counts 5 messages, found 4 {TRIAL_0}",
    ),
    "end marker count, not decoded": (
        lambda path: _mcap(path, *_trial(0), *_trial(1, messages=5)),
        5,
        f"trial 1: found where trial 1 was expected, or its end marker counts 5 messages, found 4 {TRIAL_0}",
    ),
    "artifact of another trial": (
        lambda path: _mcap(path, *_trial(0), *_trial(1)[:2], ("/gain", _artifact(2)), *_trial(1)[3:]),
        0,
        f"trial 1 holds artifacts of another trial {TRIAL_0}",
    ),
    "trial out of sequence": (
        lambda path: _mcap(path, *_trial(0), *_trial(2)),
        0,
        f"trial 2 found where trial 1 was expected {TRIAL_0}",
    ),
    "trial out of sequence, not decoded": (
        lambda path: _mcap(path, *_trial(0), *_trial(2)),
        5,
        f"trial 2: found where trial 1 was expected, or its end marker counts 4 messages, found 4 {TRIAL_0}",
    ),
    "trial out of sequence, decoded from it": (
        lambda path: _mcap(path, *_trial(0), *_trial(2)),
        1,
        f"trial 2 found where trial 1 was expected {TRIAL_0}",
    ),
    "undecodable message": (
        lambda path: _mcap(path, *_trial(0), ("/trial", b"\xff\xff\xff")),
        0,
        "damaged MCAP file: DecodeError: Error parsing message with type 'poilc.v1.NextInput': Wire format was"
        f" corrupt {TRIAL_0}",
    ),
    "chunk checksum": (
        _flipped_chunk,
        0,
        f"damaged MCAP file: CRCValidationError: crc validation failed in Chunk, expected: *, calculated: * {NO_TRIAL}",
    ),
    "no data checksum": (
        lambda path: _mcap(path, *_trial(0), *_trial(1), enable_data_crcs=False),
        0,
        f"the data section has no checksum (not written by this package) {TRIAL_1}",
    ),
    "no data-end record": (_data_end_hidden, 0, f"damaged MCAP file: no data-end record before the footer {TRIAL_1}"),
    "no summary checksum": (
        _footer_field(25, "<I", 0),
        0,
        f"the footer has no summary checksum (not written by this package) {TRIAL_1}",
    ),
    "summary start": (_footer_field(9, "<Q", None), 0, "damaged footer (summary start {size}) " + TRIAL_1),
    "summary checksum": (_footer_field(17, "<Q", 1), 0, f"checksum mismatch in the summary section {TRIAL_1}"),
    "length past the end": (
        _chunk_length_past_the_end,
        0,
        f"damaged MCAP file: a record's length runs past the end of the data {NO_TRIAL}",
    ),
}


@pytest.mark.parametrize("case", READ_LOG_ERRORS, ids=list(READ_LOG_ERRORS))
def test_each_check_of_the_reader_says_what_it_found(case, tmp_path):
    make, decode_from, message = READ_LOG_ERRORS[case]
    path = tmp_path / "d.mcap"
    make(path)
    with pytest.raises(LogError) as exc:
        read_log(path, decode_from=decode_from)
    expected = f"{path}: design 'd': " + message.replace("{size}", str(path.stat().st_size))
    assert re.fullmatch(re.escape(expected).replace(r"\*", ".*"), str(exc.value)), str(exc.value)  # * : any text


def test_a_missing_log_and_one_that_is_not_a_file(tmp_path):
    path = tmp_path / "d.mcap"
    with pytest.raises(LogError) as exc:
        read_log(path)
    assert str(exc.value) == f"{path}: log of design 'd' not found"
    path.mkdir()
    with pytest.raises(LogError) as exc:
        read_log(path, "other")
    assert str(exc.value) == f"{path}: log of design 'other' not a regular file"


def test_what_an_early_end_says(tmp_path):
    path = tmp_path / "d.mcap"
    _cut(path, *_trial(0), ("/trial", _artifact(1)))
    log = read_log(path)
    assert len(log.trials) == 1 and log.incomplete == "the file ends inside a trial"
    _mcap(path, *_trial(0), ("/trial", _artifact(1)))  # finished, but its last trial has no end marker
    assert read_log(path).incomplete == "the file ends inside a trial"
    _cut(path, *_trial(0), *_trial(1))
    log = read_log(path, decode_from=1)
    assert len(log.trials) == 2 and log.trials[0] is None and log.decoded_from == 1
    assert log.incomplete == "the file ends before its footer" and len(log.digests) == 2
    for data in (b"", MAGIC[:5], MAGIC + bytes(30)):
        path.write_bytes(data)
        log = read_log(path)
        assert log.trials == [] and log.metadata == {} and log.incomplete == "the file ends before its footer"
    _mcap(path, *_trial(0), *_trial(1))
    assert read_log(path, decode_from=9).decoded_from == 2
