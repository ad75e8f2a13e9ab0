"""Reading measured trials from real ROS 2 bags (pipeline.measurement.ros2, stages.measure.align).

The bags are written by rosbags with the ROS 2 Humble message definitions of
``std_msgs/msg/Float64MultiArray`` (no header: log times) and ``sensor_msgs/msg/JointState`` (header
stamps), in MCAP storage, as a real rig's ``ros2 bag record -s mcap`` would.  The oracles: a bag
whose stamps lie on the sample grid gives back the published numbers bit for bit; linear
interpolation is exact on a line, whatever the jitter; a smooth signal under jitter is within the
linear-interpolation error bound; every bad input is refused with one line that names the file and
what is wrong, and the file is unchanged.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.config import MeasurementParams, SignalSource
from pipeline.errors import MeasurementError
from pipeline.measurement import read_measurement
from pipeline.measurement.data import TrialShape
from pipeline.measurement.ros2 import parse_field, read_bag
from stages.measure.align import AlignmentError, Signal, align
from tests.helpers import EMULATOR

rosbags = pytest.importorskip("rosbags")
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

STORE = get_typestore(Stores.ROS2_HUMBLE)
T = STORE.types
MULTIARRAY = "std_msgs/msg/Float64MultiArray"
JOINT_STATE = "sensor_msgs/msg/JointState"
NS = 1_000_000_000
T0 = 1_700_000_000 * NS  # the start offset: 1.7e9 s
DT = 0.01
DT_NS = 10_000_000
N, n, l, m = 20, 2, 1, 1  # noqa: E741
DIMS = TrialShape(N=N, n=n, l=l, m=m, dt=DT)
EXTRA = 3  # messages before sample 0 and after sample N


def multiarray(values):
    layout = T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
    return T[MULTIARRAY](layout=layout, data=np.asarray(values, dtype=np.float64))


def joint_state(stamp: int, position, names=None):
    header = T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=stamp // NS, nanosec=stamp % NS), frame_id="rig"
    )
    position = np.asarray(position, dtype=np.float64)
    names = names if names is not None else [f"j{i}" for i in range(position.size)]
    empty = np.zeros(0, dtype=np.float64)
    return T[JOINT_STATE](header=header, name=names, position=position, velocity=empty, effort=empty)


def write_bag(directory: Path, messages, compression: CompressionMode | None = None) -> Path:
    """A rosbag2 directory (MCAP storage) of ``messages``: ``(topic, log time ns, message)``."""
    writer = Writer(directory, version=9, storage_plugin=StoragePlugin.MCAP)
    if compression is not None:
        writer.set_compression(compression, CompressionFormat.ZSTD)
    with writer:
        connections = {}
        for topic, stamp, msg in messages:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msg.__msgtype__, typestore=STORE)
            writer.write(connections[topic], stamp, STORE.serialize_cdr(msg, msg.__msgtype__))
    return directory


def the_mcap(directory: Path) -> Path:
    (mcap,) = directory.glob("*.mcap")
    return mcap


def lone_mcap(directory: Path, messages) -> Path:
    """The ``.mcap`` file alone (moved out of its bag directory)."""
    write_bag(directory, messages)
    target = directory.parent / f"{directory.name}.mcap"
    the_mcap(directory).rename(target)
    shutil.rmtree(directory)
    return target


def spec(**kw) -> MeasurementParams:
    base = {
        "y": SignalSource(topic="/rig/y", field="data"),
        "x": SignalSource(topic="/rig/x", field="data"),
        "u": SignalSource(topic="/rig/u", field="data"),
    }
    base.update(kw)
    return MeasurementParams(**base)


@pytest.fixture(scope="module")
def trial():
    """A trial's samples: ``y(0..N)``, ``x(0..N)``, ``u(0..N-1)`` (random numbers: every bit counts)."""
    rng = np.random.default_rng(7)
    return rng.standard_normal((N + 1, m)), rng.standard_normal((N + 1, n)), rng.standard_normal((N, l))


def grid_messages(trial, t0=T0, drop=(), jitter=None, u_topic="/rig/u"):
    """Multiarray messages of ``trial`` with stamps on the grid from ``t0`` (``jitter``: per-step ns
    added to the y and x stamps), ``EXTRA`` before (at rest) and after (held); ``drop``: steps of y
    left out."""
    y, x, u = trial
    out = []
    steps = range(-EXTRA, N + 1 + EXTRA)
    for j, s in enumerate(steps):
        k = min(max(s, 0), N)
        shift = 0 if jitter is None else int(jitter[j])
        if s not in drop:
            out.append(("/rig/y", t0 + s * DT_NS + shift, multiarray(y[k])))
        out.append(("/rig/x", t0 + s * DT_NS + shift, multiarray(x[k])))
    if u_topic:
        out += [(u_topic, t0 + s * DT_NS, multiarray(u[s])) for s in range(N)]
    return sorted(out, key=lambda item: item[1])


def digest(path: Path) -> dict[str, str]:
    files = sorted(path.rglob("*")) if path.is_dir() else [path]
    return {str(p): hashlib.sha256(p.read_bytes()).hexdigest() for p in files if p.is_file()}


def refused(path: Path, match: str, dims: TrialShape = DIMS, measurement: MeasurementParams | None = None) -> str:
    """Read ``path``, expecting a one-line MeasurementError that begins with the path and matches
    ``match``; the file is unchanged.  The message."""
    before = digest(path)
    with pytest.raises(MeasurementError, match=match) as info:
        read_measurement(path, dims, measurement if measurement is not None else spec())
    message = str(info.value)
    assert message.startswith(str(path)), message
    assert "\n" not in message and "Traceback" not in message
    assert digest(path) == before
    return message


@pytest.fixture(scope="module")
def exact_bag(tmp_path_factory, trial):
    return write_bag(tmp_path_factory.mktemp("exact") / "bag", grid_messages(trial))


# --- the exact oracles --------------------------------------------------------------------------


def test_exact_bag_gives_the_numbers_bit_for_bit(exact_bag, trial):
    y, x, u = trial
    got = read_measurement(exact_bag, DIMS, spec())
    assert np.array_equal(got.y, y) and np.array_equal(got.x, x) and np.array_equal(got.u, u)
    assert got.y.shape == (N + 1, m) and got.x.shape == (N + 1, n) and got.u.shape == (N, l)
    assert got.format == "ros2-mcap"
    assert got.topics == "y=/rig/y:data;x=/rig/x:data;u=/rig/u:data"
    assert got.t_start == 1.7e9 and got.t_end == pytest.approx(1.7e9 + N * DT, abs=1e-6)
    assert got.max_gap == 0.0
    assert got.messages == 2 * (N + 1 + 2 * EXTRA) + N
    assert got.sha256 == hashlib.sha256(the_mcap(exact_bag).read_bytes()).hexdigest()
    assert got.path == exact_bag.resolve()


def test_the_mcap_file_and_the_bag_directory_read_the_same(tmp_path, exact_bag):
    alone = tmp_path / "trial.mcap"
    shutil.copyfile(the_mcap(exact_bag), alone)
    a, b = read_measurement(exact_bag, DIMS, spec()), read_measurement(alone, DIMS, spec())
    assert np.array_equal(a.y, b.y) and np.array_equal(a.x, b.x) and np.array_equal(a.u, b.u)
    assert (a.sha256, a.topics, a.t_start, a.t_end, a.messages) == (b.sha256, b.topics, b.t_start, b.t_end, b.messages)
    assert b.path == alone.resolve()


def test_joint_state_header_stamps_and_fields_of_one_topic(tmp_path, trial):
    """y = position[0] and x = position[1:3] of one JointState topic, its header stamps on the grid
    while the log times lag by a few ms.  With the input a JointState too (stamped likewise), every
    signal has a header and auto takes the header stamps; with the input a Float64MultiArray (no
    header, on the log clock), auto takes the log times of all of them: one clock per trial."""
    y, x, u = trial
    rng = np.random.default_rng(1)
    msgs = []
    for s in range(-EXTRA, N + 1 + EXTRA):
        k = min(max(s, 0), N)
        stamp = T0 + s * DT_NS
        msgs.append(("/joint_states", stamp + int(rng.integers(1, 4_000_000)), joint_state(stamp, [y[k, 0], *x[k]])))
    for s in range(N):
        msgs.append(("/rig/u_js", T0 + s * DT_NS + int(rng.integers(1, 4_000_000)), joint_state(T0 + s * DT_NS, u[s])))
        msgs.append(("/rig/u", T0 + s * DT_NS, multiarray(u[s])))
    bag = write_bag(tmp_path / "js", sorted(msgs, key=lambda i: i[1]))
    headers = spec(
        y=SignalSource(topic="/joint_states", field="position[0]"),
        x=SignalSource(topic="/joint_states", field="position[1:3]"),
        u=SignalSource(topic="/rig/u_js", field="position"),
    )
    got = read_measurement(bag, DIMS, headers)
    assert np.array_equal(got.y, y) and np.array_equal(got.x, x) and np.array_equal(got.u, u)
    assert got.messages == (N + 1 + 2 * EXTRA) + N  # one topic's messages are counted once
    assert got.clock == "header" and got.notes == ("clock: header stamps for y, x, u",)
    # the input a Float64MultiArray: auto takes the log times for all (the lagging ones: interpolated)
    measurement = headers.model_copy(update={"u": SignalSource(topic="/rig/u", field="data")})
    got = read_measurement(bag, DIMS, measurement)
    assert got.clock == "log" and got.notes == ("clock: log times for y, x, u (u has no header)",)
    assert not np.array_equal(got.y, y) and got.max_gap > 0
    logged = read_measurement(bag, DIMS, measurement.model_copy(update={"clock": "log"}))
    assert np.array_equal(logged.y, got.y) and np.array_equal(logged.x, got.x) and np.array_equal(logged.u, got.u)
    assert logged.notes == ("clock: log times for y, x, u (measurement.clock: log)",)
    # clock: header fails on the input's Float64MultiArray, which has no header
    refused(
        bag,
        r"'/rig/u' \(std_msgs/msg/Float64MultiArray\) has no header.*clock: log or auto",
        measurement=measurement.model_copy(update={"clock": "header"}),
    )


def test_start_time_and_no_measured_input(tmp_path, trial):
    y, x, u = trial
    t0 = 1_700_000_123_450_000_000  # 1700000123.45 s: the decimal as written, to the ns
    bag = lone_mcap(tmp_path / "b", grid_messages(trial, t0=t0 - 2 * DT_NS, u_topic=None))
    got = read_measurement(bag, TrialShape(N - 2, n, l, m, DT), spec(u=None, start="time", start_time=1700000123.45))
    assert got.u is None
    assert np.array_equal(got.y, y[2 : N + 1]) and np.array_equal(got.x, x[2 : N + 1])
    assert got.t_start == 1700000123.45 and got.topics == "y=/rig/y:data;x=/rig/x:data"


def test_no_states_declared(exact_bag, trial):
    got = read_measurement(exact_bag, TrialShape(N, 0, l, m, DT), spec(x=None))
    assert got.x.shape == (N + 1, 0) and np.array_equal(got.y, trial[0])
    refused(exact_bag, r"measurement.x is set but the campaign measures no states", TrialShape(N, 0, l, m, DT))


def test_zstd_message_compression_and_chunk_compression(tmp_path, trial):
    """rosbag2's per-message zstd compression, and an MCAP with zstd chunks (as rosbag2's own
    MCAP storage writes them, here by mcap-ros2-support's writer), read the same numbers."""
    y, x, u = trial
    bag = write_bag(tmp_path / "message", grid_messages(trial), compression=CompressionMode.MESSAGE)
    got = read_measurement(bag, DIMS, spec())
    assert np.array_equal(got.y, y) and np.array_equal(got.x, x) and np.array_equal(got.u, u)

    from mcap.writer import CompressionType
    from mcap_ros2.writer import Writer as Ros2Writer

    path = tmp_path / "chunked.mcap"
    definition = STORE.generate_msgdef(MULTIARRAY, ros_version=2)[0]
    with open(path, "wb") as f:
        writer = Ros2Writer(f, compression=CompressionType.ZSTD)
        schema = writer.register_msgdef(MULTIARRAY, definition)
        for topic, stamp, msg in grid_messages(trial):
            writer.write_message(
                topic,
                schema,
                {"layout": {"dim": [], "data_offset": 0}, "data": msg.data.tolist()},
                log_time=stamp,
                publish_time=stamp,
            )
        writer.finish()
    got = read_measurement(path, DIMS, spec())
    assert np.array_equal(got.y, y) and np.array_equal(got.x, x) and np.array_equal(got.u, u)


@pytest.mark.parametrize(
    "options",
    [
        {"repeat_schemas": False, "use_statistics": False, "use_chunking": False},  # no summary section at all
        {},  # a summary (schemas, statistics) that lists no channel, in chunks without an index
    ],
    ids=["no summary", "a summary without channels"],
)
def test_an_mcap_without_summary_or_index(tmp_path, trial, options):
    """An MCAP with no summary section (a writer that could not seek back), or one whose summary
    lists no channel: read by reading through."""
    from mcap.writer import IndexType
    from mcap.writer import Writer as McapWriter
    from mcap_ros2._dynamic import serialize_dynamic

    y, x, u = trial
    definition = STORE.generate_msgdef(MULTIARRAY, ros_version=2)[0]
    encode = serialize_dynamic(MULTIARRAY, definition)[MULTIARRAY]
    path = tmp_path / "plain.mcap"
    with open(path, "wb") as f:
        writer = McapWriter(f, index_types=IndexType.NONE, repeat_channels=False, use_summary_offsets=False, **options)
        writer.start("ros2", "test")
        schema = writer.register_schema(MULTIARRAY, "ros2msg", definition.encode())
        ids = {}
        for topic, stamp, msg in grid_messages(trial):
            if topic not in ids:
                ids[topic] = writer.register_channel(topic, "cdr", schema)
            data = encode({"layout": {"dim": [], "data_offset": 0}, "data": msg.data.tolist()})
            writer.add_message(ids[topic], stamp, data, stamp)
        writer.finish()
    got = read_measurement(path, DIMS, spec())
    assert np.array_equal(got.y, y) and np.array_equal(got.x, x) and np.array_equal(got.u, u)
    refused(path, r"no topic '/nope'", measurement=spec(y=SignalSource(topic="/nope", field="data")))


# --- one clock per trial, on a bag of another writer (mcap_ros2's, message definitions written here) ---

#: sensor_msgs/msg/JointState and std_msgs/msg/Float64MultiArray as a ROS 2 bag stores them: the type's
#: .msg, then each type it uses after a line of 80 '=' and "MSG: pkg/Type"
SEPARATOR = "=" * 80
JOINT_STATE_MSGDEF = f"""std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] effort
{SEPARATOR}
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
{SEPARATOR}
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""
MULTIARRAY_MSGDEF = f"""std_msgs/MultiArrayLayout layout
float64[] data
{SEPARATOR}
MSG: std_msgs/MultiArrayLayout
std_msgs/MultiArrayDimension[] dim
uint32 data_offset
{SEPARATOR}
MSG: std_msgs/MultiArrayDimension
string label
uint32 size
uint32 stride
"""
EPOCH = 1_760_000_000 * NS  # 1.76e9 s
LATENCY = 300_000  # 0.3 ms, 3 % of the period: a message is logged this long after its header stamp


def mcap_ros2_bag(path: Path, y, x, u, latency: int = LATENCY, u_header: bool = False, t0: int = EPOCH) -> Path:
    """A bag written by mcap_ros2's writer, 100 Hz: ``y`` on /arm/y and ``x`` on /arm/x (``x`` None: no
    topic) as JointState ``position``, ``u`` on /arm/u as Float64MultiArray ``data`` (no header) or,
    with ``u_header``, as JointState ``position``.  The log times are on the grid from ``t0``; a
    header stamp is ``latency`` ns before its message's log time (a fixed recording delay)."""
    from mcap_ros2.writer import Writer as Ros2Writer

    def state(stamp: int, values) -> dict:
        values = [float(v) for v in values]
        time = {"sec": stamp // NS, "nanosec": stamp % NS}
        names = [f"j{i}" for i in range(len(values))]
        return {
            "header": {"stamp": time, "frame_id": "arm"},
            "name": names,
            "position": values,
            "velocity": [],
            "effort": [],
        }

    messages = []
    for s in range(-EXTRA, len(y) + EXTRA):
        k = min(max(s, 0), len(y) - 1)
        messages.append(("/arm/y", t0 + s * DT_NS, "js", state(t0 + s * DT_NS - latency, y[k])))
        if x is not None:
            messages.append(("/arm/x", t0 + s * DT_NS, "js", state(t0 + s * DT_NS - latency, x[k])))
    for s in range(len(u)):
        if u_header:
            messages.append(("/arm/u", t0 + s * DT_NS, "js", state(t0 + s * DT_NS - latency, u[s])))
        else:
            data = {"layout": {"dim": [], "data_offset": 0}, "data": [float(v) for v in u[s]]}
            messages.append(("/arm/u", t0 + s * DT_NS, "ma", data))
    with open(path, "wb") as f:
        writer = Ros2Writer(f)
        schemas = {
            "js": writer.register_msgdef(JOINT_STATE, JOINT_STATE_MSGDEF),
            "ma": writer.register_msgdef(MULTIARRAY, MULTIARRAY_MSGDEF),
        }
        for topic, log_time, kind, message in sorted(messages, key=lambda item: item[1]):
            writer.write_message(topic, schemas[kind], message, log_time=log_time, publish_time=log_time)
        writer.finish()
    return path


def arm(u_header: bool = False, **kw) -> MeasurementParams:
    return spec(
        y=SignalSource(topic="/arm/y", field="position"),
        x=SignalSource(topic="/arm/x", field="position"),
        u=SignalSource(topic="/arm/u", field="position" if u_header else "data"),
        **kw,
    )


def test_a_signal_without_a_header_puts_every_signal_on_the_log_clock(tmp_path, trial):
    """The input a Float64MultiArray (no header), y and x JointStates whose header stamps are 0.3 ms
    before their log times: under auto every signal is timed by its log time, so the latency shifts
    none against another and the samples are those of the same bag without latency, bit for bit
    (on a mix of clocks y and x would be 0.3 ms early against u, and interpolated)."""
    y, x, u = trial
    late = read_measurement(mcap_ros2_bag(tmp_path / "late.mcap", y, x, u), DIMS, arm())
    prompt = read_measurement(mcap_ros2_bag(tmp_path / "prompt.mcap", y, x, u, latency=0), DIMS, arm())
    for got in (late, prompt):
        assert np.array_equal(got.y, y) and np.array_equal(got.x, x) and np.array_equal(got.u, u)
        assert got.clock == "log" and got.notes == ("clock: log times for y, x, u (u has no header)",)
        assert got.t_start == EPOCH / NS and got.max_gap == 0.0
    # clock: header refuses the input, clock: log reads what auto read
    refused(
        tmp_path / "late.mcap",
        r"'/arm/u' \(std_msgs/msg/Float64MultiArray\) has no header",
        measurement=arm(clock="header"),
    )
    logged = read_measurement(tmp_path / "late.mcap", DIMS, arm(clock="log"))
    assert np.array_equal(logged.y, y) and logged.clock == "log"
    # outputs only (no x): the same rule for y and u
    got = read_measurement(
        mcap_ros2_bag(tmp_path / "y.mcap", y, None, u), TrialShape(N, 0, l, m, DT), arm().model_copy(update={"x": None})
    )
    assert np.array_equal(got.y, y) and got.notes == ("clock: log times for y, u (u has no header)",)


def test_every_signal_with_a_header_puts_every_signal_on_the_header_clock(tmp_path, trial):
    """Every signal a JointState: auto takes the header stamps (0.3 ms before the log times; sample 0
    is the input's first stamp), the same samples as clock: header."""
    y, x, u = trial
    bag = mcap_ros2_bag(tmp_path / "headers.mcap", y, x, u, u_header=True)
    for measurement in (arm(u_header=True), arm(u_header=True, clock="header")):
        got = read_measurement(bag, DIMS, measurement)
        assert np.array_equal(got.y, y) and np.array_equal(got.x, x) and np.array_equal(got.u, u)
        assert got.clock == "header" and got.t_start == (EPOCH - LATENCY) / NS
    assert got.notes == ("clock: header stamps for y, x, u (measurement.clock: header)",)
    assert read_measurement(bag, DIMS, arm(u_header=True)).notes == ("clock: header stamps for y, x, u",)
    # clock: log: every signal 0.3 ms late, sample 0 with them: the same samples again
    logged = read_measurement(bag, DIMS, arm(u_header=True, clock="log"))
    assert np.array_equal(logged.y, y) and logged.clock == "log" and logged.t_start == EPOCH / NS


def arm_campaign(out: Path, trials: int):
    """A campaign of the case study's dimensions at 100 Hz reading the topics of :func:`mcap_ros2_bag`."""
    from pipeline.campaign import Campaign
    from tests.helpers import CASE

    topics = [f"measurement.{s}={{topic: /arm/{s}, field: {'data' if s == 'u' else 'position'}}}" for s in "yxu"]
    return Campaign.start(out, overrides=[*CASE[:-1], f"trials={trials}", "plant.dt=0.01", *topics])


def play(u):
    """The case-study plant's trial on ``u``, as the machine would run it."""
    from stages.simulate import resolve_plant, resolve_reference, simulate

    return simulate(resolve_plant("case_study"), u, np.zeros(2), resolve_reference("case_study", len(u), 1), 0)


def test_record_logs_and_prints_the_clock(tmp_path):
    """A campaign's trial from such a bag (u without a header): the provenance logs the clock, record
    prints it, and the logged outputs are the plant's, not shifted by the latency."""
    from pipeline.store.log import read_log
    from tests.helpers import cli

    out = tmp_path / "rig"
    u0 = arm_campaign(out, 4).next_input().u
    sim = play(u0)
    bag = mcap_ros2_bag(tmp_path / "trial0.mcap", np.vstack([sim.y0, sim.y]), sim.x, u0)
    r = cli("record", out, bag, "--log-only")
    assert r.returncode == 0, r.stderr
    assert "clock: log times for y, x, u (u has no header)" in r.stdout.splitlines()
    (rec,) = read_log(out / "poilc.mcap").trials
    assert rec.measurement.clock == "log"
    assert rec.measurement.topics == "y=/arm/y:position;x=/arm/x:position;u=/arm/u:data"
    assert np.array_equal(rec.trial.y, sim.y) and np.array_equal(rec.trial.x, sim.x)


@pytest.mark.slow
def test_a_campaign_from_such_bags_learns_on_the_true_outputs(tmp_path):
    """Six trials of POILC from bags whose outputs' header stamps are 0.3 ms before their log times,
    the input without a header: each trial's measured error is the plant's true error on its input,
    bit for bit.  (On a mix of clocks they part from trial 0 on; over 30 trials the measured RMSE
    converged while the true one stayed 8.6 times it.)"""
    campaign = arm_campaign(tmp_path / "rig", 6)
    while not campaign.complete:
        nxt = campaign.next_input()
        sim = play(nxt.u)
        bag = mcap_ros2_bag(tmp_path / f"trial{nxt.trial}.mcap", np.vstack([sim.y0, sim.y]), sim.x, nxt.u)
        result = campaign.record(bag)
        assert result.error is None and result.rmse[-1] == float(np.sqrt(np.mean(sim.e**2)))
        assert result.notes == ("clock: log times for y, x, u (u has no header)",)
    assert result.rmse[-1] < 0.25 * result.rmse[0]  # it learns


# --- resampling ------------------------------------------------------------------------------


def test_one_dropped_message_is_bridged(tmp_path, trial):
    y, x, u = trial
    bag = write_bag(tmp_path / "drop", grid_messages(trial, drop=(7,)))
    got = read_measurement(bag, DIMS, spec())
    expected = y.copy()
    expected[7] = y[6] + 0.5 * (y[8] - y[6])
    assert np.array_equal(got.y, expected) and np.array_equal(got.x, x)
    assert got.max_gap == 2.0


def test_a_gap_longer_than_max_gap_is_refused(tmp_path, trial):
    bag = write_bag(tmp_path / "gap", grid_messages(trial, drop=(7, 8, 9)))
    refused(
        bag,
        r"y \(topic /rig/y\): a gap of 4 periods \(0\.04 s\) between the messages at 1700000000\.060000000 s "
        r"and 1700000000\.100000000 s, across sample 7 .*max_gap = 2\.5",
    )
    got = read_measurement(bag, DIMS, spec(max_gap=4))
    assert got.max_gap == 4.0


def test_smooth_signal_under_jitter_within_the_interpolation_bound(tmp_path):
    """The rig samples sin(w t) at the (jittered) stamped times; resampled onto the grid, each sample is
    within the linear interpolation bound h^2/8 max|f''| (h <= 1.4 periods) of sin(w t_k)."""
    rng = np.random.default_rng(3)
    w = 2 * np.pi * 1.0
    steps = np.arange(-EXTRA, N + 1 + EXTRA)
    stamps = T0 + steps * DT_NS + np.rint(rng.uniform(-0.2, 0.2, steps.size) * DT_NS).astype(np.int64)
    msgs = [("/rig/y", int(s), multiarray([np.sin(w * (s - T0) / NS)])) for s in stamps]
    msgs += [("/rig/u", T0 + k * DT_NS, multiarray([0.5])) for k in range(N)]
    bag = write_bag(tmp_path / "smooth", sorted(msgs, key=lambda i: i[1]))
    got = read_measurement(bag, TrialShape(N, 0, l, m, DT), spec(x=None))
    truth = np.sin(w * np.arange(N + 1) * DT)[:, None]
    bound = (1.4 * DT) ** 2 / 8 * w**2
    assert np.max(np.abs(got.y - truth)) <= bound
    assert 0.6 <= got.max_gap <= 1.4
    assert np.array_equal(got.u, np.full((N, 1), 0.5))


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    jitter=st.floats(0.0, 0.45),
    whole=st.integers(1, 4_000_000_000),
    ms=st.integers(0, 999),
    a=st.floats(-100, 100),
    b=st.floats(-50, 50),
)
def test_a_line_is_recovered_under_jitter_and_any_start(tmp_path_factory, seed, jitter, whole, ms, a, b):
    """Linear interpolation is exact on a line: y = a + b t (t seconds from sample 0), stamps moved by
    up to 0.45 periods (also the input's: the nearest message is still its own), any start time."""
    rng = np.random.default_rng(seed)
    t0 = whole * NS + ms * 1_000_000
    start_time = float(f"{whole}.{ms:03d}")
    steps = np.arange(-EXTRA, N + 1 + EXTRA)
    shift = np.rint(rng.uniform(-jitter, jitter, steps.size) * DT_NS).astype(np.int64)
    stamps = t0 + steps * DT_NS + shift
    line = lambda s: a + b * ((s - t0) / NS)  # noqa: E731
    u = rng.standard_normal(N)
    msgs = [("/rig/y", int(s), multiarray([line(s)])) for s in stamps]
    msgs += [("/rig/x", int(s), multiarray([line(s), -line(s)])) for s in stamps]
    u_shift = np.rint(rng.uniform(-jitter, jitter, N) * DT_NS).astype(np.int64)
    msgs += [("/rig/u", int(t0 + k * DT_NS + u_shift[k]), multiarray([u[k]])) for k in range(N)]
    bag = write_bag(tmp_path_factory.mktemp("line") / "bag", msgs)
    got = read_measurement(bag, DIMS, spec(start="time", start_time=start_time))
    truth = a + b * np.arange(N + 1) * DT
    assert np.max(np.abs(got.y[:, 0] - truth)) <= 1e-12 * max(1.0, abs(a) + abs(b))
    assert np.max(np.abs(got.x - np.c_[truth, -truth])) <= 1e-12 * max(1.0, abs(a) + abs(b))
    assert np.array_equal(got.u[:, 0], u)
    assert got.t_start == t0 / NS


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), size=st.integers(2, 40), dup=st.integers(0, 5))
def test_align_sorts_stably_and_drops_equal_duplicates(seed, size, dup):
    """Shuffled stamps with duplicates of equal value give what the sorted messages give."""
    rng = np.random.default_rng(seed)
    stamps = np.arange(-1, size + 2) * DT_NS
    values = rng.standard_normal((stamps.size, 2))
    extra = rng.integers(0, stamps.size, dup)
    s2, v2 = np.r_[stamps, stamps[extra]], np.r_[values, values[extra]]
    order = rng.permutation(s2.size)
    u = Signal("u", "/u", stamps[1 : size + 1], values[1 : size + 1, :1])
    ref = align(Signal("y", "/y", stamps, values), None, u, N=size - 1, dt=DT)
    got = align(Signal("y", "/y", s2[order], v2[order]), None, u, N=size - 1, dt=DT)
    assert np.array_equal(ref.y, got.y) and np.array_equal(ref.y, values[1 : size + 1])


def test_align_nearest_input_ties_take_the_earlier():
    stamps = np.arange(4, dtype=np.int64) * DT_NS
    u = Signal("u", "/u", np.array([0, 5_000_000, 15_000_000, 25_000_000]), np.arange(4.0)[:, None])
    y = Signal("y", "/y", stamps, np.zeros((4, 1)))
    got = align(y, None, u, N=3, dt=DT, start="time", start_time=0.0)
    # sample 1 (10 ms) is 5 ms from both 5 ms and 15 ms: the earlier; sample 2 likewise
    assert got.u[:, 0].tolist() == [0.0, 1.0, 2.0]
    with pytest.raises(AlignmentError, match=r"u \(topic /u\): no message within half a period of sample 2"):
        align(
            y,
            None,
            Signal("u", "/u", np.array([0, 10_000_000]), np.zeros((2, 1))),
            N=3,
            dt=DT,
            start="time",
            start_time=0.0,
        )


def test_ends_hold_half_a_period_and_no_more():
    stamps = np.array([4_000_000, 10_000_000, 16_000_000], dtype=np.int64)  # 0.4 period late, 0.4 early
    y = Signal("y", "/y", stamps, np.array([[1.0], [2.0], [3.0]]))
    got = align(y, None, None, N=2, dt=DT, start="time", start_time=0.0)
    assert got.y[:, 0].tolist() == [1.0, 2.0, 3.0]
    with pytest.raises(AlignmentError, match=r"no message for sample 0 .*the topic starts after the trial"):
        align(Signal("y", "/y", stamps + 2_000_000, y.values), None, None, N=2, dt=DT, start="time", start_time=0.0)
    with pytest.raises(AlignmentError, match=r"no message for sample 2 .*the topic ends before the trial"):
        align(Signal("y", "/y", stamps - 2_000_000, y.values), None, None, N=2, dt=DT, start="time", start_time=0.0)


def test_backwards_and_duplicate_stamps_in_a_bag(tmp_path, trial):
    y, x, u = trial
    msgs = grid_messages(trial)
    shuffled = msgs[::-1] + [m for m in msgs if m[0] == "/rig/y"][:5]  # backwards, and five repeated
    got = read_measurement(write_bag(tmp_path / "back", shuffled), DIMS, spec())
    assert np.array_equal(got.y, y) and np.array_equal(got.x, x) and np.array_equal(got.u, u)
    conflict = msgs + [("/rig/y", T0 + 4 * DT_NS, multiarray([123.0]))]
    refused(
        write_bag(tmp_path / "conflict", conflict),
        r"y \(topic /rig/y\): two messages at 1700000000\.040000000 s with different values",
    )


# --- bad inputs -------------------------------------------------------------------------------


def test_files_that_are_not_bags(tmp_path):
    random = tmp_path / "random.mcap"
    random.write_bytes(np.random.default_rng(0).bytes(5000))
    refused(random, r"random\.mcap: not an MCAP file")
    renamed = tmp_path / "trial.mcap"
    renamed.write_text("t,y,x1,x2,u\n0,1,2,3,4\n")
    refused(renamed, r"trial\.mcap: not an MCAP file")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    refused(empty, r"empty\.mcap: an empty file")
    fifo = tmp_path / "fifo.mcap"
    os.mkfifo(fifo)
    with pytest.raises(MeasurementError, match=r"fifo\.mcap: a FIFO, not a regular file"):
        read_measurement(fifo, DIMS, spec())


def test_damaged_bags(tmp_path, exact_bag):
    data = the_mcap(exact_bag).read_bytes()
    half = tmp_path / "half.mcap"
    half.write_bytes(data[: len(data) // 2])
    refused(half, r"half\.mcap: an incomplete MCAP file .*truncated, or still being recorded")
    scrambled = tmp_path / "scrambled.mcap"
    mid = len(data) // 2
    scrambled.write_bytes(data[:mid] + bytes(b ^ 0xFF for b in data[mid : mid + 64]) + data[mid + 64 :])
    refused(scrambled, r"scrambled\.mcap: ")
    # the footer intact but the summary cut: damaged
    chopped = tmp_path / "chopped.mcap"
    chopped.write_bytes(data[:200] + data[-(8 + 8 + 8 + 4 + 1 + 8) :])
    refused(chopped, r"chopped\.mcap: a damaged MCAP file")


@pytest.fixture(scope="module")
def protobuf_log(tmp_path_factory):
    """One of this package's own logs (protobuf messages in MCAP)."""
    from pipeline.config import load_config
    from pipeline.execution.trials import run

    out = tmp_path_factory.mktemp("pb") / "run"
    config, source = load_config(None, [f"out={out}", "trials=2", "designs=[ptype]", "N=5"])
    assert run(config, source, show_progress=False).status == "complete"
    return out / "ptype.mcap"


def test_an_mcap_that_is_not_ros2(protobuf_log):
    refused(
        protobuf_log,
        r"ptype\.mcap: not a ROS 2 bag: its messages are protobuf, not CDR .*/trial "
        r"\(poilc\.v1\.Trial\).*a log written by this package's run",
    )


def test_bag_directories(tmp_path, exact_bag):
    two = tmp_path / "two"
    shutil.copytree(exact_bag, two)
    shutil.copyfile(the_mcap(exact_bag), two / "second.mcap")
    refused(two, r"two: a bag of 2 \.mcap files \(bag\.mcap, second\.mcap\)")
    none = tmp_path / "none"
    none.mkdir()
    (none / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    refused(none, r"none: no \.mcap file in the bag directory")
    (none / "bag_0.db3").write_bytes(b"")
    refused(none, r"none: no \.mcap file .*sqlite3 storage")
    bare = tmp_path / "bare"
    bare.mkdir()
    shutil.copyfile(the_mcap(exact_bag), bare / "bag.mcap")
    refused(bare, r"bare: not a ROS 2 bag directory \(no metadata\.yaml\); it holds bag\.mcap")


def test_topics_and_fields(exact_bag, tmp_path, trial):
    refused(
        exact_bag,
        r"no topic '/rig/yy' \(measurement\.y\.topic\); the bag has /rig/u "
        r"\(std_msgs/msg/Float64MultiArray\), /rig/x .*, /rig/y ",
        measurement=spec(y=SignalSource(topic="/rig/yy", field="data")),
    )
    refused(
        exact_bag,
        r"measurement\.y\.field 'position' on '/rig/y': no field 'position' in the message of type "
        r"std_msgs/msg/Float64MultiArray \(its fields: layout, data\)",
        measurement=spec(y=SignalSource(topic="/rig/y", field="position")),
    )
    refused(
        exact_bag,
        r"'layout\.dims' on '/rig/y': no field 'dims' in layout of type std_msgs/msg/MultiArrayLayout \(its fields: "
        r"dim, data_offset\)",
        measurement=spec(y=SignalSource(topic="/rig/y", field="layout.dims")),
    )
    refused(
        exact_bag,
        r"'layout\.dim' on '/rig/y' gives 0 numbers per message; the campaign declares plant\.m = 1 "
        r"output$",
        measurement=spec(y=SignalSource(topic="/rig/y", field="layout.dim")),
    )
    refused(
        exact_bag,
        r"measurement\.x\.field 'data' on '/rig/x' gives 2 numbers per message; the campaign declares "
        r"plant\.n = 3 states",
        dims=TrialShape(N, 3, l, m, DT),
    )
    refused(
        exact_bag,
        r"measurement\.y\.field 'data\[1\]' on '/rig/y': data\[1\] is out of range: data has 1 element",
        measurement=spec(y=SignalSource(topic="/rig/y", field="data[1]")),
    )
    # a path that is not one is refused when the parameters are read, naming the key
    from pipeline.config import load_config
    from pipeline.errors import ConfigError

    with pytest.raises(ConfigError, match=r"measurement\.y\.field = 'data\[': 'data\[' is not a field path"):
        load_config(None, ["measurement.y={topic: /rig/y, field: 'data['}"])
    # layout.data_offset is a number (an integer): one channel, read as it is
    got = read_measurement(exact_bag, DIMS, spec(y=SignalSource(topic="/rig/y", field="layout.data_offset")))
    assert np.array_equal(got.y, np.zeros((N + 1, 1)))
    # a field of text is not numbers
    msgs = [("/js", T0 + s * DT_NS, joint_state(T0 + s * DT_NS, [1.0])) for s in range(N + 1)]
    msgs += [("/rig/u", T0 + s * DT_NS, multiarray([0.0])) for s in range(N)]
    js = write_bag(tmp_path / "js", msgs)
    refused(
        js,
        r"measurement\.y\.field 'name' on '/js': name is a list holding text \('j0'\), not a number",
        measurement=spec(y=SignalSource(topic="/js", field="name"), x=None),
        dims=TrialShape(N, 0, l, m, DT),
    )
    refused(
        js,
        r"'header\.frame_id' on '/js': header\.frame_id is text \('rig'\), not a number",
        measurement=spec(y=SignalSource(topic="/js", field="header.frame_id"), x=None),
        dims=TrialShape(N, 0, l, m, DT),
    )


def test_a_message_of_another_channel_count(tmp_path, trial):
    msgs = grid_messages(trial)
    i = next(j for j, item in enumerate(msgs) if item[0] == "/rig/x" and item[1] == T0 + 5 * DT_NS)
    msgs[i] = ("/rig/x", msgs[i][1], multiarray([1.0, 2.0, 3.0]))
    refused(
        write_bag(tmp_path / "b", msgs),
        r"measurement\.x\.field 'data': message 9 on '/rig/x' \(log time "
        r"1700000000\.050000000 s\) gives 3 numbers, the earlier messages 2",
    )


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_values_that_are_not_finite(tmp_path, trial, bad):
    msgs = grid_messages(trial)
    i = next(j for j, item in enumerate(msgs) if item[0] == "/rig/y" and item[1] == T0 + 4 * DT_NS)
    msgs[i] = ("/rig/y", msgs[i][1], multiarray([bad]))
    refused(
        write_bag(tmp_path / "b", msgs),
        r"y \(topic /rig/y\): the message at 1700000000\.040000000 s has a value "
        r"that is not finite",
    )


def test_missing_measurement_settings(exact_bag):
    refused(
        exact_bag,
        r"started without measurement\.y: record its trials as CSV, or start the campaign with "
        r"--set 'measurement\.y=",
        measurement=spec(y=None),
    )
    refused(exact_bag, r"plant\.n = 2\): set measurement\.x\.topic and measurement\.x\.field", measurement=spec(x=None))
    refused(
        exact_bag,
        r"measurement\.start: input .*set measurement\.u\.topic and measurement\.u\.field",
        measurement=spec(u=None),
    )
    with pytest.raises(MeasurementError, match=r"started without measurement\.y"):
        read_bag(exact_bag, DIMS, None)
    # a file that is no MCAP is said so first, whatever the campaign's settings
    fake = exact_bag.parent / "fake.mcap"
    fake.write_text("t,y\n0,1\n")
    with pytest.raises(MeasurementError, match=r"not an MCAP file"):
        read_bag(fake, DIMS, spec(y=None))


def test_topics_that_miss_samples(tmp_path, trial):
    late = [item for item in grid_messages(trial) if not (item[0] == "/rig/x" and item[1] < T0 + 2 * DT_NS)]
    refused(write_bag(tmp_path / "late", late), r"x \(topic /rig/x\): no message for samples 0 \.\. 1 .*starts after")
    early = [item for item in grid_messages(trial) if not (item[0] == "/rig/y" and item[1] > T0 + (N - 1) * DT_NS)]
    refused(write_bag(tmp_path / "early", early), r"y \(topic /rig/y\): no message for sample 20 .*ends before")
    gap_u = [item for item in grid_messages(trial) if not (item[0] == "/rig/u" and item[1] == T0 + 5 * DT_NS)]
    refused(write_bag(tmp_path / "u", gap_u), r"u \(topic /rig/u\): no message within half a period of sample 5")
    empty_topic = [item for item in grid_messages(trial) if item[0] != "/rig/y"]
    refused(write_bag(tmp_path / "noy", empty_topic), r"no topic '/rig/y'")


def test_parse_field_grammar():
    assert [str(s) for s in parse_field("position[0:2]")] == ["position[0:2]"]
    assert [str(s) for s in parse_field("points[3].x")] == ["points[3]", "x"]
    for bad in ("", "a..b", "a[", "a[-1]", "a[2:1]", "a[0:2].x", "1a", "a b"):
        with pytest.raises(ValueError):
            parse_field(bad)


def test_a_large_bag_is_read_whole(tmp_path):
    """A bag of 6,000 messages (3,000 JointState, 3,000 Float64MultiArray) is read whole.  (Its time is not
    asserted: a timed test fails on a loaded machine; it read in under a second here.)"""
    big = 2999
    msgs = [("/joint_states", T0 + k * DT_NS, joint_state(T0 + k * DT_NS, [k * 0.1, 1.0, 2.0])) for k in range(big + 1)]
    msgs += [("/rig/u", T0 + k * DT_NS, multiarray([float(k)])) for k in range(big)]
    bag = write_bag(tmp_path / "big", sorted(msgs, key=lambda i: i[1]))
    got = read_measurement(
        bag,
        TrialShape(big, 2, 1, 1, DT),
        spec(
            y=SignalSource(topic="/joint_states", field="position[0]"),
            x=SignalSource(topic="/joint_states", field="position[1:3]"),
        ),
    )
    assert got.messages == 2 * big + 1 and np.array_equal(got.y[:, 0], np.arange(big + 1) * 0.1)
    assert np.array_equal(got.x, np.tile([1.0, 2.0], (big + 1, 1)))


# --- the rig emulator --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def emulator():
    spec_ = importlib.util.spec_from_file_location("rig_emulator", EMULATOR)
    module = importlib.util.module_from_spec(spec_)
    spec_.loader.exec_module(module)
    return module


def fake_campaign(root: Path, measurement: dict, n_declared: int = 2) -> Path:
    """A campaign directory as ``run --set plant.name=external`` leaves it (only what the emulator reads)."""
    import json

    from pipeline.store.inputs import write_campaign_input

    campaign = root / "camp"
    campaign.mkdir(parents=True)
    params = {
        "N": N,
        "designs": ["ptype"],
        "plant": {"name": "external", "x0": None, "bound": 1e6, "n": n_declared, "l": 1, "m": 1, "dt": DT},
        "measurement": {
            "y": None,
            "x": None,
            "u": None,
            "start": "input",
            "start_time": None,
            "clock": "auto",
            "max_gap": 2.5,
            "u_tolerance": 1e-6,
            **measurement,
        },
    }
    manifest = {"params": params, "designs": {"ptype": {"trials_completed": 0, "trials_requested": 3}}}
    (campaign / "manifest.json").write_text(json.dumps(manifest))
    write_campaign_input(campaign, "ptype", 0, np.random.default_rng(5).uniform(-0.5, 0.5, (N, 1)))
    return campaign


@pytest.mark.parametrize("fmt,message", [("bag", "multiarray"), ("bag-dir", "joint_state"), ("csv", "multiarray")])
def test_emulator_writes_exactly_the_simulated_trial(tmp_path, emulator, fmt, message):
    from stages.simulate import resolve_plant, simulate

    field = "data" if message == "multiarray" else "position"
    measurement = {
        "y": {"topic": "/rig/y", "field": field},
        "x": {"topic": "/rig/x", "field": field},
        "u": {"topic": "/rig/u", "field": field},
    }
    campaign = fake_campaign(tmp_path, measurement)
    before = digest(campaign)
    assert emulator.main([str(campaign), "--format", fmt, "--message", message]) == 0
    assert digest(campaign) == before  # the campaign directory holds only its own files
    out = tmp_path / "camp-measured"
    (path,) = out.iterdir()
    assert path.name == {"bag": "ptype-trial0000.mcap", "bag-dir": "ptype-trial0000", "csv": "ptype-trial0000.csv"}[fmt]
    u = np.loadtxt(campaign / "inputs" / "ptype" / "u_0000.csv", delimiter=",", skiprows=1)[:, 1:]
    sim = simulate(resolve_plant("case_study"), u, np.zeros(2), np.zeros((N, 1)), 0)
    got = read_measurement(path, DIMS, MeasurementParams(**measurement))
    assert np.array_equal(got.y, np.vstack([sim.y0, sim.y])) and np.array_equal(got.x, sim.x)
    assert np.array_equal(got.u, u)
    if fmt != "csv":
        assert got.t_start == 1.7e9 and got.max_gap == 0.0


def test_emulator_noise_jitter_and_refusals(tmp_path, emulator, capsys):
    measurement = {"y": {"topic": "/rig/y", "field": "data"}, "u": {"topic": "/rig/u", "field": "data"}}
    campaign = fake_campaign(tmp_path, measurement, n_declared=0)
    out = tmp_path / "elsewhere"
    assert emulator.main([str(campaign), "--noise", "0.01", "--jitter", "0.3", "--out-dir", str(out)]) == 0
    got = read_measurement(out / "ptype-trial0000.mcap", TrialShape(N, 0, l, m, DT), MeasurementParams(**measurement))
    assert got.x.shape == (N + 1, 0) and 0 < got.max_gap < 1.6
    assert "trial 0 of 3 of 'ptype'" in capsys.readouterr().out
    assert emulator.main([str(campaign), "--out-dir", str(campaign / "inside")]) == 2
    assert "inside the campaign directory" in capsys.readouterr().err
    assert not (campaign / "inside").exists()
    assert emulator.main([str(campaign), "--message", "joint_state"]) == 2
    assert "measurement.y.field 'data'" in capsys.readouterr().err


# --- what a message the reader cannot use says (each check of the message loop) ---------------------


def raw_bag(path: Path, definition: bytes, messages, name: str = MULTIARRAY) -> Path:
    """An MCAP of ``messages`` (``(topic, log time ns, CDR bytes)``) with one message definition for all."""
    from mcap.writer import Writer as McapWriter

    with open(path, "wb") as f:
        writer = McapWriter(f)
        writer.start("ros2", "test")
        schema = writer.register_schema(name, "ros2msg", definition)
        ids: dict[str, int] = {}
        for topic, stamp, data in messages:
            if topic not in ids:
                ids[topic] = writer.register_channel(topic, "cdr", schema)
            writer.add_message(ids[topic], stamp, data, stamp)
        writer.finish()
    return path


def cdr(definition: str, name: str, **values) -> bytes:
    from mcap_ros2._dynamic import serialize_dynamic

    return serialize_dynamic(name, definition)[name](values)


def test_messages_the_reader_cannot_use(tmp_path, trial, monkeypatch):
    multiarray_definition = STORE.generate_msgdef(MULTIARRAY, ros_version=2)[0]
    y_only = spec(x=None, u=None, start="time", start_time=T0 / NS)
    dims = TrialShape(N, 0, l, m, DT)
    ok = cdr(multiarray_definition, MULTIARRAY, layout={"dim": [], "data_offset": 0}, data=[1.0])
    path = raw_bag(tmp_path / "definition.mcap", b"uint8[ data", [("/rig/y", T0, ok)])
    message = refused(path, "^", dims, y_only)
    assert message == (
        f"{path}: the message definition of '/rig/y' ({MULTIARRAY}) cannot be parsed ('uint8[' is an invalid"
        " message name. It should have the pattern '^[A-Z][A-Za-z0-9]*$')"
    )
    path = raw_bag(
        tmp_path / "cdr.mcap", multiarray_definition.encode(), [("/rig/y", T0, ok), ("/rig/y", T0 + 1, b"\0")]
    )
    message = refused(path, "^", dims, y_only)
    assert message.startswith(
        f"{path}: message 2 on '/rig/y' (log time 1700000000.000000001 s) cannot be decoded as {MULTIARRAY} ("
    ), message
    path = raw_bag(tmp_path / "late.mcap", multiarray_definition.encode(), [("/rig/y", 2**63 + 5, ok)])
    assert refused(path, "^", dims, y_only) == (
        f"{path}: message 1 on '/rig/y' (log time 9223372036.854775813 s) has the time {2**63 + 5} ns, beyond what a "
        "stamp holds"
    )
    header = "int32 header\nfloat64[] data\n"  # a field named header that is no Header
    path = raw_bag(
        tmp_path / "header.mcap",
        header.encode(),
        [("/rig/y", T0, cdr(header, "x/msg/H", header=1, data=[1.0]))],
        "x/msg/H",
    )
    assert refused(path, "^", dims, y_only) == (
        f"{path}: message 1 on '/rig/y' (log time 1700000000.000000000 s) has no header.stamp (sec, nanosec)"
    )
    two = cdr(multiarray_definition, MULTIARRAY, layout={"dim": [], "data_offset": 0}, data=[1.0, 2.0])
    path = raw_bag(tmp_path / "wide.mcap", multiarray_definition.encode(), [("/rig/y", T0, two)])
    assert refused(path, "^", dims, y_only) == (
        f"{path}: measurement.y.field 'data' on '/rig/y' gives 2 numbers per message; the campaign declares "
        "plant.m = 1 output (select them with an index or a slice, e.g. data[0:1])"
    )
    path = raw_bag(tmp_path / "none.mcap", multiarray_definition.encode(), [("/rig/y", T0, ok)])
    from mcap_ros2.decoder import DecoderFactory

    monkeypatch.setattr(DecoderFactory, "decoder_for", lambda self, encoding, schema: None)
    assert refused(path, "^", dims, y_only) == f"{path}: the messages of '/rig/y' cannot be decoded as ROS 2 messages"


def test_emulator_refuses_bag_settings_it_cannot_write(emulator):
    y, x, u = np.zeros((N + 1, 1)), np.zeros((N + 1, 2)), np.zeros((N, 1))
    data = {"topic": "/rig/y", "field": "data"}
    refusals = {
        "the campaign has no measurement.y: a bag needs it (start the campaign with --set measurement.y.topic=/rig/y "
        "--set measurement.y.field=data, and likewise measurement.x and measurement.u), or write --format csv": (
            {"y": None},
            x,
            "multiarray",
        ),
        "the campaign measures states (plant.n > 0) but has no measurement.x (topic and field)": (
            {"y": data},
            x,
            "multiarray",
        ),
        "measurement.start: input needs measurement.u (the applied input's topic and field)": (
            {"y": data, "start": "input"},
            None,
            "multiarray",
        ),
        "measurement.clock: header needs messages with a header: use --message joint_state": (
            {"y": data, "clock": "header"},
            None,
            "multiarray",
        ),
        "measurement.u.topic '/rig/y' is also the topic of y or x; the emulator publishes the applied input on a topic "
        "of its own": ({"y": data, "u": data}, None, "multiarray"),
    }
    for message, (measurement, states, kind) in refusals.items():
        params = {"plant": {"dt": DT}, "measurement": measurement}
        with pytest.raises(emulator.RigError) as exc:
            emulator.bag_messages(params, 0, y, states, u, kind, 0.0, np.random.default_rng(0))
        assert str(exc.value) == message
    params = {"plant": {"dt": DT}, "measurement": {"y": data, "u": {"topic": "/rig/u", "field": "data"}}}
    out = emulator.bag_messages(params, 1, y + 1, None, u + 2, "multiarray", 0.0, np.random.default_rng(0))
    assert len(out) == (N + 1 + 2 * 3) + N and [t for t, _, _ in out] == sorted(t for t, _, _ in out)
    assert out[0] == (1_700_003_600 * NS - 3 * DT_NS, "/rig/y", {"data": [1.0]})


def test_a_bag_at_another_rate_than_plant_dt_is_refused_naming_the_rate(tmp_path, trial):
    bag = lone_mcap(tmp_path / "b", grid_messages(trial))  # 100 Hz
    message = refused(bag, r".", dims=TrialShape(N=N, n=n, l=l, m=m, dt=0.02))  # read as 50 Hz
    for topic, name in (("/rig/y", "y"), ("/rig/x", "x"), ("/rig/u", "u")):
        assert f"; {topic} ({name}) has a message every 0.01 s (median), plant.dt = 0.02 s" in message, message
    message = refused(bag, r".", dims=TrialShape(N=N, n=n, l=l, m=m, dt=1.0))  # plant.dt left at its default
    assert "/rig/y (y) has a message every 0.01 s (median), plant.dt = 1 s" in message


def test_stamps_in_milliseconds_on_one_topic_are_named_as_such(tmp_path, trial):
    messages = [
        (topic, (stamp // 1_000_000) if topic == "/rig/u" else stamp, msg) for topic, stamp, msg in grid_messages(trial)
    ]
    bag = lone_mcap(tmp_path / "b", sorted(messages, key=lambda item: item[1]))
    message = refused(bag, r".")
    assert message.endswith(
        "; /rig/u (u) has a message every 1e-08 s (median), plant.dt = 0.01 s; its stamps look like milliseconds "
        "written as nanoseconds"
    ), message
    assert "/rig/y (y)" not in message and "/rig/x (x)" not in message  # the topics whose rate is right


def test_the_rate_hint_is_silent_at_the_right_rate(trial):
    from pipeline.measurement.ros2 import rate_hint

    stamps = T0 + DT_NS * np.arange(30) + np.random.default_rng(1).integers(-DT_NS // 5, DT_NS // 5, 30)
    signal = Signal("y", "/rig/y", stamps, np.zeros((30, 1)))
    assert rate_hint([signal], DT) == ""
    assert rate_hint([signal], DT * 1.4) == "" and rate_hint([signal], DT * 1.6) != ""


def test_a_message_that_decompresses_to_more_than_a_message_holds_is_refused(tmp_path, trial):
    """rosbag2's per-message zstd of 32 MiB of zeros (a few kB on disk): refused after 16 MiB, never
    decompressed whole."""
    import zstandard
    from mcap.writer import Writer as McapWriter
    from mcap_ros2._dynamic import serialize_dynamic

    definition = STORE.generate_msgdef(MULTIARRAY, ros_version=2)[0]
    encode = serialize_dynamic(MULTIARRAY, definition)[MULTIARRAY]
    bomb = zstandard.ZstdCompressor().compress(b"\0" * (32 << 20))
    path = tmp_path / "bomb.mcap"
    with open(path, "wb") as f:
        writer = McapWriter(f)
        writer.start("ros2", "test")
        schema = writer.register_schema(MULTIARRAY, "ros2msg", definition.encode())
        ids = {}
        for i, (topic, stamp, msg) in enumerate(grid_messages(trial)):
            if topic not in ids:
                ids[topic] = writer.register_channel(topic, "cdr", schema)
            data = bomb if i == 0 else encode({"layout": {"dim": [], "data_offset": 0}, "data": msg.data.tolist()})
            writer.add_message(ids[topic], stamp, data, stamp)
        writer.finish()
    assert path.stat().st_size < 100_000
    refused(path, r"decompresses to more than 16 MiB, more than a message of a measured trial holds")
