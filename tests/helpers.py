"""What many test modules need: the repository's root, and the command line in a fresh process.

Fixtures live in ``tests/conftest.py``; scripts and modules that tests hand to a child process
(a plant that kills its process, a module slow to import, ``kill_at.py``) live in
``tests/support/``.  No test module imports from another test module: what two of them share
belongs here or in ``conftest.py``.
"""

from __future__ import annotations

import hashlib
import os
import re
import signal
import subprocess
import sys
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
"""The repository's root: the commands run from here, as a user's would."""

SUPPORT = ROOT / "tests" / "support"
"""Scripts and modules that tests run in child processes."""

EMULATOR = ROOT / "examples" / "rig_emulator.py"
"""The rig emulator: a simulated machine in its own process (docs/rig.md)."""


def cli_env(extra_path: str | Path | None = None, unset: Iterable[str] = (), **variables: str) -> dict[str, str]:
    """This process's environment without the variables named in ``unset``, with the repository (and
    ``extra_path``) first on ``PYTHONPATH``, so that ``tests.support`` plants and ``module:attribute``
    names import in the child, and with ``variables`` set."""
    path = os.pathsep.join(str(p) for p in (ROOT, extra_path) if p is not None)
    base = {k: v for k, v in os.environ.items() if k not in set(unset)}
    return {**base, "PYTHONPATH": path, **variables}


def run_cli(
    *args: object,
    cwd: str | Path = ROOT,
    env: dict[str, str] | None = None,
    extra_path: str | Path | None = None,
    unset: Iterable[str] = (),
    timeout: float = 600,
) -> subprocess.CompletedProcess[str]:
    """``python -m pipeline ARGS`` in a fresh process, as a user runs it: its exit code, standard
    output and standard error (warnings included) as text.  ``env`` adds variables to
    :func:`cli_env`'s (after removing those named in ``unset``); a command still running after ``timeout`` seconds fails the test (a hang is a
    failure, never a stuck suite)."""
    return run_python("-m", "pipeline", *args, cwd=cwd, env=env, extra_path=extra_path, unset=unset, timeout=timeout)


def run_python(
    *args: object,
    cwd: str | Path = ROOT,
    env: dict[str, str] | None = None,
    extra_path: str | Path | None = None,
    unset: Iterable[str] = (),
    timeout: float = 600,
) -> subprocess.CompletedProcess[str]:
    """``python ARGS`` (a script of ``tests/support``, ``-c CODE``, the emulator) in a fresh process,
    with the environment of :func:`run_cli`."""
    return subprocess.run(
        [sys.executable, *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
        env={**cli_env(extra_path, unset), **(env or {})},
        timeout=timeout,
    )


def kill_at(point: str, count: int, *args: object, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    """``python -m pipeline ARGS`` killed (SIGKILL, exit -9) at the ``count``-th time it reaches
    ``point`` (``tests/support/kill_at.py`` names the points)."""
    return run_python(SUPPORT / "kill_at.py", point, count, *args, timeout=timeout)


def sets(values: Iterable[str]) -> list[str]:
    """``--set K=V`` for each value, as the command line takes them."""
    return [a for kv in values for a in ("--set", kv)]


@contextmanager
def no_hang(seconds: int = 20) -> Iterator[None]:
    """Fail instead of hanging (a FIFO opened for reading blocks until a writer comes)."""

    def alarm(signum, frame):
        raise TimeoutError(f"still blocked after {seconds} s")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def digests(directory: Path) -> dict[str, str]:
    """The SHA-256 of every file below ``directory``, by relative path: what "nothing changed" is
    checked against."""
    return {
        str(p.relative_to(directory)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(directory.rglob("*"))
        if p.is_file()
    }


# --- runs and campaigns made in this process ------------------------------------------------------

CASE = ["plant.n=2", "plant.l=1", "plant.m=1", "designs=[poilc]", "trials=4"]
"""A campaign on the case study's dimensions: POILC, 4 trials."""


def small_config(tmp_path, *overrides):
    """The case study's configuration with 4 trials written to ``tmp_path``, and its source."""
    from pipeline.config import load_config

    config, source = load_config(None, [f"out={tmp_path}", "trials=4", *overrides])
    return config, source


def rewrite_gain(path, design: str, trial: int, **changes) -> None:
    """Rewrite the log at ``path`` with the gain of ``trial`` changed (``dataclasses.replace``), as a
    forged or damaged log would have it; every other message as it was."""
    import dataclasses

    from pipeline.store.log import TOPICS, LogWriter, read_log

    log = read_log(path)
    meta = {k: v for k, v in log.metadata.items() if k not in ("format_version", "design", "crc32")}
    with LogWriter(path, design, meta) as writer:
        for rec in log.trials:
            gain = dataclasses.replace(rec.gain, **changes) if rec.trial.trial == trial else rec.gain
            for topic, attr in TOPICS.items():
                writer.write(topic, gain if attr == "gain" else getattr(rec, attr))
            writer.end_trial()


def poilc_trials(*overrides, trials=15):
    """POILC's trials, models and gains on the state lifting (``(case, [(trial, model, gain), ...])``),
    by the stages called one after the other (no log)."""
    from pipeline.config import load_config
    from pipeline.execution.case import prepare
    from stages.simulate import simulate

    config, _ = load_config(None, ["designs=[poilc]", "poilc.lifting.basis=state", *overrides])
    case = prepare(config)
    design = case.designs["poilc"]
    u, model, out = case.u0, None, []
    for k in range(trials):
        trial = simulate(case.plant, u, case.x0, case.r, k)
        model = design.identify([trial], model)
        gain = design.design(model)
        out.append((trial, model, gain))
        u = design.update(trial, gain).u
    return case, out


def measure(
    u: np.ndarray, path: Path, plant: str = "case_study", states: bool = True, applied: bool = True, x0=None
) -> Path:
    """Play ``u`` on the plant as the machine would and write the measured trial as CSV."""
    from stages.simulate.plants import PLANTS

    p = PLANTS[plant]()
    N = len(u)
    x = np.zeros((N + 1, p.n))
    if x0 is not None:
        x[0] = x0
    for t in range(N):
        x[t + 1] = p.step(x[t], u[t])
    y = np.array([p.output(v) for v in x])
    cols = {"t": [str(t) for t in range(N + 1)]}
    names = ["y"] if p.m == 1 else [f"y{i + 1}" for i in range(p.m)]
    for i, name in enumerate(names):
        cols[name] = [repr(float(v)) for v in y[:, i]]
    if states:
        for i in range(p.n):
            cols[f"x{i + 1}"] = [repr(float(v)) for v in x[:, i]]
    if applied:
        unames = ["u"] if p.l == 1 else [f"u{i + 1}" for i in range(p.l)]
        for i, name in enumerate(unames):
            cols[name] = [repr(float(v)) for v in u[:, i]] + [""]
    path.write_text(",".join(cols) + "\n" + "\n".join(",".join(row) for row in zip(*cols.values(), strict=True)) + "\n")
    return path


# --- rerun recordings, read back with rerun's own reader -----------------------------------------


def read_rrd(path):
    """entity path -> list of (record batch, timeline names) of the first recording, and the reader."""
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    chunks: dict[str, list] = {}
    for chunk in reader.stream().to_chunks():
        entry = (chunk.to_record_batch(), set(chunk.timeline_names))
        chunks.setdefault(chunk.entity_path.lstrip("/"), []).append(entry)
    return chunks, reader


def scalar_rows(chunks, entity):
    """{(trial, t or None): value} of a Scalars entity."""
    rows = {}
    for batch, timelines in chunks[entity]:
        if not timelines:
            continue
        trial = batch.column("trial").to_pylist()
        t = batch.column("t").to_pylist() if "t" in timelines else [None] * len(trial)
        for k, s, v in zip(trial, t, batch.column("Scalars:scalars").to_pylist(), strict=True):
            rows[(k, s)] = v[0]
    return rows


_MESSAGE = re.compile(
    r"^StoreInfo \{\n\s+store_id: StoreId\(\n\s+(?P<info>\w+),"
    r"|^Chunk\((?P<chunk>[^)\s]+)\)|^(?P<activation>BlueprintActivationCommand\(.*\))$",
    re.M,
)


def rrd_messages(path):
    """The messages of the .rrd (or saved stream) at ``path`` in file order, as ``(kind, store)``:
    kind ``info`` (a store's SetStoreInfo), ``chunk`` or ``activation`` (BlueprintActivationCommand,
    store ``blueprint``, with its text as third element), store ``recording`` or ``blueprint``.

    The order is that of ``rerun rrd print`` (rerun's own decoder, which prints the messages as it
    reads them); which store a chunk belongs to comes from the chunk ids of rerun's RrdReader for each
    store (every printed chunk must be in exactly one of them).
    """
    import warnings

    from rerun.chunk import RrdReader

    from pipeline.outputs import viewer

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a saved stream has no footer: rerun warns, then scans it
        reader = RrdReader(path)
        stores = {kind: set() for kind in ("recording", "blueprint")}
        for entry in reader.recordings() + reader.blueprints():
            stores[entry.kind] |= {chunk.id for chunk in reader.stream(store=entry).to_chunks()}
    out = subprocess.run(
        [str(viewer.rerun_executable()), "rrd", "print", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout
    messages = []
    for m in _MESSAGE.finditer(out):
        if m["info"]:
            messages.append(("info", m["info"].lower()))
        elif m["chunk"]:
            (store,) = [kind for kind, ids in stores.items() if m["chunk"] in ids]
            messages.append(("chunk", store))
        else:
            messages.append(("activation", "blueprint", m["activation"]))
    assert sum(kind == "chunk" for kind, *_ in messages) == sum(map(len, stores.values()))
    return messages


def assert_blueprint_first(messages):
    """The blueprint (its store info, chunks and activation command) before any recording chunk."""
    chunks = [i for i, (kind, store, *_) in enumerate(messages) if kind == "chunk" and store == "recording"]
    blueprint = [i for i, (_, store, *_) in enumerate(messages) if store == "blueprint"]
    activation = [m for m in messages if m[0] == "activation"]
    assert chunks and blueprint and activation
    assert max(blueprint) < min(chunks), messages[: max(blueprint) + 1]
    # the layout is the default one, not forced over what the user arranged
    assert all("make_active: false, make_default: true" in m[2] for m in activation)
