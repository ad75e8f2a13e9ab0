"""Streaming the timeline to a running rerun viewer (pipeline.outputs.timeline.stream_rrd, stream_view).

The viewer is a real rerun gRPC server in its own process, ``rerun --serve-grpc --port P --save
FILE`` of the installed rerun-sdk: it writes every message it receives to FILE, in the order it
received them, and that file is read back with rerun's own tools (``rerun rrd print``,
``rerun rrd compare``, the RrdReader).  Oracles: what arrives is the recording ``write_rrd``
writes (``rrd compare``), blueprint first; updates go to one recording; no server, or a listener
that is not one, is a one-line ViewError without waiting long.
"""

from __future__ import annotations

import socket
import subprocess
import threading
import time
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tests.helpers import run_cli

rr = pytest.importorskip("rerun")
pl = pytest.importorskip("polars")

from rerun.chunk import RrdReader  # noqa: E402

from pipeline.analysis.restore import read_restored_run  # noqa: E402
from pipeline.analysis.tables import metrics  # noqa: E402
from pipeline.outputs import timeline as view  # noqa: E402
from pipeline.outputs import viewer  # noqa: E402
from pipeline.store.reading import sources_digest  # noqa: E402
from tests.helpers import assert_blueprint_first, rrd_messages, scalar_rows  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``rerun --serve-grpc`` on a free port, saving what it receives to ``saved``."""

    def __init__(self, directory: Path):
        exe = viewer.rerun_executable()
        if exe is None:
            pytest.skip("the rerun binary of rerun-sdk is not installed")
        for _attempt in range(3):
            self.port = free_port()
            self.url = f"rerun+http://127.0.0.1:{self.port}/proxy"
            self.saved = directory / f"received_{self.port}.rrd"
            self.log = open(directory / f"server_{self.port}.log", "wb")
            self.proc = subprocess.Popen(
                [str(exe), "--serve-grpc", "--port", str(self.port), "--bind", "127.0.0.1", "--save", str(self.saved)],
                stdin=subprocess.DEVNULL,
                stdout=self.log,
                stderr=subprocess.STDOUT,
            )
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and self.proc.poll() is None:
                try:
                    view.probe_viewer(self.url, timeout=1.0)
                    return
                except view.ViewError:
                    time.sleep(0.1)
            self.close()  # the port was taken meanwhile, or a slow start: another port
        pytest.fail(f"rerun --serve-grpc did not start: {(directory / f'server_{self.port}.log').read_text()[-2000:]}")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self.log.close()

    def received(self, chunks: int, timeout: float = 60.0) -> RrdReader:
        """The saved stream once it holds at least ``chunks`` recording chunks (the server writes as it receives)."""
        deadline = time.monotonic() + timeout
        count = -1
        while time.monotonic() < deadline:
            if self.saved.is_file():
                try:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")  # no footer: rerun scans the file
                        reader = RrdReader(self.saved)
                        count = sum(len(reader.stream(store=e).to_chunks()) for e in reader.recordings())
                    if count >= chunks:
                        return reader
                except Exception:  # a message half written: read again
                    pass
            time.sleep(0.2)
        pytest.fail(f"the server holds {count} of {chunks} chunks after {timeout} s")


@pytest.fixture
def server(tmp_path):
    srv = Server(tmp_path)
    yield srv
    srv.close()
    assert srv.proc.poll() is not None


@pytest.fixture(scope="module")
def run(small_run):
    manifest, logs = read_restored_run(small_run)
    return small_run, manifest, logs, metrics(small_run)


def chunk_count(reader: RrdReader) -> int:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return sum(len(reader.stream(store=e).to_chunks()) for e in reader.recordings())


def rrd(*args) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(viewer.rerun_executable()), "rrd", *map(str, args)], capture_output=True, text=True, timeout=120
    )


@pytest.mark.slow
def test_the_stream_is_the_file_with_the_blueprint_first(run, server, tmp_path):
    run_dir, manifest, logs, frame = run
    sources = sources_digest(run_dir, manifest)
    assert view.stream_rrd(run_dir, logs, frame, server.url, manifest=manifest, sources=sources) == server.url
    path = view.write_rrd(run_dir, logs, frame, tmp_path / "run.rrd", manifest=manifest, sources=sources)
    expected = chunk_count(RrdReader(path))
    reader = server.received(expected)
    (entry,) = reader.recordings()
    assert entry.recording_id == view.recording_id(manifest, run_dir) and entry.application_id == view.APPLICATION_ID
    assert chunk_count(reader) == expected
    # rerun's own comparison of the data: what the server received is what the file holds (unordered: the
    # batcher's timer decides where the static styling falls between the columns, in the file as in the stream)
    same = rrd("compare", "--unordered", path, server.saved)
    assert same.returncode == 0, same.stderr[-2000:]
    assert_blueprint_first(rrd_messages(server.saved))
    # the comparison is not blind: a recording of other trials differs
    fewer = {name: replace(log, trials=log.trials[:2]) for name, log in logs.items()}
    other = view.write_rrd(run_dir, fewer, frame.filter(pl.col("trial") < 2), tmp_path / "fewer.rrd", manifest=manifest)
    assert rrd("compare", "--unordered", path, other).returncode != 0


@pytest.mark.slow
def test_updates_go_to_one_recording_that_grows(run, server, tmp_path):
    """As after each recorded trial of a campaign: two trials, then four; one recording, trials 0..3."""
    run_dir, manifest, logs, frame = run
    fewer = {name: replace(log, trials=log.trials[:2]) for name, log in logs.items()}
    first = view.write_rrd(run_dir, fewer, frame.filter(pl.col("trial") < 2), tmp_path / "first.rrd", manifest=manifest)
    full = view.write_rrd(run_dir, logs, frame, tmp_path / "full.rrd", manifest=manifest)
    view.stream_rrd(run_dir, fewer, frame.filter(pl.col("trial") < 2), server.url, manifest=manifest)
    n_first = chunk_count(RrdReader(first))
    server.received(n_first)
    view.stream_rrd(run_dir, logs, frame, server.url, manifest=manifest)
    reader = server.received(n_first + chunk_count(RrdReader(full)))
    (entry,) = reader.recordings()  # one recording, not one per update
    assert entry.recording_id == view.recording_id(manifest, run_dir)
    assert len(reader.blueprints()) == 2  # each update brings its (default) layout
    chunks: dict[str, list] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for chunk in reader.stream(store=entry).to_chunks():
            chunks.setdefault(chunk.entity_path.lstrip("/"), []).append(
                (chunk.to_record_batch(), set(chunk.timeline_names))
            )
    rmse = scalar_rows(chunks, "poilc/metrics/rmse")
    assert sorted(k for k, _ in rmse) == [0, 1, 2, 3]
    expected = frame.filter(pl.col("design") == "poilc")
    assert rmse == {(k, None): v for k, v in zip(expected["trial"], expected["rmse"], strict=True)}
    assert scalar_rows(chunks, "poilc/signals/y")[(3, 5)] == logs["poilc"].trials[3].trial.y[4, 0]


def test_stream_view_reads_the_run_directory(run, server):
    run_dir, manifest, _, frame = run
    assert view.stream_view(run_dir, frame, server.port) == server.url  # a port: on this machine
    reader = server.received(10)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        (entry,) = reader.recordings()
        texts = {}
        for chunk in reader.stream(store=entry).to_chunks():
            batch = chunk.to_record_batch()
            if "TextDocument:text" in batch.schema.names:
                texts[chunk.entity_path.lstrip("/")] = batch.column("TextDocument:text").to_pylist()[0][0]
    assert entry.recording_id == view.recording_id(manifest, run_dir)
    assert texts[view.SOURCES_ENTITY] == sources_digest(run_dir, manifest)
    assert not [p for p in run_dir.iterdir() if p.name.endswith(".tmp")]


# ------------------------------------------------------------------- nobody there


def test_no_server_is_a_one_line_view_error(run):
    run_dir, manifest, logs, frame = run
    url = f"rerun+http://127.0.0.1:{free_port()}/proxy"
    start = time.monotonic()
    with pytest.raises(view.ViewError) as info:
        view.stream_rrd(run_dir, logs, frame, url, manifest=manifest)
    with pytest.raises(view.ViewError):
        view.stream_view(run_dir, frame, url)
    assert time.monotonic() - start < 10
    message = str(info.value)
    assert message.startswith(url) and "no rerun viewer listens there" in message and "\n" not in message
    assert info.value.exit_code == 2


class Listener:
    """A TCP server that is not a rerun viewer: ``silent`` accepts and never answers, ``http`` answers
    as an HTTP/1 server would and closes."""

    def __init__(self, mode: str):
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen()
        self.port = self.sock.getsockname()[1]
        self.mode, self.conns, self.stop = mode, [], False
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self):
        self.sock.settimeout(0.2)
        while not self.stop:
            try:
                conn, _ = self.sock.accept()
            except (TimeoutError, OSError):
                continue
            if self.mode == "http":
                conn.recv(1024)
                conn.sendall(b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n")
                conn.close()
            else:
                self.conns.append(conn)

    def close(self):
        self.stop = True
        self.thread.join(5)
        for conn in self.conns:
            conn.close()
        self.sock.close()


@pytest.mark.parametrize("mode", ["silent", "http"])
def test_a_listener_that_is_not_a_viewer_is_refused(run, mode):
    """rerun itself would wait for ever on the silent one when the stream is closed (tried: rerun 0.41)."""
    run_dir, manifest, logs, frame = run
    listener = Listener(mode)
    try:
        url = f"rerun+http://127.0.0.1:{listener.port}/proxy"
        start = time.monotonic()
        with pytest.raises(view.ViewError, match="not") as info:
            view.stream_rrd(run_dir, logs, frame, url, manifest=manifest, timeout=1.0)
        assert time.monotonic() - start < 5
        assert "\n" not in str(info.value) and str(info.value).startswith(url)
    finally:
        listener.close()


def test_grpc_url():
    assert view.grpc_url(None) == (view.DEFAULT_URL, "127.0.0.1", 9876, False)
    assert view.grpc_url(9000) == ("rerun+http://127.0.0.1:9000/proxy", "127.0.0.1", 9000, False)
    assert view.grpc_url("rerun+http://viewer.lan/proxy")[1:] == ("viewer.lan", 9876, False)
    assert view.grpc_url("rerun+https://example.org:443/proxy")[1:] == ("example.org", 443, True)
    assert view.grpc_url("rerun://example.org/proxy")[3] is True
    for bad in (
        "http://127.0.0.1:9876/proxy",
        "rerun+http://127.0.0.1:9876",
        "rerun+http://127.0.0.1:9876/",
        "rerun+http://127.0.0.1:99999/proxy",
        "rerun+http://:9876/proxy",
        "localhost",
        "",
    ):
        with pytest.raises(view.ViewError, match="rerun"):
            view.grpc_url(bad)


def test_rerun_disabled(run, server, monkeypatch):
    run_dir, manifest, logs, frame = run
    monkeypatch.setenv("RERUN", "off")
    with pytest.raises(view.ViewError, match="disabled"):
        view.stream_rrd(run_dir, logs, frame, server.url, manifest=manifest)


# --------------------------------------------------------------- a campaign, end to end


def _measure(u_csv: Path, out: Path, seed: int) -> Path:
    """A measured trial of a small linear machine (n = 2, l = m = 1) played with the input in ``u_csv``."""
    u = np.loadtxt(u_csv, delimiter=",", skiprows=1, ndmin=2)[:, 1]
    N, rng = len(u), np.random.default_rng(seed)
    x = np.zeros((N + 1, 2))
    for t in range(N):
        x[t + 1] = [0.8 * x[t, 0] + 0.3 * x[t, 1], -0.2 * x[t, 0] + 0.5 * x[t, 1] + u[t]]
    y = x[:, 0] + 0.01 * rng.normal(size=N + 1)
    rows = [
        ",".join([str(t), *(repr(float(v)) for v in (y[t], x[t, 0], x[t, 1])), repr(float(u[t])) if t < N else ""])
        for t in range(N + 1)
    ]
    out.write_text("t,y,x1,x2,u\n" + "\n".join(rows) + "\n")
    return out


@pytest.mark.slow
def test_record_connect_streams_each_trial_of_a_campaign(server, tmp_path):
    """``run`` starts a campaign, ``record --connect`` after each trial: the viewer holds one recording
    whose trials grow, with no plant Jacobian (the trials are measured)."""
    if "--connect" not in run_cli("record", "--help").stdout:
        pytest.skip("record has no --connect")
    camp = tmp_path / "camp"
    started = run_cli(
        "run",
        "--out",
        camp,
        "--set",
        "plant.name=external",
        "--set",
        "plant.n=2",
        "--set",
        "plant.l=1",
        "--set",
        "plant.m=1",
        "--set",
        "designs=[poilc]",
        "--set",
        "trials=3",
        "--set",
        "N=20",
    )
    assert started.returncode == 0, started.stderr
    expected = 0
    for k in range(2):
        measured = _measure(camp / "inputs" / "poilc" / f"u_{k:04d}.csv", tmp_path / f"m{k}.csv", k)
        done = run_cli("record", camp, measured, "--no-figures", "--connect", server.url)
        assert done.returncode == 0, done.stderr
        assert f"streamed to {server.url}" in done.stdout
        expected += chunk_count(RrdReader(camp / view.RRD_NAME))  # each update: what run.rrd holds then
        reader = server.received(expected)
    from pipeline.store.manifest import read_manifest

    rid = view.recording_id(read_manifest(camp), camp)
    assert RrdReader(camp / view.RRD_NAME).recordings()[0].recording_id == rid
    assert chunk_count(reader) == expected
    chunks: dict[str, list] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        (entry,) = reader.recordings()  # one recording for the two updates
        for chunk in reader.stream(store=entry).to_chunks():
            chunks.setdefault(chunk.entity_path.lstrip("/"), []).append(
                (chunk.to_record_batch(), set(chunk.timeline_names))
            )
    assert entry.recording_id == rid
    assert {k for k, _ in scalar_rows(chunks, "poilc/metrics/rmse")} == {0, 1}
    assert "poilc/signals/y" in chunks and "poilc/model/A" in chunks
    assert not [e for e in chunks if "/plant/" in e]
    assert not [
        e
        for e in chunks
        if e.startswith("poilc/metrics/") and e.rsplit("/", 1)[1] in ("contraction_plant", "norm_J", "product_42")
    ]
