"""The MCAP log: bit-exact round trips, generic decoding, trial grouping."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from pipeline import LOG_FORMAT_VERSION
from pipeline.store.log import END_TOPIC, TOPICS, LogWriter, read_log
from pipeline.store.rundir import read_run
from pipeline.store.schema import artifact_classes, decode, encode, from_message, schema_name
from stages.artifacts import field_kinds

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
            for schema, channel, message, proto in reader.iter_decoded_messages(log_time_order=False):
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
        for a, b in zip(log.trials, log.trials[1:]):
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
