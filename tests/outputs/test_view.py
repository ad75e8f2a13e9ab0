"""The rerun file of a run (pipeline.outputs.timeline), read back with rerun's own RRD reader."""

from __future__ import annotations

import shutil
import subprocess
import sys

import numpy as np
import pytest

from tests.helpers import assert_blueprint_first, read_rrd, rrd_messages, scalar_rows

rr = pytest.importorskip("rerun")
pl = pytest.importorskip("polars")

from rerun.chunk import RrdReader  # noqa: E402

from pipeline.analysis.tables import metrics  # noqa: E402
from pipeline.outputs import timeline as view  # noqa: E402
from pipeline.outputs import viewer  # noqa: E402
from pipeline.store.reading import read_run  # noqa: E402
from stages.design import toeplitz  # noqa: E402

SIGNALS = ("y", "r", "u", "e")


def column(chunks, entity, name):
    """Concatenated values of column ``name`` over the temporal chunks of ``entity``."""
    out = []
    for batch, timelines in chunks[entity]:
        if timelines and name in batch.schema.names:
            out.extend(batch.column(name).to_pylist())
    return out


def tensor_at(chunks, entity, trial, name="Tensor:data"):
    """The tensor (rerun TensorData) of ``entity`` at ``trial``; ``trial=None`` for the static one."""
    for batch, timelines in chunks[entity]:
        if bool(timelines) != (trial is not None) or name not in batch.schema.names:
            continue
        trials = batch.column("trial").to_pylist() if trial is not None else [None]
        if trial in trials:
            cell = batch.column(name)[trials.index(trial)].values[0]
            buffer = cell["buffer"]
            return np.asarray(buffer.value.values).reshape(cell["shape"].as_py())
    raise AssertionError(f"{entity}: no tensor at trial {trial}")


@pytest.fixture(scope="module")
def run(small_run):
    manifest, logs = read_run(small_run)
    return small_run, manifest, logs, metrics(small_run)


@pytest.fixture(scope="module")
def written(run, tmp_path_factory):
    run_dir, manifest, logs, frame = run
    path = view.write_rrd(run_dir, logs, frame, tmp_path_factory.mktemp("rrd") / "run.rrd")
    chunks, reader = read_rrd(path)
    return path, chunks, reader


def test_timelines_and_entities(run, written):
    _, _, logs, frame = run
    _, chunks, _ = written
    timelines = set().union(*(tl for parts in chunks.values() for _, tl in parts))
    assert {view.TRIAL, view.T} <= timelines
    assert set(logs) == {"poilc", "ptype", "ddoilc", "ddpilc"}
    for design, log in logs.items():
        trials = [rec.trial.trial for rec in log.trials]
        for signal in SIGNALS:
            entity = f"{design}/signals/{signal}"
            assert entity in chunks, entity
            assert all(tl == {"trial", "t"} for _, tl in chunks[entity] if tl)
            # one row per sample of every logged trial
            rows = scalar_rows(chunks, entity)
            assert sorted({k for k, _ in rows}) == trials
            assert len(rows) == len(trials) * getattr(log.trials[0].trial, signal).shape[0]
            assert f"{design}/profile/{signal}" in chunks
        assert sorted(column(chunks, f"{design}/metrics/rmse", "trial")) == trials
    for entity in ("poilc/model/A", "poilc/model/G", "poilc/gain/L", "ddoilc/model/Phi", "ddoilc/gain/L"):
        assert entity in chunks, entity
        assert column(chunks, entity, "Tensor:data"), entity
        assert sorted(column(chunks, entity, "trial")) == list(range(len(logs["poilc"].trials)))


def test_every_numeric_metric_column_is_logged(run, written):
    _, _, logs, frame = run
    _, chunks, _ = written
    checked = 0
    for design in logs:
        rows = frame.filter(pl.col("design") == design)
        for name, dtype in rows.schema.items():
            if name in ("design", "trial"):
                continue
            entity = f"{design}/metrics/{name}"
            values = rows[name].cast(pl.Float64, strict=False).to_numpy() if dtype != pl.String else None
            if values is None or not (dtype.is_numeric() or dtype == pl.Boolean):
                assert entity not in chunks, entity
            elif np.isfinite(values).any():
                assert entity in chunks, entity
                logged = scalar_rows(chunks, entity)
                expected = {
                    (k, None): v for k, v in zip(rows["trial"].to_list(), values, strict=True) if np.isfinite(v)
                }
                assert logged == expected
                checked += 1
            else:
                assert entity not in chunks, entity
    assert checked > 10
    # designs without P have no J
    assert "poilc/metrics/J" in chunks and "ptype/metrics/J" not in chunks
    assert "poilc/metrics_log10/rmse" in chunks


def test_values_round_trip(run, written):
    _, _, logs, _ = run
    _, chunks, _ = written
    poilc = logs["poilc"].trials[2]
    # y is y_k(1..N): sample t=5 is row 4
    assert scalar_rows(chunks, "poilc/signals/y")[(2, 5)] == poilc.trial.y[4, 0]
    assert scalar_rows(chunks, "poilc/signals/u")[(2, 0)] == poilc.trial.u[0, 0]
    assert scalar_rows(chunks, "ddpilc/signals/e")[(3, 50)] == logs["ddpilc"].trials[3].trial.e[49, 0]
    np.testing.assert_array_equal(tensor_at(chunks, "poilc/model/A", 2), poilc.model.A)
    np.testing.assert_array_equal(tensor_at(chunks, "poilc/model/G", 2), toeplitz(poilc.gain.markov))
    np.testing.assert_array_equal(tensor_at(chunks, "poilc/gain/L", 2), poilc.gain.L)
    np.testing.assert_array_equal(tensor_at(chunks, "ddoilc/model/Phi", 1), logs["ddoilc"].trials[1].model.Phi)
    # the per-trial bar chart of y: values y_k(1..N) over the static abscissa t = 1..N
    N = poilc.trial.y.shape[0]
    np.testing.assert_array_equal(tensor_at(chunks, "poilc/profile/y", 2, "BarChart:values"), poilc.trial.y[:, 0])
    np.testing.assert_array_equal(tensor_at(chunks, "poilc/profile/y", None, "BarChart:abscissa"), np.arange(1, N + 1))
    np.testing.assert_array_equal(
        tensor_at(chunks, "ddpilc/model/G", 3, "BarChart:values"), logs["ddpilc"].trials[3].model.G
    )


def test_recording_and_blueprint(run, written, tmp_path):
    run_dir, manifest, logs, frame = run
    path, _, reader = written
    (entry,) = reader.recordings()
    assert entry.application_id == view.APPLICATION_ID
    assert entry.recording_id == view.recording_id(manifest, run_dir)
    assert len(reader.blueprints()) == 1
    bp = {}
    for chunk in reader.stream(store=reader.blueprints()[0]).to_chunks():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name.startswith(("ViewBlueprint:", "ViewContents:", "TimePanelBlueprint:")):
                bp.setdefault(name, []).extend(batch.column(name).to_pylist())
    names = {n for cell in bp["ViewBlueprint:display_name"] for n in cell}
    assert {
        "log10 RMSE per trial",
        "POILC y vs r over t (current trial)",
        "POILC A_k",
        "POILC G_k",
        "POILC L_k",
        "POILC plant Jacobian",
    } <= names
    queries = {q for cell in bp["ViewContents:query"] for q in cell}
    assert "+ /ddpilc/metrics_log10/rmse" in queries and "+ /poilc/profile/y" in queries
    assert bp["TimePanelBlueprint:timeline"] == [["trial"]]
    # deterministic id: the same run gives the same recording, another run another one
    again = view.write_rrd(run_dir, logs, frame, tmp_path / "again.rrd", manifest=manifest)
    assert RrdReader(again).recordings()[0].recording_id == entry.recording_id
    other = dict(manifest.to_json(), created="2000-01-01T00:00:00+00:00")
    assert view.recording_id(other, run_dir) != entry.recording_id


def test_default_path_and_no_temporary_left(run, tmp_path):
    run_dir, _, logs, frame = run
    copy = tmp_path / "copy"
    shutil.copytree(run_dir, copy)
    path = view.write_rrd(copy, logs, frame)
    assert path == copy / view.RRD_NAME and path.stat().st_size > 0
    assert not [p for p in copy.iterdir() if p.name.endswith(".tmp")]
    assert RrdReader(path).recordings()


def test_failed_write_leaves_no_file(run, tmp_path, monkeypatch):
    run_dir, _, logs, frame = run

    def boom(self, design, log):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(view._Writer, "matrices", boom)
    with pytest.raises(RuntimeError, match="disk on fire"):
        view.write_rrd(run_dir, logs, frame, tmp_path / "run.rrd")
    assert list(tmp_path.iterdir()) == []
    # an existing file is left as it was
    old = tmp_path / "run.rrd"
    old.write_bytes(b"previous")
    with pytest.raises(RuntimeError):
        view.write_rrd(run_dir, logs, frame, old)
    assert old.read_bytes() == b"previous"
    assert list(tmp_path.iterdir()) == [old]


def test_unwritable_destination(run, tmp_path):
    run_dir, _, logs, frame = run
    with pytest.raises(view.ViewError, match="cannot write"):
        view.write_rrd(run_dir, logs, frame, tmp_path / "missing" / "run.rrd")


def test_metrics_are_logged_generically(run, tmp_path):
    """Any numeric column, nulls and non-finite values skipped; strings never."""
    run_dir, _, logs, frame = run
    n = frame.height
    extra = frame.with_columns(
        brand_new=pl.Series([None, float("nan"), float("inf"), 7.5] * (n // 4) + [1.0] * (n % 4), dtype=pl.Float64),
        flag=pl.Series([True, False] * (n // 2) + [True] * (n % 2)),
        label=pl.lit("text"),
    )
    chunks, _ = read_rrd(view.write_rrd(run_dir, {"poilc": logs["poilc"]}, extra, tmp_path / "m.rrd"))
    rows = extra.filter(pl.col("design") == "poilc")
    expected = {
        (k, None): v for k, v in zip(rows["trial"], rows["brand_new"], strict=True) if v is not None and np.isfinite(v)
    }
    assert scalar_rows(chunks, "poilc/metrics/brand_new") == expected
    assert set(scalar_rows(chunks, "poilc/metrics/flag").values()) <= {0.0, 1.0}
    assert "poilc/metrics/label" not in chunks and not any(e.startswith("ptype/") for e in chunks)


def test_tensor_array_equals_rerun_encoding():
    import pyarrow as pa
    from rerun.encodings import TensorDataBatch

    rng = np.random.default_rng(0)
    for stack in (
        rng.normal(size=(3, 4, 5)),
        rng.normal(size=(2, 3)),
        rng.normal(size=(2, 3, 1, 1)),
        rng.normal(size=(3, 2)).astype(np.float32),
        rng.normal(size=(2, 5)) > 0,
    ):
        ours = view._tensor_array(stack)
        ref = pa.concat_arrays(
            [TensorDataBatch(m.astype(np.uint8) if m.dtype == bool else m).as_arrow_array() for m in stack]
        )
        assert ours.type == ref.type and ours.equals(ref)


def test_has_display():
    assert not viewer.has_display({}, "linux")
    assert viewer.has_display({"DISPLAY": ":0"}, "linux")
    assert viewer.has_display({"WAYLAND_DISPLAY": "wayland-0"}, "linux")
    assert not viewer.has_display({"DISPLAY": ""}, "linux")
    assert viewer.has_display({}, "darwin") and viewer.has_display({}, "win32")


def test_spawn_viewer_without_display_launches_nothing(written, monkeypatch):
    path = written[0]

    def no_popen(*args, **kwargs):
        pytest.fail("spawn_viewer started a process without a display")

    monkeypatch.setattr(subprocess, "Popen", no_popen)
    monkeypatch.setattr(viewer.sys, "platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    opened, message = viewer.spawn_viewer(path)
    assert not opened
    assert "no display" in message and f"rerun {path}" in message and "\n" not in message


def test_spawn_viewer_with_display_detaches(written, monkeypatch, tmp_path):
    path = written[0]
    calls = []

    class FakePopen:
        pid = 4242

        def __init__(self, args, **kwargs):
            calls.append((args, kwargs))

    fake_exe = tmp_path / "rerun"
    monkeypatch.setattr(viewer, "rerun_executable", lambda: fake_exe)
    monkeypatch.setattr(subprocess, "Popen", FakePopen)
    opened, message = viewer.spawn_viewer(path, env={"DISPLAY": ":0"})
    assert opened and "4242" in message
    ((args, kwargs),) = calls
    assert args == [str(fake_exe), str(path)]
    assert kwargs["stdin"] is subprocess.DEVNULL and kwargs["stdout"] is subprocess.DEVNULL
    if not sys.platform.startswith("win"):
        assert kwargs["start_new_session"] is True


def test_spawn_viewer_reports_missing_pieces(written, tmp_path, monkeypatch):
    with pytest.raises(view.ViewError, match="no such rerun file"):
        viewer.spawn_viewer(tmp_path / "nothing.rrd", env={"DISPLAY": ":0"})
    monkeypatch.setattr(viewer, "rerun_executable", lambda: None)
    opened, message = viewer.spawn_viewer(written[0], env={"DISPLAY": ":0"})
    assert not opened and "not installed" in message


def test_rerun_executable_is_the_installed_one():
    exe = viewer.rerun_executable()
    assert exe is not None and exe.is_file()


def test_multi_channel_signals_get_one_entity_per_channel(tmp_path):
    """m = 2 outputs, l = 3 inputs: one entity per channel, under the signal's path."""
    from pipeline.store.log import DesignLog, TrialRecord
    from stages.artifacts import NextInput, Trial
    from stages.laws.ptype import PTypeGain, PTypeModel

    rng = np.random.default_rng(1)
    N, n, m, l = 6, 2, 2, 3  # noqa: E741
    records = []
    for k in range(3):
        y, r = rng.normal(size=(N, m)), rng.normal(size=(N, m))
        trial = Trial(
            trial=k,
            u=rng.normal(size=(N, l)),
            x=rng.normal(size=(N + 1, n)),
            y0=np.zeros(m),
            y=y,
            r=r,
            e=r - y,
            fx=rng.normal(size=(N, n, n)),
            fu=rng.normal(size=(N, n, l)),
            hx=rng.normal(size=(N, m, n)),
            jacobian_method="analytic",
        )
        records.append(
            TrialRecord(
                trial=trial,
                model=PTypeModel(trial=k),
                gain=PTypeGain(trial=k, alpha=0.1, shift=1),
                input=NextInput(trial=k, u=np.zeros((N, l))),
            )
        )
    log = DesignLog(path=tmp_path / "mimo.mcap", metadata={"design": "mimo"}, trials=records)
    frame = pl.DataFrame({"design": ["mimo"] * 3, "trial": [0, 1, 2], "rmse": [1.0, 0.5, 0.25]})
    chunks, _ = read_rrd(view.write_rrd(tmp_path, {"mimo": log}, frame, tmp_path / "mimo.rrd", manifest={}))
    for signal, channels in (("y", m), ("r", m), ("e", m), ("u", l), ("x", n)):
        assert f"mimo/signals/{signal}" not in chunks
        for j in range(channels):
            assert f"mimo/signals/{signal}/{j}" in chunks
    assert scalar_rows(chunks, "mimo/signals/y/1")[(2, 3)] == records[2].trial.y[2, 1]
    assert scalar_rows(chunks, "mimo/signals/u/2")[(1, 0)] == records[1].trial.u[0, 2]
    assert "mimo/profile/u/2" in chunks and "mimo/metrics_log10/rmse" in chunks


def test_the_blueprint_comes_before_the_data(written):
    """A viewer reading the file (or a stream) as it arrives has the layout before the first data."""
    path, chunks, reader = written
    messages = rrd_messages(path)
    assert_blueprint_first(messages)
    # every message of the recording is there (the same chunks the reader decodes)
    assert sum(1 for kind, store, *_ in messages if kind == "chunk" and store == "recording") == len(
        reader.stream().to_chunks()
    )


def test_the_order_check_sees_a_blueprint_sent_last(tmp_path):
    """The check of the test above on a file whose blueprint is sent after the data (as it was): it fails."""
    import rerun.blueprint as rrb

    rec = rr.RecordingStream("order-check", recording_id="00000000-0000-4000-8000-000000000001", send_properties=False)
    rec.save(tmp_path / "late.rrd")
    rec.send_columns(
        "a/s",
        indexes=[rr.TimeColumn("trial", sequence=np.arange(3))],
        columns=rr.Scalars.columns(scalars=np.arange(3.0)),
    )
    rec.flush()
    rec.send_blueprint(rrb.Blueprint(rrb.TimeSeriesView(origin="a")), make_active=False, make_default=True)
    rec.flush()
    rec.disconnect()
    with pytest.raises(AssertionError):
        assert_blueprint_first(rrd_messages(tmp_path / "late.rrd"))


#: the metrics columns of checks that need the plant's Jacobian: null for a measured trial
BOUND_COLUMNS = (
    "contraction_plant",
    "contraction_plant_input",
    "model_error_jacobian",
    "product_42",
    "product_50",
    "norm_J",
    "norm_d_tilde",
)


@pytest.fixture(scope="module")
def measured(run, tmp_path_factory):
    """The small run's POILC and DDOILC trials as measured ones (no Jacobian), through a log and back."""
    from dataclasses import replace

    from pipeline.store.log import LogWriter, read_log
    from stages.measure import is_measured, measured_trial

    run_dir, manifest, logs, frame = run
    out = tmp_path_factory.mktemp("measured")
    decoded = {}
    for design in ("poilc", "ddoilc"):
        records = []
        for rec in logs[design].trials:
            t = rec.trial
            trial = measured_trial(t.trial, t.u, np.vstack([t.y0[None, :], t.y]), t.x, t.r)
            records.append(replace(rec, trial=trial))
        LogWriter.rewrite(out / f"{design}.mcap", design, dict(logs[design].metadata), records)
        decoded[design] = read_log(out / f"{design}.mcap", design)
        assert all(is_measured(r.trial) and r.trial.fx.shape[0] == 0 for r in decoded[design].trials)
    # the campaign's metrics: the bound-check columns null (of type Null, as analyse writes them when
    # no trial has a value), and one numeric column null for some trials only
    rows = frame.filter(pl.col("design").is_in(list(decoded)))
    rows = rows.with_columns(
        *(pl.lit(None, dtype=pl.Null).alias(c) for c in BOUND_COLUMNS if c in rows.columns),
        all_null=pl.lit(None, dtype=pl.Float64),
        J=pl.when(pl.col("trial") % 2 == 0).then(pl.col("J")).otherwise(None),
    )
    assert rows.schema["norm_J"] == pl.Null
    path = view.write_rrd(out, decoded, rows, out / "run.rrd", manifest=manifest)
    return decoded, rows, path


def test_measured_trials_have_no_plant_jacobian(measured, written):
    decoded, rows, path = measured
    chunks, reader = read_rrd(path)
    assert not [e for e in chunks if "/plant/" in e]
    assert "poilc/plant/jacobian" in written[1] and "ddoilc/plant/jacobian" in written[1]  # simulated: there
    names = set()
    for chunk in reader.stream(store=reader.blueprints()[0]).to_chunks():
        batch = chunk.to_record_batch()
        if "ViewBlueprint:display_name" in batch.schema.names:
            names |= {n for cell in batch.column("ViewBlueprint:display_name").to_pylist() for n in cell}
    assert {"POILC A_k", "POILC G_k", "POILC L_k"} <= names
    assert not [n for n in names if "Jacobian" in n]
    # everything else is logged as for a simulated trial
    log = decoded["poilc"]
    assert scalar_rows(chunks, "poilc/signals/y")[(2, 5)] == log.trials[2].trial.y[4, 0]
    np.testing.assert_array_equal(tensor_at(chunks, "poilc/model/A", 1), log.trials[1].model.A)


def test_null_metric_columns_of_measured_trials(measured):
    decoded, rows, path = measured
    chunks, _ = read_rrd(path)
    for design in decoded:
        for name in (*BOUND_COLUMNS, "all_null"):
            assert f"{design}/metrics/{name}" not in chunks
        own = rows.filter(pl.col("design") == design)
        expected = {(k, None): v for k, v in zip(own["trial"], own["J"], strict=True) if v is not None}
        if design == "poilc":  # J null for the odd trials: only the others logged
            assert expected and scalar_rows(chunks, "poilc/metrics/J") == expected
            assert {k for k, _ in scalar_rows(chunks, "poilc/metrics_log10/J")} == {k for k, _ in expected}
        assert sorted(column(chunks, f"{design}/metrics/rmse", "trial")) == [
            r.trial.trial for r in decoded[design].trials
        ]
