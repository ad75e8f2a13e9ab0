"""The rerun timeline of a run directory: ``RUN_DIR/run.rrd`` for the rerun viewer.

:func:`write_rrd` turns the decoded design logs and the per-trial metrics table
into one rerun recording (an ``.rrd`` file) with a default blueprint;
:func:`spawn_viewer` opens the viewer on it when there is a display.  Nothing in
:func:`write_rrd` touches the network or starts a viewer.  :func:`stream_rrd` and
:func:`stream_view` send the same recording to a viewer that is already running
(``--connect``; see Streaming below).

Timelines
---------
- ``trial``: sequence, the trial index ``k``.  Everything except the static
  styling and the manifest is logged on it.
- ``t``: sequence, the sample index of the lifted conventions (no sample period
  is assumed): ``y``, ``r``, ``e`` at ``t = 1..N`` (``y_k(1..N)``), ``u`` at
  ``t = 0..N-1`` and ``x`` at ``t = 0..N``.  Only the ``signals`` entities carry
  it, together with ``trial``.

Entity tree (``<d>`` is the design name, ``<f>`` a field name)
------------------------------------------------------------
- ``<d>/signals/{y,r,e,u,x}``: ``Scalars`` at ``(trial=k, t)``, one row per
  sample (``y`` and ``e`` as the design saw them; a run under uncertainty adds
  ``y_true``, the true output, also as a profile); with more than one channel, one entity per channel,
  ``<d>/signals/y/<j>``.  Plot them with ``t`` as the active timeline.  A
  rerun time-series view always uses the active timeline as its x axis and
  queries every row on it, so on ``t`` it overlays all trials; on ``trial`` it
  stacks the samples of a trial vertically.
- ``<d>/profile/{y,r,e,u}``: the same trajectories, one ``BarChart`` per trial on
  ``trial`` (abscissa ``t``; one entity per channel as above).  A bar-chart view
  shows the latest trial at or before the time cursor, so scrubbing ``trial``
  shows that trial's time series.  This is what the blueprint uses for "y vs r
  of the current trial".
- ``<d>/metrics/<column>``: ``Scalars`` on ``trial``, one entity for every
  numeric (and boolean, as 0/1) column of the metrics table except ``design``
  and ``trial`` (``rmse``, ``J``, ``spectral_radius``, ...); null and non-finite
  values are left out, so a design with no value in a column has no entity.
- ``<d>/metrics_log10/{rmse,J}``: ``log10`` of the positive finite values of
  those columns.  rerun 0.41's plots have no logarithmic axis (``ScalarAxis``
  only sets a range), hence the derived series.
- ``<d>/model/<f>``, ``<d>/gain/<f>``: every non-empty array field of the
  design's model and gain artifacts on ``trial``: ``Tensor`` for two or more
  dimensions (POILC ``model/A`` = ``A_k``, ``B``, ``C``, ``centers``;
  ``gain/markov``, ``P``, ``L`` = ``L_k``; DDOILC ``model/Phi``, ``gain/L``;
  DDPILC ``model/Xi``, ``Gamma``, ``Gm``), ``BarChart`` for vectors (DDPILC
  ``model/G``, ``gain/gain``; POILC ``model/z0``, ``gain/d``; boolean vectors
  such as ``reset`` as 0/1).  A gain with Markov blocks also gives
  ``<d>/model/G``, the lifted model ``G_k`` (their block Toeplitz matrix).
- ``<d>/plant/jacobian``: ``Tensor`` on ``trial``, the plant's lifted Jacobian
  along the trial, for POILC and DDOILC (to compare with ``G_k`` and ``Phi_k``;
  :data:`JACOBIAN_DESIGNS`).  Simulated trials only: a measured trial (a campaign's,
  ``jacobian_method == "unavailable"``, :func:`stages.measure.is_measured`) has no
  Jacobian, so a campaign has no ``plant`` entities.  Its bound-check metrics are
  null and, as any null, not logged.
- ``run/manifest``: static ``TextDocument``, the manifest as JSON.
- ``run/sources``: static ``TextDocument``, the SHA-256 of the logs it was made from
  (:func:`pipeline.store.reading.sources_digest`; ``check`` compares it).

Arrays are logged as they are in the log (float64), so values round-trip exactly.

Blueprint
---------
The default blueprint (the viewer's "reset blueprint" state; a layout the user
changed is kept) opens on the ``trial`` timeline with: left, ``log10 RMSE`` and
``RMSE`` of all designs against the trial; middle, bar charts of ``y`` and ``r``
and of ``e`` of the current trial for POILC (the first design if there is no
POILC); right, tabs with POILC's ``A_k``, ``G_k``, ``L_k`` and the plant
Jacobian as tensors (the ones of these that exist, for another focus design; no
plant Jacobian when no trial has one, as in a campaign).

The blueprint is made from the entities actually logged, and still goes first: the
recording is logged into the stream's buffer with no sink attached, then the sink
(the file, or a viewer) is attached with the blueprint as its default, and rerun
sends the blueprint's store, chunks and activation command (``make_active=False,
make_default=True``) before the buffered recording.  A viewer reading the file or
the stream as it arrives shows this layout from the first data on, not its own
heuristic one until the end.  The price is that the whole recording is held in
memory before it is written: for the default run (an 11 MB ``run.rrd``) the peak
resident size of writing it went from 234 to 251 MB, the time stayed 0.7 s, and
``rerun rrd compare --unordered`` finds the data of the two files equal.

Recording
---------
Application id ``poilc``; the recording id is a UUID5 of the manifest's
``created``, ``seeds.root`` and ``params`` (:func:`recording_id`), so writing
the file again for the same run gives the same recording id (a viewer that
opens both files shows them as one recording), and different runs get
different ids.  The recording's name is the run directory's name and its start
time is ``created``.  Only designs with at least one complete trial appear.

The file is written atomically: rerun writes ``.run.rrd.<random>.tmp`` in the
same directory, the footer is read back, and the temporary file is renamed to
``run.rrd``; on any failure it is removed and an existing ``run.rrd`` is left as
it was.

Viewer
------
:func:`spawn_viewer` returns ``Launch(opened, message)``.  With a display
(``DISPLAY`` or ``WAYLAND_DISPLAY`` set, or macOS/Windows; :func:`has_display`)
it starts the ``rerun`` binary of the installed ``rerun-sdk`` on the file,
detached (own session, no stdin/stdout/stderr) and returns at once.  Without one
it starts nothing and the message says to run ``rerun <path>`` on a machine with
a display.

Streaming
---------
:func:`stream_view` ``(run_dir, metrics, url)`` reads the run as
:func:`pipeline.execution.postrun.write_view` does and calls :func:`stream_rrd`,
which sends the recording (blueprint first) to the rerun gRPC server at ``url``:
a native viewer started with ``rerun`` (it listens on
``rerun+http://127.0.0.1:9876/proxy``, :data:`DEFAULT_URL`), ``rerun --serve-grpc``
(which keeps the data for viewers that connect later), or a viewer on another
machine.  ``url`` is a ``rerun+http://HOST:PORT/proxy`` URL (``rerun+https://``,
``rerun://``: TLS), a port (on this machine) or None (:func:`grpc_url`).  The
recording id is the run's (:func:`recording_id`), so every update of a campaign
(``record --connect`` after each trial) goes into one recording that grows; each
update sends the whole run again (the viewer then holds the earlier trials' rows
more than once, with equal values).

rerun's ``connect_grpc`` does not fail when nothing listens (it retries in the
background and drops the data), so the address is probed first
(:func:`probe_viewer`: a TCP connection and, for ``rerun+http``, the HTTP/2
preface answered with the server's SETTINGS frame, within
:data:`CONNECT_TIMEOUT`); no viewer there, or something that is not one, is a
:class:`ViewError` (exit code 2, one line) before the logs are read.  Nothing is
written to the run directory.
"""

from __future__ import annotations

import json
import os
import uuid
from collections.abc import Mapping
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from pipeline.errors import PipelineError, ViewError
from pipeline.outputs.blueprint import blueprint
from pipeline.outputs.palette import design_rgb
from pipeline.store.atomic import replaceable
from pipeline.store.manifest import Manifest
from pipeline.store.reading import SOURCES_ENTITY
from pipeline.store.rundir import RRD_FILE
from stages.artifacts import field_kinds
from stages.measure import is_measured

if TYPE_CHECKING:
    import polars as pl

    from pipeline.store.log import DesignLog

RRD_NAME = RRD_FILE
APPLICATION_ID = "poilc"
TRIAL = "trial"
T = "t"
#: namespace of :func:`recording_id` (a fixed UUID: the ids of equal runs are equal)
RECORDING_NAMESPACE = uuid.UUID("8a0f3c52-6a4e-4b8e-9d0c-0f5b7e2a51c4")
#: the signals of a :class:`~stages.artifacts.Trial`, with the sample index of their first row
SIGNALS = {"y": 1, "r": 1, "e": 1, "u": 0, "x": 0}
#: the signals also logged as per-trial bar charts
PROFILES = ("y", "r", "e", "u", "y_true")
#: the signals a run under uncertainty adds (from its ``/uncertainty`` realisations): the true output
UNCERTAIN_SIGNALS = {"y_true": 1}
#: designs whose plant Jacobian is logged, next to their lifted-model estimate (``G_k``,
#: ``Phi_k``); one ``(N*m, N*l)`` matrix per trial is a third of the file otherwise
JACOBIAN_DESIGNS = ("poilc", "ddoilc")
#: metric columns that also get a log10 series
LOG10_COLUMNS = ("rmse", "J")
SIGNAL_COLORS = {
    "y_true": (23, 190, 207),
    "y": (31, 119, 180),
    "r": (110, 110, 110),
    "e": (214, 39, 40),
    "u": (44, 160, 44),
    "x": (148, 103, 189),
}


# --------------------------------------------------------------------------- ids


def recording_id(manifest: Manifest | Mapping | None, run_dir: Path) -> str:
    """A UUID5 of the manifest's ``created``, ``seeds.root`` and ``params``.

    ``created`` has a resolution of one second, so the resolved parameters (which
    include the run directory) are part of the key: two runs started in the same
    second with the same seed still get different ids.  Without a manifest the
    resolved run directory path is used instead.
    """
    manifest = _as_json(manifest) or {}
    seeds = manifest.get("seeds")
    if not isinstance(seeds, Mapping):
        seeds = {}
    created, params = manifest.get("created"), manifest.get("params")
    if created is None and params is None:
        key = f"path:{Path(run_dir).resolve()}"
    else:
        key = json.dumps({"created": created, "seed": seeds.get("root"), "params": params}, sort_keys=True, default=str)
    return str(uuid.uuid5(RECORDING_NAMESPACE, key))


def _as_json(manifest: Manifest | Mapping | None) -> Mapping | None:
    return manifest.to_json() if isinstance(manifest, Manifest) else manifest


def _created_nanos(manifest: Mapping | None) -> int | None:
    if manifest is None:
        return None
    try:
        return int(datetime.fromisoformat(str(manifest["created"])).timestamp() * 1e9)
    except (KeyError, TypeError, ValueError):
        return None


# ------------------------------------------------------------------ arrow helpers


class _Arrow:
    """A component batch made of a ready pyarrow array (for :class:`rerun.ComponentColumn`)."""

    def __init__(self, array):
        self.array = array

    def as_arrow_array(self):
        return self.array


_TENSOR_TYPE = None


def _tensor_array(stack: np.ndarray):
    """``K`` tensors of one shape (``stack[i]``) as one arrow array of rerun ``TensorData``.

    rerun 0.41's Python encoder builds one tensor per call (``TensorDataBatch``
    refuses batches), about 0.4 ms each; this builds the same arrow layout for
    the whole stack at once.  The data type is rerun's own (taken from its
    encoder), and the result equals the concatenation of per-tensor encodings
    (``tests/outputs/test_view.py`` checks it).
    """
    import pyarrow as pa
    from rerun.encodings import TensorDataBatch

    global _TENSOR_TYPE
    if _TENSOR_TYPE is None:
        _TENSOR_TYPE = TensorDataBatch(np.zeros(1)).as_arrow_array().type
    dt = _TENSOR_TYPE
    if stack.dtype == np.bool_:
        stack = stack.astype(np.uint8)
    code = {"f": "F", "i": "I", "u": "U"}.get(stack.dtype.kind, "") + str(8 * stack.dtype.itemsize)
    buf_t = dt.field("buffer").type
    names = [f.name for f in buf_t]
    if code not in names:
        stack, code = stack.astype(np.float64), "F64"
    k, shape = stack.shape[0], stack.shape[1:]
    size = int(np.prod(shape))
    shape_arr = pa.ListArray.from_arrays(
        pa.array(np.arange(k + 1, dtype=np.int32) * len(shape)),
        pa.array(np.tile(np.asarray(shape, dtype=np.uint64), k)),
        type=dt.field("shape").type,
    )
    idx = names.index(code)
    children = [pa.nulls(0, type=f.type) for f in buf_t]
    children[idx] = pa.ListArray.from_arrays(
        pa.array(np.arange(k + 1, dtype=np.int32) * size),
        pa.array(np.ascontiguousarray(stack).reshape(-1)),
        type=buf_t[idx].type,
    )
    type_ids = pa.array(np.full(k, buf_t.type_codes[idx], dtype=np.int8))
    offsets = pa.array(np.arange(k, dtype=np.int32))
    buffer = pa.Array.from_buffers(
        type=buf_t, length=k, buffers=[None, type_ids.buffers()[1], offsets.buffers()[1]], children=children
    )
    return pa.StructArray.from_arrays([shape_arr, pa.nulls(k, dt.field("names").type), buffer], fields=list(dt))


def _tensor_column(descriptor, stack: np.ndarray):
    import rerun as rr

    return rr.ComponentColumn(descriptor, _Arrow(_tensor_array(stack)))


def _path(*parts: str) -> str:
    import rerun as rr

    return "/".join(rr.escape_entity_path_part(str(p)) for p in parts)


def _same_shape_runs(trials: list[int], arrays: list[np.ndarray]):
    """Consecutive (trials, stacked arrays) groups of equal shape and dtype."""
    start = 0
    for i in range(1, len(arrays) + 1):
        if i == len(arrays) or arrays[i].shape != arrays[start].shape or arrays[i].dtype != arrays[start].dtype:
            yield np.asarray(trials[start:i], dtype=np.int64), np.stack(arrays[start:i])
            start = i


# ------------------------------------------------------------------------ writer


class _Writer:
    """Logs one run into one recording stream (columnar calls only, strict mode)."""

    def __init__(self, rec):
        import rerun as rr

        self.rr = rr
        self.rec = rec
        #: entity path -> archetype kind, for the blueprint
        self.entities: dict[str, str] = {}

    def _send(self, path: str, indexes, columns, kind: str) -> None:
        self.rec.send_columns(path, indexes=indexes, columns=columns, strict=True)
        self.entities[path] = kind

    def _static(self, path: str, archetype) -> None:
        self.rec.log(path, archetype, static=True, strict=True)

    def series_style(self, path: str, name: str, color) -> None:
        self._static(path, self.rr.SeriesLines(names=name, colors=[color]))

    def scalars(self, path: str, trials: np.ndarray, values: np.ndarray, name: str, color, t=None) -> None:
        rr = self.rr
        indexes = [rr.TimeColumn(TRIAL, sequence=trials)]
        if t is not None:
            indexes.append(rr.TimeColumn(T, sequence=t))
        self._send(path, indexes, rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)), "scalars")
        self.series_style(path, name, color)

    def tensors(self, path: str, trials, arrays: list[np.ndarray]) -> None:
        rr = self.rr
        for ks, stack in _same_shape_runs(trials, arrays):
            column = _tensor_column(rr.Tensor.descriptor_data(), stack)
            self._send(path, [rr.TimeColumn(TRIAL, sequence=ks)], [column], "tensor")

    def bars(
        self, path: str, trials, arrays: list[np.ndarray], abscissa_start: int = 0, color=None, width=None
    ) -> None:
        rr = self.rr
        lengths = set()
        for ks, stack in _same_shape_runs(trials, [np.asarray(a).reshape(-1) for a in arrays]):
            if stack.dtype == np.bool_:
                stack = stack.astype(np.float64)
            column = _tensor_column(rr.BarChart.descriptor_values(), stack)
            self._send(path, [rr.TimeColumn(TRIAL, sequence=ks)], [column], "bar_chart")
            lengths.add(stack.shape[1])
        if len(lengths) == 1:
            # static styling as plain component batches: BarChart.from_fields() without
            # values trips a converter warning in rerun 0.41
            (n,) = lengths
            comps = rr.components
            style = [
                comps.TensorDataBatch(np.arange(abscissa_start, abscissa_start + n, dtype=np.float64)).described(
                    rr.BarChart.descriptor_abscissa()
                )
            ]
            if color is not None:
                style.append(comps.ColorBatch([color]).described(rr.BarChart.descriptor_color()))
            if width is not None:
                style.append(
                    comps.LengthBatch(np.full(n, width, dtype=np.float32)).described(rr.BarChart.descriptor_widths())
                )
            self._static(path, style)

    # -- the parts of a run

    def signals(self, design: str, log: DesignLog) -> None:
        trials = [rec.trial.trial for rec in log.trials]
        uncertain = any(rec.uncertainty is not None for rec in log.trials)
        for name, first in {**SIGNALS, **(UNCERTAIN_SIGNALS if uncertain else {})}.items():
            if name in UNCERTAIN_SIGNALS:  # the true output beside the measured y, under uncertainty
                arrays = [
                    np.asarray(rec.uncertainty.y_true if rec.uncertainty is not None else rec.trial.y, dtype=np.float64)
                    for rec in log.trials
                ]
            else:
                arrays = [np.asarray(getattr(rec.trial, name), dtype=np.float64) for rec in log.trials]
            arrays = [a.reshape(a.shape[0], -1) for a in arrays]
            channels = max(a.shape[1] for a in arrays)
            ks = np.concatenate([np.full(a.shape[0], k, dtype=np.int64) for k, a in zip(trials, arrays, strict=True)])
            ts = np.concatenate([np.arange(first, first + a.shape[0], dtype=np.int64) for a in arrays])
            for j in range(channels):
                parts = (design, "signals", name) if channels == 1 else (design, "signals", name, str(j))
                label = f"{design} {name}" if channels == 1 else f"{design} {name}[{j}]"
                values = np.concatenate([a[:, j] if j < a.shape[1] else np.full(a.shape[0], np.nan) for a in arrays])
                self.scalars(_path(*parts), ks, values, label, SIGNAL_COLORS[name], t=ts)
                if name in PROFILES:
                    profile = (design, "profile", name) if channels == 1 else (design, "profile", name, str(j))
                    color = (*SIGNAL_COLORS[name], 110) if name == "r" else (*SIGNAL_COLORS[name], 255)
                    self.bars(
                        _path(*profile),
                        trials,
                        [a[:, j] for a in arrays],
                        abscissa_start=first,
                        color=color,
                        width=1.0 if name == "r" else 0.5,
                    )

    def matrices(self, design: str, log: DesignLog) -> None:
        from stages.design import toeplitz

        groups: dict[tuple[str, str], list[tuple[int, np.ndarray]]] = {}
        for rec in log.trials:
            k = rec.trial.trial
            for part, art in (("model", rec.model), ("gain", rec.gain)):
                for field, kind in field_kinds(type(art)).items():
                    if kind is np.ndarray:
                        groups.setdefault((part, field), []).append((k, np.asarray(getattr(art, field))))
            markov = getattr(rec.gain, "markov", None)
            if isinstance(markov, np.ndarray) and markov.ndim == 3 and "G" not in field_kinds(type(rec.model)):
                groups.setdefault(("model", "G"), []).append((k, toeplitz(markov)))
            if design in JACOBIAN_DESIGNS and not is_measured(rec.trial):  # a measured plant has none
                groups.setdefault(("plant", "jacobian"), []).append((k, np.asarray(rec.trial.jacobian)))
        for (part, field), pairs in groups.items():
            pairs = [(k, a) for k, a in pairs if a.ndim and a.size]  # empty: e.g. no centers
            if not pairs:
                continue
            ks, arrays = [k for k, _ in pairs], [a for _, a in pairs]
            path = _path(design, part, field)
            if all(a.ndim == 1 for a in arrays):
                self.bars(path, ks, arrays)
            else:
                self.tensors(path, ks, arrays)

    def metrics(self, design: str, rows, color) -> None:
        """``rows``: the metrics table's rows of this design."""
        import polars as pl

        if rows is None or rows.height == 0:
            return
        trials = rows["trial"].cast(pl.Int64).to_numpy()
        for column, dtype in rows.schema.items():
            if column in ("design", "trial") or not (dtype.is_numeric() or dtype == pl.Boolean):
                continue
            values = rows[column].cast(pl.Float64).to_numpy()  # nulls become NaN
            keep = np.isfinite(values)
            if keep.any():
                self.scalars(_path(design, "metrics", column), trials[keep], values[keep], f"{design} {column}", color)
            if column in LOG10_COLUMNS:
                with np.errstate(all="ignore"):
                    keep = np.isfinite(values) & (values > 0)
                if keep.any():
                    self.scalars(
                        _path(design, "metrics_log10", column),
                        trials[keep],
                        np.log10(values[keep]),
                        f"{design} log10 {column}",
                        color,
                    )


# --------------------------------------------------------------------- blueprint


# ------------------------------------------------------------------------- entry


def _manifest_of(run_dir: Path, manifest: Manifest | Mapping | None) -> Mapping | None:
    """``manifest`` as JSON, or the run directory's when None (a missing manifest is not an error)."""
    if manifest is None:
        try:
            from pipeline.store.manifest import read_manifest

            manifest = read_manifest(run_dir)
        except PipelineError:
            manifest = None
    return _as_json(manifest)


def _record(
    run_dir: Path,
    logs: dict[str, DesignLog],
    metrics: pl.DataFrame,
    manifest: Mapping | None,
    sources: str | None,
    what: str,
):
    """A recording stream holding the whole run, not yet attached to a sink, and its blueprint.

    A new stream buffers what is logged until a sink is attached; the sink is then
    attached with the blueprint as its default (``save(..., default_blueprint=)``,
    ``connect_grpc(..., default_blueprint=)``), and rerun writes the blueprint first,
    then the buffered recording.  So the blueprint is made from the entities actually
    logged and still comes before the data.  ``what`` names the destination in errors.
    """
    import rerun as rr

    rid = recording_id(manifest, run_dir)
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=rid, send_properties=False)
    if not rr.is_enabled(recording=rec):
        raise ViewError(f"{what}: rerun logging is disabled (RERUN={os.environ.get('RERUN', '')!r}); unset RERUN")
    try:
        writer = _Writer(rec)
        rec.send_recording_name(run_dir.name or str(run_dir))
        nanos = _created_nanos(manifest)
        if nanos is not None:
            rec.send_recording_start_time_nanos(nanos)
        if manifest is not None:
            rec.log(
                "run/manifest",
                rr.TextDocument(json.dumps(manifest, indent=2, default=str), media_type="text/plain"),
                static=True,
                strict=True,
            )
        if sources:  # the identity of the logs it was made from (pipeline.store.reading.sources_digest)
            rec.log(SOURCES_ENTITY, rr.TextDocument(sources, media_type="text/plain"), static=True, strict=True)
        per_design = (
            {
                key[0] if isinstance(key, tuple) else key: rows
                for key, rows in metrics.partition_by("design", as_dict=True).items()
            }
            if metrics.height
            else {}
        )
        colours = design_rgb(list(logs))
        for name, log in logs.items():
            if not log.trials:
                continue
            color = colours[name]
            writer.metrics(name, per_design.get(name), color)
            writer.signals(name, log)
            writer.matrices(name, log)
        designs = [name for name, log in logs.items() if log.trials]
        rec.flush()  # everything into the stream's buffer, ahead of the sink
    except BaseException:
        try:
            rec.disconnect()
        except Exception:
            pass
        raise
    return rec, rid, blueprint(designs, writer.entities, TRIAL)


def write_rrd(
    run_dir: Path,
    logs: dict[str, DesignLog],
    metrics: pl.DataFrame,
    path: Path | None = None,
    *,
    manifest: Manifest | Mapping | None = None,
    sources: str | None = None,
) -> Path:
    """Write the rerun recording of a run to ``path`` (default ``run_dir/run.rrd``); return the path.

    ``logs`` and ``metrics`` are what :func:`pipeline.analysis.read_run` and
    :func:`pipeline.analysis.metrics` give; ``manifest`` defaults to the run
    directory's (used for the recording id, name and start time, and logged as
    ``run/manifest``; a missing manifest is not an error).  The blueprint is the
    file's first message, before the data.  The file is written
    to a temporary file in the same directory and renamed into place, so
    ``path`` is either the previous file or the complete new one; the temporary
    file is removed on failure.  Raises :class:`ViewError` when the file cannot
    be written (an unwritable directory, rerun disabled by ``RERUN=off``).
    """
    run_dir = Path(run_dir)
    path = Path(path) if path is not None else run_dir / RRD_NAME
    manifest = _manifest_of(run_dir, manifest)
    if not path.parent.is_dir():
        raise ViewError(f"{path}: cannot write the rerun file (no directory {path.parent})")
    replaceable(path)  # never a device or FIFO (`view --out /dev/null`) replaced by a file
    # created by rerun itself (so with the usual permissions); the random part keeps
    # concurrent writers apart, the leading dot keeps it out of the way
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:12]}.tmp")
    rec = None
    try:
        rec, rid, bp = _record(run_dir, logs, metrics, manifest, sources, str(path))
        # default, not active: a layout the user changed in the viewer is kept until
        # "reset blueprint"; rerun writes it first, then the buffered recording
        try:
            rec.save(tmp, default_blueprint=bp)
        except RuntimeError as exc:  # rerun's "Failed to create file: ..."
            raise ViewError(f"{path}: cannot write the rerun file ({exc})") from exc
        rec.flush()
        rec.disconnect()  # finalizes the file sink: footer written, file closed
        rec = None
        _refuse_foreign_rrd(tmp, rid, path)
        with open(tmp, "r+b") as f:
            os.fsync(f.fileno())
        replaceable(path)
        os.replace(tmp, path)
    except BaseException as exc:
        if rec is not None:
            try:
                rec.disconnect()
            except Exception:
                pass
        tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise ViewError(f"{path}: cannot write the rerun file ({exc.strerror or exc})") from exc
        raise
    return path


# --------------------------------------------------------------------- streaming

#: rerun's default viewer address (a native viewer started with ``rerun`` listens there)
DEFAULT_URL = "rerun+http://127.0.0.1:9876/proxy"
#: the port of a rerun address that names none (rerun's own default)
DEFAULT_PORT = 9876
#: seconds to wait for the connection and the viewer's answer to the probe (:func:`probe_viewer`)
CONNECT_TIMEOUT = 5.0
#: seconds :func:`stream_rrd` waits for rerun's flush
SEND_TIMEOUT = 60.0
_SCHEMES = {"rerun+http": False, "rerun+https": True, "rerun": True}  # scheme -> TLS
#: the HTTP/2 client preface, an empty SETTINGS frame, and a GOAWAY (no error) to leave
_H2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"
_H2_GOAWAY = b"\x00\x00\x08\x07\x00\x00\x00\x00\x00" + bytes(8)
_H2_SETTINGS = 0x04


def grpc_url(url: str | int | None) -> tuple[str, str, int, bool]:
    """``(url, host, port, tls)`` of a rerun gRPC address: a URL ``rerun+http://HOST[:PORT]/proxy``
    (or ``rerun+https://``, ``rerun://``: TLS), a port (``9876``: on this machine), or None
    (:data:`DEFAULT_URL`), as rerun's ``--connect`` takes them.  Raises :class:`ViewError`."""
    from urllib.parse import urlsplit

    if url is None:
        url = DEFAULT_URL
    text = str(url).strip()
    if text.isdigit():
        text = f"rerun+http://127.0.0.1:{text}/proxy"
    try:
        parts = urlsplit(text)
        port = parts.port
    except ValueError as exc:
        raise ViewError(f"{url}: not a rerun viewer address ({exc}); e.g. {DEFAULT_URL}") from None
    if parts.scheme not in _SCHEMES or not parts.hostname or parts.path != "/proxy" or parts.query or parts.fragment:
        raise ViewError(
            f"{url}: not a rerun viewer address; expected rerun+http://HOST:PORT/proxy "
            f"(or rerun+https://, rerun://) or a port, e.g. {DEFAULT_URL}"
        )
    port = DEFAULT_PORT if port is None else port
    if not 0 < port < 65536:
        raise ViewError(f"{url}: port {port} out of range")
    return text, parts.hostname, port, _SCHEMES[parts.scheme]


def probe_viewer(url: str | int | None, timeout: float = CONNECT_TIMEOUT) -> str:
    """Check that a rerun gRPC server (a viewer, or ``rerun --serve-grpc``) listens at ``url``;
    return the address (:func:`grpc_url`).  Raises :class:`ViewError` (one line) otherwise.

    rerun's ``connect_grpc`` never fails: with no server it retries in the background and
    drops the data, and a peer that accepts the connection but does not speak HTTP/2 makes
    it wait for ever when the stream is closed.  So the address is probed first: a TCP
    connection within ``timeout`` seconds and, for ``rerun+http``, the HTTP/2 preface
    answered with the server's SETTINGS frame (what rerun's server sends first).  A TLS
    address (``rerun+https``, ``rerun``) is only probed for the TCP connection.  Not
    caught: a peer that answers the preface and then takes nothing (rerun 0.41 then
    waits without end when the stream is closed).
    """
    import socket

    url, host, port, tls = grpc_url(url)
    start = "start one with `rerun` (a viewer) or `rerun --serve-grpc`"
    try:
        sock = socket.create_connection((host, port), timeout=timeout)
    except TimeoutError:
        raise ViewError(f"{url}: no rerun viewer answered within {timeout:g} s; {start}") from None
    except OSError as exc:
        raise ViewError(f"{url}: no rerun viewer listens there ({exc.strerror or exc}); {start}") from None
    with sock:
        if tls:
            return url
        try:
            sock.sendall(_H2_PREFACE)
            head = b""
            while len(head) < 9:
                data = sock.recv(9 - len(head))
                if not data:
                    break
                head += data
            try:
                sock.sendall(_H2_GOAWAY)
            except OSError:
                pass
        except TimeoutError:
            raise ViewError(
                f"{url}: something listens there but did not answer as a rerun viewer within "
                f"{timeout:g} s (no HTTP/2); {start}"
            ) from None
        except OSError as exc:
            raise ViewError(f"{url}: the connection failed ({exc.strerror or exc}); {start}") from None
    if len(head) < 9 or head[3] != _H2_SETTINGS:
        raise ViewError(f"{url}: something listens there but it is not a rerun viewer (no HTTP/2 answer); {start}")
    return url


def stream_rrd(
    run_dir: Path,
    logs: dict[str, DesignLog],
    metrics: pl.DataFrame,
    url: str | int | None = None,
    *,
    manifest: Manifest | Mapping | None = None,
    sources: str | None = None,
    timeout: float = SEND_TIMEOUT,
) -> str:
    """Send the recording :func:`write_rrd` writes (the same recording id, blueprint first, then
    the data) to the rerun viewer or gRPC server at ``url`` (:func:`grpc_url`; default
    :data:`DEFAULT_URL`); return the address.

    Every call sends the whole run again under the run's recording id
    (:func:`recording_id`), so a viewer shows one recording that grows with each update
    (trials it already had are sent again, as equal rows) rather than one per update.
    Returns once rerun has handed the data to the server (closing the connection waits
    for it; ``timeout`` bounds the probe, at most :data:`CONNECT_TIMEOUT`, and the
    flush).  Raises :class:`ViewError` (exit code 2, one line) when no rerun viewer
    listens at ``url`` (:func:`probe_viewer`), the connection fails while sending, or
    rerun is disabled; rerun itself may then also log its own error lines on stderr.
    Nothing is written to the run directory.
    """
    run_dir = Path(run_dir)
    url = probe_viewer(url, min(timeout, CONNECT_TIMEOUT))
    manifest = _manifest_of(run_dir, manifest)
    rec, _, bp = _record(run_dir, logs, metrics, manifest, sources, url)
    try:
        # default, not active, as in the file: a layout the user changed is kept; the
        # blueprint goes first, then the buffered recording
        rec.connect_grpc(url, default_blueprint=bp)
        rec.flush(timeout_sec=timeout)
    except RuntimeError as exc:  # rerun's "gRPC connection severed ...", "invalid endpoint ..."
        raise ViewError(
            f"{url}: cannot stream the timeline ({str(exc).splitlines()[0] if str(exc) else exc})"
        ) from None
    finally:
        rec.disconnect()  # waits for the gRPC client to hand over what is queued
    return url


def stream_view(
    run_dir: Path, metrics: pl.DataFrame, url: str | int | None = None, *, timeout: float = SEND_TIMEOUT
) -> str:
    """:func:`stream_rrd` of the run at ``run_dir`` from its logs (read as
    :func:`pipeline.execution.postrun.write_view` reads them) and ``metrics``; return the address.

    For ``record --connect`` / ``view --connect``: call it after each recorded trial (under the
    run's lock, like ``write_view``); the viewer shows the run as one recording that grows.
    """
    from pipeline.analysis.restore import read_restored_run
    from pipeline.store.reading import sources_digest

    run_dir = Path(run_dir)
    url = probe_viewer(url, min(timeout, CONNECT_TIMEOUT))  # before reading the logs: fail fast
    manifest, logs = read_restored_run(run_dir)
    return stream_rrd(
        run_dir, logs, metrics, url, manifest=manifest, sources=sources_digest(run_dir, manifest), timeout=timeout
    )


# ------------------------------------------------------------------------ viewer


def _refuse_foreign_rrd(tmp: Path, rid: str, path: Path) -> None:
    """Read back the footer of the finished temporary file: it must hold our recording."""
    from rerun.chunk import RrdReader

    try:
        found = [entry.recording_id for entry in RrdReader(tmp).recordings()]
    except Exception as exc:  # the reader's errors are plain exceptions from the bindings
        raise ViewError(f"{path}: rerun wrote an unreadable file ({exc})") from exc
    if rid not in found:
        raise ViewError(f"{path}: rerun wrote a file without the recording {rid}")
