"""A rig emulator: a simulated machine that plays a campaign's inputs and writes what it "measured".

It stands in for a real machine when trying out a campaign (``plant.name: external``, see
``docs/rig.md``) end to end, without hardware::

    python examples/rig_emulator.py CAMPAIGN_DIR [--design D] [--format bag|bag-dir|csv]
        [--message multiarray|joint_state] [--noise SIGMA] [--jitter FRACTION_OF_PERIOD] [--seed S]
        [--plant case_study] [--out-dir DIR] [--trials K]
        [--record [--record-args ARGS | --record-with python]]

For the next trial ``k`` of design ``D`` (``designs.D.trials_completed`` of CAMPAIGN_DIR/manifest.json)
it reads the input ``CAMPAIGN_DIR/inputs/D/u_KKKK.csv``, runs the plant (``--plant``: a key of the
package's plant registry or ``module:attribute``) from ``plant.x0`` (zeros when not given) for
``N`` steps exactly as the simulate stage does (``x(t+1) = step(x(t), u(t))``, ``y(t) = output(x(t))``),
adds Gaussian noise of standard deviation ``--noise`` to the outputs, and writes the measured trial
to ``--out-dir`` (default: ``<campaign>-measured`` beside the campaign directory, never inside it)
as ``D-trialKKKK.mcap`` (``bag``), ``D-trialKKKK/`` (``bag-dir``: a rosbag2 directory) or
``D-trialKKKK.csv`` (``csv``).

A bag has the topics and fields the campaign's ``measurement`` section names (``y``, ``x`` when
``plant.n > 0``, ``u`` when set), as ``std_msgs/msg/Float64MultiArray`` (``--message multiarray``,
field ``data`` or ``data[i]``/``data[i:j]``, stamped by the bag's log time) or
``sensor_msgs/msg/JointState`` (``--message joint_state``, fields ``position``, ``velocity`` or
``effort``, optionally indexed, with header stamps equal to the log time).  Sample ``k`` is at
``t0 + k*dt`` exactly, in integer nanoseconds; ``t0`` is ``measurement.start_time`` for
``start: time`` and ``1_700_000_000 s + 3600 s * k`` otherwise.  Three samples before the trial (the
plant at rest: ``x0`` and its output) and three after (the last values held) are written too; the
applied input ``u(0..N-1)`` is published at the input's sample times.  ``--jitter F`` moves each
output and state stamp by a uniform amount within ``+-F`` periods (the values stay those of the
nominal instants, as a rig whose time stamps are noisy); the input's stamps are not moved.  A CSV
has the columns ``t, y.., x1..xn, u..`` (``x`` only when ``plant.n > 0``), every value as the shortest
decimal that reads back to the same float, ``u`` empty in the last row.

With ``--record`` it then runs ``python -m pipeline record CAMPAIGN_DIR FILE --design D`` and stops
at a non-zero exit (with its exit code); with ``--record-with python`` it records through the
package's Python API in its own process instead (``Campaign.open(CAMPAIGN_DIR).record(FILE,
design=D)``, the log only: what a rig script written in Python does, without a process per trial),
and stops at the first refusal (exit 2).  ``--trials K`` repeats play and record ``K`` times.  One
line is printed per trial.  No part of the package imports this script.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
from decimal import Decimal
from pathlib import Path

import numpy as np

try:
    from stages.errors import StageError
    from stages.simulate import resolve_plant, simulate
except ImportError:  # run from a checkout without the package installed
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    from stages.errors import StageError
    from stages.simulate import resolve_plant, simulate

NS = 1_000_000_000
#: the start of trial k when the campaign starts at the first input message: 1_700_000_000 s + k hours
EPOCH_NS = 1_700_000_000 * NS
TRIAL_SPACING_NS = 3600 * NS
#: samples written before sample 0 (the plant at rest) and after sample N (the last values held)
BEFORE, AFTER = 3, 3
MULTIARRAY = "std_msgs/msg/Float64MultiArray"
JOINT_STATE = "sensor_msgs/msg/JointState"
JOINT_FIELDS = ("position", "velocity", "effort")


class RigError(Exception):
    """Something about the campaign or the arguments the emulator cannot work with (one line, exit 2)."""


class Complete(RigError):
    """All trials of the design are recorded: nothing to play."""


def seconds_to_ns(value) -> int:
    """Seconds (as written) to integer nanoseconds, as the package's bag reader computes them."""
    return int((Decimal(repr(float(value))) * NS).to_integral_value())


# --- the campaign -----------------------------------------------------------------------------


def read_manifest(campaign: Path) -> dict:
    path = campaign / "manifest.json"
    try:
        manifest = json.loads(path.read_text())
    except FileNotFoundError:
        raise RigError(
            f"{path}: not found; CAMPAIGN_DIR is the directory `python -m pipeline run --set "
            f"plant.name=external ...` made"
        ) from None
    except (OSError, ValueError) as exc:
        raise RigError(f"{path}: cannot read it ({exc})") from None
    params = manifest.get("params") or {}
    if (params.get("plant") or {}).get("name") != "external":
        raise RigError(
            f"{campaign}: not a campaign (plant.name is {(params.get('plant') or {}).get('name')!r}, not external)"
        )
    return manifest


def choose_design(manifest: dict, design: str | None) -> str:
    designs = list(manifest["params"].get("designs") or [])
    if design is None:
        if len(designs) != 1:
            raise RigError(f"the campaign has the designs {', '.join(designs)}: choose one with --design")
        return designs[0]
    if design not in designs:
        raise RigError(f"--design {design}: not a design of the campaign ({', '.join(designs)})")
    return design


def next_trial(campaign: Path, manifest: dict, design: str) -> tuple[int, int | None, Path]:
    """``(k, requested, input file)``: the trial to play next, the trials requested and its input."""
    entry = (manifest.get("designs") or {}).get(design) or {}
    folder = campaign / "inputs" / design
    files = sorted(folder.glob("u_[0-9][0-9][0-9][0-9].csv"))
    highest = int(files[-1].stem[2:]) if files else None
    k = entry.get("trials_completed", highest)
    if k is None:
        raise RigError(f"{folder}: no input file u_KKKK.csv to play")
    requested = entry.get("trials_requested")
    if requested is not None and k >= requested:
        raise Complete(f"all {requested} trials of {design!r} are recorded")
    path = folder / f"u_{k:04d}.csv"
    if not path.is_file():
        raise RigError(
            f"{path}: not found; {design!r} has {k} trials recorded, so its next input is u_{k:04d}.csv"
            + (f" (the highest input file is u_{highest:04d}.csv)" if highest is not None else "")
        )
    if highest is not None and highest != k:
        print(
            f"note: {design!r} has {k} trials recorded; playing u_{k:04d}.csv, not the highest u_{highest:04d}.csv",
            file=sys.stderr,
        )
    return k, requested, path


def read_input(path: Path, N: int, l: int) -> np.ndarray:  # noqa: E741
    """The input ``u(0..N-1)`` of an input file (header ``t,u`` or ``t,u1,..,ul``)."""
    rows = [row for row in csv.reader(io.StringIO(path.read_text())) if row]
    names = ["u"] if l == 1 else [f"u{i}" for i in range(1, l + 1)]
    if not rows or [c.strip() for c in rows[0]] != ["t", *names]:
        raise RigError(f"{path}: expected the header {','.join(['t', *names])}")
    body = rows[1:]
    if len(body) != N:
        raise RigError(f"{path}: {len(body)} rows; expected N = {N} (t = 0 .. {N - 1})")
    try:
        table = np.array([[float(c) for c in row] for row in body])
    except ValueError as exc:
        raise RigError(f"{path}: {exc}") from None
    if table.shape != (N, l + 1) or not np.array_equal(table[:, 0], np.arange(N)):
        raise RigError(f"{path}: expected rows t = 0 .. {N - 1} with {l} value(s) each")
    return table[:, 1:]


# --- the machine ------------------------------------------------------------------------------


def run_plant(plant_name: str, params: dict, u: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """``(x(0..N), y(0..N))`` of the plant driven by ``u``, as :func:`stages.simulate.simulate`."""
    try:
        plant = resolve_plant(plant_name, "--plant")
    except Exception as exc:  # an unknown key, a module that does not import
        raise RigError(str(exc)) from None
    declared = params["plant"]
    for key in ("l", "m"):
        if getattr(plant, key) != declared.get(key):
            raise RigError(
                f"--plant {plant_name}: {key} = {getattr(plant, key)}, the campaign declares "
                f"plant.{key} = {declared.get(key)}"
            )
    if declared.get("n") not in (0, plant.n):
        raise RigError(
            f"--plant {plant_name}: n = {plant.n} states, the campaign measures plant.n = {declared.get('n')} "
            f"(0 or {plant.n})"
        )
    x0 = np.zeros(plant.n) if declared.get("x0") is None else np.asarray(declared["x0"], dtype=float)
    if x0.shape != (plant.n,):
        raise RigError(f"plant.x0 has {x0.size} values; --plant {plant_name} has n = {plant.n} states")
    try:
        trial = simulate(plant, u, x0, np.zeros((u.shape[0], plant.m)), k, bound=declared.get("bound") or 1e6)
    except StageError as exc:  # the plant diverged or raised
        raise RigError(f"the machine (--plant {plant_name}) failed: {exc}") from None
    return trial.x, np.vstack([trial.y0[None, :], trial.y])


# --- writing ------------------------------------------------------------------------------------


def _names(prefix: str, count: int) -> list[str]:
    return [prefix] if count == 1 else [f"{prefix}{i}" for i in range(1, count + 1)]


def csv_text(y: np.ndarray, x: np.ndarray | None, u: np.ndarray) -> str:
    """The measured trial as CSV: ``t, y.., x1..xn, u..``, shortest round-trip decimals."""
    N = u.shape[0]
    header = [
        "t",
        *_names("y", y.shape[1]),
        *([f"x{i}" for i in range(1, x.shape[1] + 1)] if x is not None else []),
        *_names("u", u.shape[1]),
    ]
    lines = [",".join(header)]
    for t in range(N + 1):
        cells = [str(t), *(repr(float(v)) for v in y[t])]
        if x is not None:
            cells += [repr(float(v)) for v in x[t]]
        cells += [repr(float(v)) for v in u[t]] if t < N else [""] * u.shape[1]
        lines.append(",".join(cells))
    return "\n".join(lines) + "\n"


def _placement(name: str, field: str, count: int, message: str) -> tuple[str, int]:
    """Where a signal of ``count`` channels goes in a message: ``(array field, first index)``."""
    from pipeline.measurement.ros2 import parse_field

    try:
        steps = parse_field(field)
    except ValueError as exc:
        raise RigError(f"measurement.{name}.field: {exc}") from None
    allowed = ("data",) if message == "multiarray" else JOINT_FIELDS
    kind = MULTIARRAY if message == "multiarray" else JOINT_STATE
    if len(steps) != 1 or steps[0].name not in allowed:
        raise RigError(
            f"measurement.{name}.field {field!r}: the emulator writes {kind} (--message {message}), whose "
            f"numbers are {', '.join(allowed)}, optionally indexed; choose another --message or field"
        )
    step = steps[0]
    if step.index is not None:
        if count != 1:
            raise RigError(f"measurement.{name}.field {field!r} selects one number; the campaign declares {count}")
        return step.name, step.index
    if step.slice is not None:
        lo, hi = step.slice
        lo = lo or 0
        if hi is not None and hi - lo != count:
            raise RigError(
                f"measurement.{name}.field {field!r} selects {hi - lo} numbers; the campaign declares {count}"
            )
        return step.name, lo
    return step.name, 0


def _refuse_bag_measurement(meas: dict, x: np.ndarray | None, message: str) -> None:
    """Refuse a campaign's measurement section that a bag of ``--message`` cannot meet."""
    if meas.get("y") is None:
        raise RigError(
            "the campaign has no measurement.y: a bag needs it (start the campaign with --set "
            "measurement.y.topic=/rig/y --set measurement.y.field=data, and likewise measurement.x and "
            "measurement.u), or write --format csv"
        )
    if x is not None and meas.get("x") is None:
        raise RigError("the campaign measures states (plant.n > 0) but has no measurement.x (topic and field)")
    if meas.get("start") == "input" and meas.get("u") is None:
        raise RigError("measurement.start: input needs measurement.u (the applied input's topic and field)")
    if meas.get("clock") == "header" and message != "joint_state":
        raise RigError("measurement.clock: header needs messages with a header: use --message joint_state")


def _sampled_topics(meas: dict, y: np.ndarray, x: np.ndarray | None, message: str) -> dict[str, dict]:
    """``{topic: {(array field, first index): values}}`` of the outputs and states; the input's topic must differ."""
    signals = [("y", meas["y"], y), ("x", meas.get("x"), x)]
    sampled: dict[str, dict] = {}
    for name, source, values in signals:
        if source is None or values is None:
            continue
        field, first = _placement(name, source["field"], values.shape[1], message)
        sampled.setdefault(source["topic"], {})[(field, first)] = values
    if meas.get("u") is not None:
        if meas["u"]["topic"] in sampled:
            raise RigError(
                f"measurement.u.topic {meas['u']['topic']!r} is also the topic of y or x; the emulator "
                f"publishes the applied input on a topic of its own"
            )
    return sampled


def bag_messages(
    params: dict,
    k: int,
    y: np.ndarray,
    x: np.ndarray | None,
    u: np.ndarray,
    message: str,
    jitter: float,
    rng: np.random.Generator,
) -> list[tuple[int, str, dict]]:
    """``(stamp ns, topic, {array field: values})`` of every message of the trial, in time order."""
    meas = params.get("measurement") or {}
    N, dt_ns = u.shape[0], seconds_to_ns(params["plant"]["dt"])
    _refuse_bag_measurement(meas, x, message)
    if meas.get("start") == "time":
        t0 = seconds_to_ns(meas["start_time"])  # sample 0 at start_time
    else:
        t0 = EPOCH_NS + k * TRIAL_SPACING_NS
    sampled = _sampled_topics(meas, y, x, message)
    out = []
    steps = np.arange(-BEFORE, N + 1 + AFTER)
    for topic, parts in sampled.items():
        shift = np.zeros(steps.size, dtype=np.int64)
        if jitter:
            shift = np.rint(rng.uniform(-jitter, jitter, steps.size) * dt_ns).astype(np.int64)
        for j, s in enumerate(steps):
            sample = min(max(int(s), 0), N)  # at rest before 0, held after N
            fields: dict[str, list[float]] = {}
            for (field, first), values in parts.items():
                row = fields.setdefault(field, [])
                need = first + values.shape[1]
                row.extend([0.0] * (need - len(row)))
                row[first:need] = [float(v) for v in values[sample]]
            out.append((t0 + int(s) * dt_ns + int(shift[j]), topic, fields))
    if meas.get("u") is not None:
        field, first = _placement("u", meas["u"]["field"], u.shape[1], message)
        for t in range(N):
            row = [0.0] * first + [float(v) for v in u[t]]
            out.append((t0 + t * dt_ns, meas["u"]["topic"], {field: row}))
    out.sort(key=lambda item: item[0])
    return out


def write_bag(directory: Path, messages: list[tuple[int, str, dict]], message: str) -> None:
    """A rosbag2 directory (MCAP storage) at ``directory`` holding ``messages``."""
    try:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise RigError('writing a ROS 2 bag needs rosbags: pip install -e ".[rig]" (or use --format csv)') from None

    store = get_typestore(Stores.ROS2_HUMBLE)
    types = store.types
    msgtype = MULTIARRAY if message == "multiarray" else JOINT_STATE
    with Writer(directory, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connections = {}
        for topic in dict.fromkeys(topic for _, topic, _ in messages):
            connections[topic] = writer.add_connection(topic, msgtype, typestore=store)
        for stamp, topic, fields in messages:
            if message == "multiarray":
                layout = types["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
                msg = types[MULTIARRAY](layout=layout, data=np.array(fields["data"], dtype=np.float64))
            else:
                width = max(len(v) for v in fields.values())
                arrays = {f: np.array(fields.get(f, []), dtype=np.float64) for f in JOINT_FIELDS}
                header = types["std_msgs/msg/Header"](
                    stamp=types["builtin_interfaces/msg/Time"](sec=stamp // NS, nanosec=stamp % NS), frame_id="rig"
                )
                msg = types[JOINT_STATE](header=header, name=[f"joint{i}" for i in range(width)], **arrays)
            writer.write(connections[topic], stamp, store.serialize_cdr(msg, msgtype))


def place(tmp: Path, target: Path) -> None:
    """Move the finished ``tmp`` to ``target``, replacing an earlier output of the emulator there."""
    if target.is_dir() and not target.is_symlink():
        ours = all(p.name == "metadata.yaml" or p.suffix == ".mcap" for p in target.iterdir())
        if not ours:
            raise RigError(f"{target}: exists and holds other files than a bag; not replacing it")
        shutil.rmtree(target)
    elif target.exists() and tmp.is_dir():
        raise RigError(f"{target}: exists and is not a bag directory; not replacing it")
    os.replace(tmp, target)


def write_trial(
    out_dir: Path, design: str, k: int, fmt: str, message: str, params: dict, y, x, u, jitter: float, rng
) -> Path:
    """Write the measured trial ``k`` in format ``fmt``; its path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = f"{design}-trial{k:04d}"
    target = out_dir / (stem + {"csv": ".csv", "bag": ".mcap", "bag-dir": ""}[fmt])
    with tempfile.TemporaryDirectory(prefix=f".{stem}-", dir=out_dir) as scratch:
        scratch = Path(scratch)
        if fmt == "csv":
            tmp = scratch / "trial.csv"
            tmp.write_text(csv_text(y, x, u))
        else:
            bag = scratch / stem
            write_bag(bag, bag_messages(params, k, y, x, u, message, jitter, rng), message)
            tmp = bag
            if fmt == "bag":
                tmp = bag / f"{stem}.mcap"
        place(tmp, target)
    return target


# --- the loop -----------------------------------------------------------------------------------


def default_out_dir(campaign: Path) -> Path:
    campaign = campaign.resolve()
    return campaign.parent / f"{campaign.name}-measured"


def play(args, campaign: Path, out_dir: Path) -> tuple[Path, int, int | None, str]:
    manifest = read_manifest(campaign)
    params = manifest["params"]
    design = choose_design(manifest, args.design)
    k, requested, input_path = next_trial(campaign, manifest, design)
    plant = params["plant"]
    N, l = int(params["N"]), int(plant["l"])  # noqa: E741
    u = read_input(input_path, N, l)
    x, y = run_plant(args.plant, params, u, k)
    rng = np.random.default_rng([args.seed, k])
    if args.noise:
        y = y + rng.normal(0.0, args.noise, y.shape)
    measured_x = x if plant.get("n") else None
    path = write_trial(out_dir, design, k, args.format, args.message, params, y, measured_x, u, args.jitter, rng)
    return path, k, requested, design


def parse_args(argv):
    parser = argparse.ArgumentParser(prog="rig_emulator.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("campaign", metavar="CAMPAIGN_DIR", type=Path)
    parser.add_argument("--design", metavar="D", help="the design to play (needed when the campaign has several)")
    parser.add_argument(
        "--format",
        choices=("bag", "bag-dir", "csv"),
        default="bag",
        help="a .mcap file (default), a rosbag2 directory, or a CSV",
    )
    parser.add_argument(
        "--message",
        choices=("multiarray", "joint_state"),
        default="multiarray",
        help="std_msgs/msg/Float64MultiArray (log times, default) or sensor_msgs/msg/JointState (header stamps)",
    )
    parser.add_argument("--noise", metavar="SIGMA", type=float, default=0.0, help="output noise standard deviation")
    parser.add_argument(
        "--jitter",
        metavar="FRACTION",
        type=float,
        default=0.0,
        help="output and state stamps moved uniformly within +-FRACTION of a period (< 0.5)",
    )
    parser.add_argument("--seed", metavar="S", type=int, default=0, help="seed of the noise and the jitter")
    parser.add_argument("--plant", default="case_study", help="the machine: a plant registry key or module:attribute")
    parser.add_argument(
        "--out-dir",
        metavar="DIR",
        type=Path,
        help="where the measured files go (default: CAMPAIGN_DIR/../<campaign>-measured)",
    )
    parser.add_argument("--trials", metavar="K", type=int, default=1, help="trials to play (and record) in a row")
    parser.add_argument(
        "--record",
        action="store_true",
        help="record each trial: python -m pipeline record CAMPAIGN_DIR FILE --design D",
    )
    parser.add_argument(
        "--record-with",
        choices=("command", "python"),
        default="command",
        help="record by the command line (python -m pipeline record, the default) or by the Python API "
        "in this process (pipeline.campaign.Campaign: the log only, no process per trial)",
    )
    parser.add_argument(
        "--record-args",
        metavar="ARGS",
        default="",
        help="more options for each record, e.g. --record-args='--log-only' (faster: no tables, "
        "figures or timeline after each trial)",
    )
    args = parser.parse_args(argv)
    if not (args.noise >= 0 and np.isfinite(args.noise)):
        parser.error("--noise: expected a finite SIGMA >= 0")
    if not 0 <= args.jitter < 0.5:
        parser.error("--jitter: expected a fraction of the period in [0, 0.5)")
    if args.trials < 1:
        parser.error("--trials: expected K >= 1")
    if args.trials > 1 and not args.record:
        parser.error("--trials K > 1 needs --record (without it the next input does not change)")
    if args.record_with == "python" and args.record_args:
        parser.error("--record-args are options of the command; --record-with python takes none")
    return args


def record_in_process(campaign: Path, path: Path, design: str, line: str) -> int:
    """Record ``path`` as the next trial of ``design`` through the package's Python API; print the
    trial's line and, after the last trial, that the campaign is complete.  A refusal is printed as
    the command prints it (``error: ...``) and gives exit code 2; a design whose stages failed on the
    trial gives 1, as ``record`` does."""
    from pipeline.campaign import Campaign
    from pipeline.errors import PipelineError

    try:
        result = Campaign.open(campaign).record(path, design=design)
    except PipelineError as exc:
        print(f"{line}; record refused: error: {exc}", flush=True)
        return 2
    if result.error is not None:  # the design's stages failed on this trial: it ended, as in a run
        print(f"{line}; recorded, and the design failed: {result.error}", flush=True)
        return 1
    print(f"{line}; recorded (RMSE {result.rmse[-1]:.6g})", flush=True)
    if result.complete:
        print(f"campaign complete: {result.trials} of {result.trials} trials of {design!r} recorded", flush=True)
    return 0


def main(argv=None) -> int:
    args = parse_args(argv)
    campaign = args.campaign
    out_dir = (args.out_dir or default_out_dir(campaign)).resolve()
    root = campaign.resolve()
    if out_dir == root or root in out_dir.parents:
        print(
            f"rig_emulator: --out-dir {out_dir} is inside the campaign directory {root}, which holds only its "
            f"own files; choose another",
            file=sys.stderr,
        )
        return 2
    for i in range(args.trials):
        try:
            path, k, requested, design = play(args, campaign, out_dir)
        except Complete as exc:
            print(f"rig_emulator: {exc}", file=sys.stderr if i == 0 else sys.stdout)
            return 2 if i == 0 else 0
        except RigError as exc:
            print(f"rig_emulator: {exc}", file=sys.stderr)
            return 2
        line = (
            f"trial {k}{f' of {requested}' if requested else ''} of {design!r}: played "
            f"inputs/{design}/u_{k:04d}.csv, wrote {path}"
        )
        if not args.record:
            print(line, flush=True)
            continue
        if args.record_with == "python":
            code = record_in_process(campaign, path, design, line)
            if code:
                return code
            continue
        done = subprocess.run(
            [
                sys.executable,
                "-m",
                "pipeline",
                "record",
                str(campaign),
                str(path),
                "--design",
                design,
                *shlex.split(args.record_args),
            ],
            capture_output=True,
            text=True,
        )
        if done.returncode != 0:
            said = (done.stderr.strip() or done.stdout.strip() or "(no message)").splitlines()[-1]
            print(f"{line}; record exited {done.returncode}: {said}", flush=True)
            return done.returncode
        rmse = [s for s in done.stdout.splitlines() if "RMSE" in s or "rmse" in s]
        print(f"{line}; recorded{f' ({rmse[0].strip()})' if rmse else ''}", flush=True)
        for said in done.stdout.splitlines():
            if said.startswith("campaign complete"):
                print(said, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
