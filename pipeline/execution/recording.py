"""Campaigns on a machine the pipeline does not simulate: trials measured one at a time.

A campaign is a run directory of ``plant.name: external`` (see ``docs/rig.md``).  :func:`start`
(``python -m pipeline run --set plant.name=external ...``) resolves the case as any run does (the
same random streams: the same ``u_0`` and POILC centres as a simulated run of the same seed),
writes the manifest (each design ``waiting``), an empty finished log per design and the first input
``inputs/<design>/u_0000.csv`` (and ``.npy``), and stops.  The machine plays the input; the user
records what was measured with :func:`record` (``python -m pipeline record DIR FILE``), which

1. takes the run directory's lock and repairs what an interrupted record left (:func:`repair`);
2. reads and checks the file (:func:`pipeline.measurement.read_measurement`): refused, with
   nothing changed, when it is not a measured trial of this campaign, was recorded before (same
   SHA-256), or holds an applied input other than the logged one (a trial out of order);
3. makes the measured :class:`~stages.artifacts.Trial` (:func:`stages.measure.measured_trial`) and
   runs the identify, design and update stages on it with :func:`stages.laws.base.step`, as
   :func:`pipeline.execution.trials.run_design` does for a simulated trial;
4. rewrites the design's log with the new trial in one step (a temporary file renamed over it:
   :meth:`pipeline.store.log.LogWriter.rewrite`), the commit point: before it the trial is not in
   the campaign, after it it is;
5. writes the next input file, then the manifest, then (as asked) the tables, figures and timeline.

A record killed at any moment leaves the log with the trial or without it.  The next record (or
:func:`repair` through :meth:`pipeline.campaign.Campaign.open`) brings the manifest and the input
files back in line with the log; recording the same file again after a record that was killed
once its trial was in completes that record instead of refusing the file as a duplicate.
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.config import EXTERNAL, CommonParams
from pipeline.errors import (
    CampaignComplete,
    ConfigError,
    LogError,
    MeasurementError,
    PipelineWarning,
    RunDirError,
    UserError,
)
from pipeline.execution.case import Case, prepare
from pipeline.execution.resume import refuse_other_blas_threads
from pipeline.execution.trials import NUMERICAL_FAILURES, log_metadata, numerical_failure
from pipeline.measurement import read_measurement
from pipeline.measurement.data import Measurement, TrialShape
from pipeline.measurement.ros2 import refuse_bad_bag_settings
from pipeline.resources import blas_limits, trial_lifted_size
from pipeline.store.inputs import (
    campaign_input,
    campaign_input_digests,
    input_digests,
    input_files,
    write_campaign_input,
)
from pipeline.store.log import LogWriter, TrialRecord, log_path, read_log
from pipeline.store.manifest import (
    MANIFEST,
    DesignEntry,
    HandedOut,
    InputFile,
    Manifest,
    Status,
    encode_manifest,
    new_manifest,
    read_manifest,
    write_manifest,
)
from pipeline.store.reading import refuse_foreign_log, run_config
from pipeline.store.rundir import COMMAND_LINE_REMEDY, RunLock, clear_run_dir, prepare_run_dir, refuse_links
from stages.errors import StageError
from stages.laws.base import STAGES, step
from stages.measure import Provenance, measured_trial

log = logging.getLogger(__name__)


def trial_shape(config) -> TrialShape:
    return TrialShape(N=config.N, n=config.plant.n, l=config.plant.l, m=config.plant.m, dt=config.plant.dt)


# ----------------------------------------------------------------------------------------- start


def start(config, source: str, force: bool = False, remedy: str = COMMAND_LINE_REMEDY) -> Manifest:
    """Start the campaign of ``config`` (``plant.name: external``) in ``config.out``: the manifest,
    an empty log per design and each design's first input file; returns the manifest.

    Everything that can fail (the parameters, the case, the input files the parameters name, the
    run directory) is checked before anything is written; ``force`` replaces a run directory of
    ours, as ``run --force`` does.
    """
    if config.plant.name != EXTERNAL:
        raise ConfigError(f"plant.name = {config.plant.name!r}: a campaign is of plant.name: external")
    case = prepare(config)
    try:  # fixed for the campaign's life: settings no bag could meet would refuse every bag later
        refuse_bad_bag_settings(trial_shape(config), config.measurement)
    except MeasurementError as exc:
        raise ConfigError(f"the campaign's bag settings: {exc}") from None
    out = Path(config.out)
    prepare_run_dir(out, force, remedy)
    with RunLock(out):
        refuse_links(out)
        params = config.model_dump(mode="json", by_alias=True)
        manifest = new_manifest(params, source, config.seed, config.spawn_key)
        manifest.inputs = {key: InputFile.model_validate(entry) for key, entry in input_files(params).items()}
        manifest.seeds.streams = case.streams.used
        for name in case.designs:
            manifest.designs[name] = DesignEntry(
                log=log_path(out, name).name,
                trials_completed=0,
                trials_requested=config.trials,
                status=Status.WAITING,
                next_input=handed_out(0, case.u0),
            )
        manifest.status = Status.WAITING
        encode_manifest(manifest)
        clear_run_dir(out)
        # the manifest first: a start killed after it is completed by the first record's repair
        write_manifest(out, manifest)
        meta = log_metadata(config, manifest)
        for name in case.designs:
            LogWriter.rewrite(log_path(out, name), name, meta, [])
            write_campaign_input(out, name, 0, case.u0)  # the digests the manifest already records
    return manifest


# ---------------------------------------------------------------------------------------- record


@dataclass
class RecordResult:
    """What :func:`record` did: the design, the trial it recorded, the RMSE of every trial so far,
    the next input file (None when the campaign is complete or the design failed), and the error
    that ended the design (its stages failed on this trial)."""

    design: str
    trial: int
    rmse: list[float]
    trials: int
    next_input: Path | None
    error: str | None = None
    #: the record completed one that was killed after its trial was in the log (the same file)
    completed_interrupted: bool = False
    #: what :func:`repair` brought back in line before recording
    repaired: list[str] = field(default_factory=list)
    #: what the reader said of the measured file (a bag's: the clock its signals were timed by)
    notes: tuple[str, ...] = ()

    @property
    def complete(self) -> bool:
        return self.error is None and len(self.rmse) >= self.trials


@dataclass
class _State:
    """A campaign read under its lock: manifest, configuration, case, and the design's complete trials;
    ``repaired``: what :func:`repair` brought in line (every design's), ``own_repaired``: whether
    anything of this design was (the sign of a record of it that was interrupted); ``notes``: what
    the reader said of the measured file."""

    run_dir: Path
    manifest: Manifest
    config: CommonParams
    case: Case
    design: str
    records: list[TrialRecord]
    repaired: list[str]
    own_repaired: bool = False
    #: the repairs' writes, waiting for the record to accept its file (``open_campaign(defer=True)``)
    pending: list[Callable[[], object]] = field(default_factory=list)
    notes: tuple[str, ...] = ()


def _accepted(state: _State) -> None:
    """The record accepted its file: carry out the repairs it deferred (then printed as repaired)."""
    for write in state.pending:
        write()
    state.pending.clear()


def campaign_config(run_dir: Path, manifest: Manifest):
    """The campaign's configuration; :class:`RunDirError` when the run is not a campaign."""
    if not manifest.campaign:
        plant = manifest.params.get("plant", {}).get("name") if isinstance(manifest.params.get("plant"), dict) else None
        raise RunDirError(
            f"{run_dir}: a run of plant {plant!r}, not a campaign; record takes the directory of a "
            "campaign started with python -m pipeline run --set plant.name=external ..."
        )
    return manifest.config(str(Path(run_dir) / "manifest.json"))


def choose_design(run_dir: Path, manifest: Manifest, design: str | None) -> str:
    names = list(manifest.designs)
    if design is None:
        if len(names) != 1:
            raise UserError(f"{run_dir}: the campaign has designs {', '.join(names)}; name one with --design")
        return names[0]
    if design not in manifest.designs:
        raise UserError(
            f"--design {design}: not a design of the campaign in {run_dir} (its designs: {', '.join(names)})"
        )
    return design


def repair(
    run_dir: Path, manifest: Manifest, config, case: Case, name: str, deferred: list[Callable[[], object]] | None = None
) -> tuple[list[TrialRecord], list[str]]:
    """Bring design ``name``'s manifest entry and input files in line with its log (under the lock);
    returns the log's complete trials and what was repaired.  With ``deferred``, the files are not
    written yet: the writes are appended to it, for a record to carry out once it accepts its file
    (a refused record changes nothing).

    The log is the campaign's record: a log that ends early (a record killed while writing it in
    an older version, or a start killed before it) is rewritten with its complete trials; a
    manifest that counts fewer trials than the log (a record killed after its commit) is
    updated; a missing or different next input file is written again.  A log with fewer trials
    than the manifest counts, or of another run, is a :class:`LogError`: never repaired.
    """
    run_dir = Path(run_dir)
    entry = manifest.designs[name]
    path = run_dir / entry.log
    repaired: list[str] = []
    meta = log_metadata(config, manifest)
    if not path.exists() and entry.trials_completed == 0:
        LogWriter.rewrite(path, name, meta, [])
        repaired.append(f"created the empty log {path.name}")
    log = read_log(path, name)
    if log.metadata or log.trials:
        refuse_foreign_log(log, name, manifest.model_copy(update={"designs": {}}))  # its trials are checked below
    records = log.trials
    if len(records) < entry.trials_completed:
        raise LogError(
            f"{path}: design {name!r}: {len(records)} complete trials, the manifest says "
            f"{entry.trials_completed}; the log was altered or replaced"
        )
    if log.incomplete or not log.metadata:
        _do(deferred, lambda: LogWriter.rewrite(path, name, meta, records))
        repaired.append(f"rewrote {path.name} with its {len(records)} complete trials ({log.incomplete})")
    if len(records) > entry.trials_completed:
        repaired.append(
            f"the manifest counted {entry.trials_completed} trials of {name!r}, the log holds {len(records)}"
        )
        entry.trials_completed = len(records)
    k = len(records)
    if entry.status != Status.FAILED:
        entry.status = Status.COMPLETE if k >= config.trials else Status.WAITING
    if k < config.trials and entry.status != Status.FAILED:
        u = records[-1].input.u if records else case.u0
        expected = handed_out(k, u)
        if campaign_input_digests(run_dir, name, k) != (expected.csv_sha256, expected.npy_sha256):
            _do(deferred, lambda: write_campaign_input(run_dir, name, k, u))
            repaired.append(f"wrote {campaign_input(run_dir, name, k).relative_to(run_dir)} again")
        if entry.next_input != expected:
            entry.next_input = expected
            repaired.append(f"the manifest's next input of {name!r} is trial {k}'s")
    elif entry.next_input is not None:
        entry.next_input = None
        repaired.append(f"design {name!r} has no next input")
    manifest.status = _campaign_status(manifest)
    if manifest.outputs_pending:
        repaired.append("the tables, figures and timeline of the last record were not written")
    if repaired:
        write_manifest(run_dir, manifest)
    return records, repaired


def _campaign_status(manifest: Manifest) -> Status:
    statuses = [entry.status for entry in manifest.designs.values()]
    if any(s == Status.FAILED for s in statuses):
        return Status.FAILED if all(s in (Status.FAILED, Status.COMPLETE) for s in statuses) else Status.WAITING
    return Status.COMPLETE if all(s == Status.COMPLETE for s in statuses) else Status.WAITING


def _do(deferred: list[Callable[[], object]] | None, write: Callable[[], object]) -> None:
    if deferred is None:
        write()
    else:
        deferred.append(write)


def open_campaign(run_dir: Path, design: str | None, defer: bool = False) -> _State:
    """Read the campaign at ``run_dir`` for design ``design`` and repair it (call under its lock):
    every design, not only this one (the tables a record writes read every log, and a record of
    another design that was interrupted leaves its manifest entry behind its log).  With ``defer``
    the repairs' writes wait in the state's ``pending`` until :func:`_accepted` carries them out."""
    run_dir = Path(run_dir)
    manifest = read_manifest(run_dir)
    config = campaign_config(run_dir, manifest)
    name = choose_design(run_dir, manifest, design)
    case = prepare(run_config(manifest, source=str(run_dir / MANIFEST)))
    pending: list[Callable[[], object]] | None = [] if defer else None
    records, repaired = repair(run_dir, manifest, config, case, name, pending)
    own = bool(repaired)
    for other in manifest.designs:
        if other != name:
            lines = repair(run_dir, manifest, config, case, other, pending)[1]
            repaired += [line for line in lines if line not in repaired]
    return _State(run_dir, manifest, config, case, name, records, repaired, own, pending or [])


def record(run_dir: Path, file: Path, design: str | None = None) -> RecordResult:
    """Record the measured trial in ``file`` as design ``design``'s next trial (see the module
    docstring); returns what was done.  Bad input raises a :class:`UserError` (exit 2) and changes
    nothing: the repairs :func:`repair` finds are written only once the file is accepted."""
    return record_and_derive(run_dir, file, design, derive=False)


def record_and_derive(
    run_dir: Path,
    file: Path,
    design: str | None = None,
    *,
    derive: bool = True,
    figures: bool = True,
    view: bool = True,
    connect: str | None = None,
    on_recorded: Callable[[RecordResult], None] | None = None,
) -> RecordResult:
    """:func:`record`, then (with ``derive``) the tables and, as asked, the figures and ``run.rrd``, and
    (with ``connect``) the timeline streamed to the rerun viewer at that address, all under the
    campaign's lock, as ``python -m pipeline record`` does; ``on_recorded(result)`` is called
    between the two."""
    run_dir, file = Path(run_dir), Path(file)
    refuse_other_directories(run_dir)
    if connect:  # no viewer there: refused before anything is recorded
        from pipeline.outputs.timeline import probe_viewer

        probe_viewer(connect)
    with RunLock(run_dir):
        refuse_links(run_dir)
        state = open_campaign(run_dir, design, defer=True)  # a refused record changes nothing
        # written with the trial's manifest: cleared once the outputs are; a record that writes none
        # (--log-only) is the last record, and the outputs of an earlier one are no longer pending
        state.manifest.outputs_pending = bool(derive or connect)
        result = _record(state, file)
        if on_recorded is not None:
            on_recorded(result)
        if derive or connect:
            _derive(run_dir, derive, figures, view, connect)
            state.manifest.outputs_pending = False
            write_manifest(run_dir, state.manifest)
        elif result.completed_interrupted:  # nothing else writes the manifest then
            write_manifest(run_dir, state.manifest)
    return result


def next_input(run_dir: Path, design: str | None = None) -> tuple[str, int, np.ndarray | None]:
    """``(design, k, u)``: the design, the index of its next trial and that trial's input (None when
    its campaign is complete or it failed), after :func:`repair` under the campaign's lock (so the
    input files are there and match the log)."""
    run_dir = Path(run_dir)
    refuse_other_directories(run_dir)
    with RunLock(run_dir):
        refuse_links(run_dir)
        state = open_campaign(run_dir, design)
    entry = state.manifest.designs[state.design]
    k = len(state.records)
    if entry.status == Status.FAILED or k >= state.config.trials:
        return state.design, k, None
    return state.design, k, state.records[-1].input.u if state.records else state.case.u0


def refuse_other_directories(run_dir: Path) -> None:
    """A missing directory, or one that is not a campaign's, refused before its ``.lock`` is touched."""
    if not run_dir.is_dir():
        raise RunDirError(f"{run_dir}: campaign directory not found")
    campaign_config(run_dir, read_manifest(run_dir))


def _derive(run_dir: Path, derive: bool, figures: bool, view: bool, connect: str | None) -> None:
    from pipeline.execution.postrun import derive_outputs

    if derive:
        tables = derive_outputs(run_dir, figures, view)
        metrics = tables.metrics
    else:
        from pipeline.analysis.tables import analyse

        metrics = analyse(run_dir, workers=1).metrics
    if connect:
        from pipeline.errors import ViewError
        from pipeline.outputs.timeline import stream_view

        try:
            address = stream_view(run_dir, metrics, connect)
        except ViewError as exc:  # the trial is recorded: the viewer's failure is not the record's
            warn(
                f"{exc}; the trial is recorded, `python -m pipeline view {run_dir} --connect {connect}` sends it again"
            )
        else:
            log.info(f"timeline: streamed to {address}")


def _record(state: _State, file: Path) -> RecordResult:
    run_dir, manifest, config, case, name = state.run_dir, state.manifest, state.config, state.case, state.design
    records, entry = state.records, state.manifest.designs[state.design]
    k = len(records)
    if entry.status == Status.FAILED:
        raise UserError(f"{run_dir}: design {name!r} failed at trial {k} ({entry.error}); nothing more can be recorded")
    measurement = read_measurement(file, trial_shape(config), config.measurement)
    state.notes = measurement.notes
    _refuse_beyond_the_bound(file, measurement, config.plant.bound)
    for rec in records:
        if rec.measurement is not None and rec.measurement.sha256 == measurement.sha256:
            j = rec.trial.trial
            if j == k - 1 and state.own_repaired:  # the same file again after a record killed once its trial was in
                _accepted(state)
                return _result(state, records, completed_interrupted=True)
            raise MeasurementError(
                f"{file}: already recorded as trial {j} of design {name!r} "
                f"(the same SHA-256, {measurement.sha256[:12]}..., as {rec.measurement.file!r})"
            )
    _refuse_repeated_signals(file, measurement, records, name)
    if measurement.u is None:
        warn(
            f"{file} holds no applied input: the order of the trials could not be checked (it is recorded as "
            f"trial {k} of design {name!r}; measure the input too, docs/rig.md)"
        )
    if k >= config.trials:
        raise CampaignComplete(
            f"{run_dir}: the campaign of design {name!r} is complete ({k} of {config.trials} "
            f"trials); nothing recorded (--set trials=... starts a longer campaign)"
        )
    refuse_other_blas_threads(run_dir, manifest, {name: records})
    u = records[-1].input.u if records else case.u0
    _refuse_other_applied_input(file, measurement, u, k, records, case, config.measurement.u_tolerance)
    _accepted(state)
    design = case.designs[name]
    trial = measured_trial(k, u, measurement.y, measurement.x, case.r)
    previous = records[-1].model if records else None
    made: list[str] = []
    try:
        with np.errstate(all="ignore"), blas_limits(trial_lifted_size(trial)):  # on the cores a run would use
            model, gain, nxt = step(
                design, [rec.trial for rec in records], previous, trial, lambda stage, _: made.append(stage)
            )
    except StageError as exc:
        return _failed(state, f"design {name!r}: {exc}")
    except NUMERICAL_FAILURES as exc:
        return _failed(state, numerical_failure(name, k, STAGES[len(made)], exc))
    # mypy sees no __init__ of an @artifact class until stages.artifacts.artifact is a dataclass_transform
    provenance = Provenance(
        trial=k,
        file=file.name,
        sha256=measurement.sha256,
        format=measurement.format,
        topics=measurement.topics,
        t_start=measurement.t_start,
        t_end=measurement.t_end,
        max_gap=measurement.max_gap,
        messages=measurement.messages,
        input_measured=measurement.u is not None,
        clock=measurement.clock,
    )
    new = TrialRecord(trial=trial, model=model, gain=gain, input=nxt, measurement=provenance)
    records = [*records, new]
    LogWriter.rewrite(run_dir / entry.log, name, log_metadata(config, manifest), records)  # the commit point
    entry.next_input = None
    if k + 1 < config.trials:
        csv, npy = write_campaign_input(run_dir, name, k + 1, nxt.u)
        entry.next_input = HandedOut(trial=k + 1, csv_sha256=csv, npy_sha256=npy)
    entry.trials_completed = k + 1
    entry.status = Status.COMPLETE if k + 1 >= config.trials else Status.WAITING
    manifest.status = _campaign_status(manifest)
    write_manifest(run_dir, manifest)
    return _result(state, records)


def _refuse_repeated_signals(file: Path, measurement: Measurement, records: list[TrialRecord], name: str) -> None:
    """Refuse a measurement whose ``y`` and ``x`` are, sample for sample and bit for bit, those of a
    trial already in the log: the same trial recorded again from another file (whatever its bytes:
    another format, other stamps, a copy with a column moved).  Noise and a changed input make a
    real trial differ from every earlier one."""
    y0, y, x = measurement.y[0], measurement.y[1:], measurement.x
    for rec in records:
        t = rec.trial
        if (
            t.y.shape == y.shape
            and t.x.shape == x.shape
            and t.y.tobytes() == y.tobytes()
            and t.y0.tobytes() == y0.tobytes()
            and t.x.tobytes() == x.tobytes()
        ):
            source = f" (recorded from {rec.measurement.file!r})" if rec.measurement is not None else ""
            raise MeasurementError(
                f"{file}: the same measured {'y and x' if x.size else 'y'}, sample for sample, as trial "
                f"{t.trial} of design {name!r}{source}: already recorded"
            )


def _refuse_beyond_the_bound(file: Path, measurement: Measurement, bound: float) -> None:
    """A measured ``y`` or ``x`` above ``plant.bound`` is refused as a value that is not finite is (a
    simulated trial that far out ends its design as diverged): a glitch of the machine's, taken in,
    would end the design or hand the machine an input learnt from it."""
    for signal, values in (("y", measurement.y), ("x", measurement.x)):
        if values.size and np.max(np.abs(values)) > bound:
            k, i = np.unravel_index(int(np.argmax(np.abs(values))), values.shape)
            raise MeasurementError(
                f"{file}: {signal}{i + 1 if values.shape[1] > 1 else ''} at sample {k} is {float(values[k, i])!r}, beyond "
                f"plant.bound = {bound:g}: a glitch, or a machine that diverged (measure the trial again; a campaign "
                "with a larger bound starts with --set plant.bound=...)"
            )


def _refuse_other_applied_input(
    file: Path,
    measurement: Measurement,
    u: np.ndarray,
    k: int,
    records: list[TrialRecord],
    case: Case,
    tolerance: float,
) -> None:
    """A measured applied input must be the logged input of trial ``k``; when it is another trial's, say which."""
    if measurement.u is None:
        return
    if measurement.u.shape != u.shape:
        raise MeasurementError(f"{file}: the applied input has shape {measurement.u.shape}, the campaign's {u.shape}")

    def close(a: np.ndarray, b: np.ndarray) -> bool:
        return bool(np.all(np.abs(a - b) <= tolerance * np.maximum(1.0, np.abs(b))))

    if close(measurement.u, u):
        return
    inputs = [case.u0] + [rec.input.u for rec in records]
    other = [j for j, v in enumerate(inputs) if j != k and close(measurement.u, v)]
    worst = int(np.argmax(np.abs(measurement.u - u).max(axis=1)))
    if other:
        raise MeasurementError(
            f"{file}: the applied input is that of trial {other[-1]} (u_{other[-1]:04d}), not of trial "
            f"{k}, the next to record: a trial out of order"
        )
    raise MeasurementError(
        f"{file}: the applied input differs from the logged input of trial {k} (u_{k:04d}): at "
        f"t = {worst}, {measurement.u[worst].tolist()} against {u[worst].tolist()} (tolerance "
        f"measurement.u_tolerance = {tolerance:g}, relative above 1)"
    )


def handed_out(trial: int, u: np.ndarray) -> HandedOut:
    """What the manifest records of the input file handed to the machine for ``trial``."""
    csv, npy = input_digests(u)
    return HandedOut(trial=trial, csv_sha256=csv, npy_sha256=npy)


def _failed(state: _State, error: str) -> RecordResult:
    """The design's stages failed on the measured trial: it ends, as in a simulated run (its earlier
    trials stay in the log, the manifest records the failure)."""
    entry = state.manifest.designs[state.design]
    entry.status, entry.error, entry.next_input = Status.FAILED, error, None
    state.manifest.status = _campaign_status(state.manifest)
    write_manifest(state.run_dir, state.manifest)
    result = _result(state, state.records)
    result.error = error
    result.next_input = None
    return result


def _result(state: _State, records: list[TrialRecord], completed_interrupted: bool = False) -> RecordResult:
    with np.errstate(over="ignore"):  # a measurement near the float limit: its RMSE is inf, said as such
        rmse = [float(np.sqrt(np.mean(rec.trial.e**2))) for rec in records]
    k = len(records)
    trials = state.config.trials
    nxt = campaign_input(state.run_dir, state.design, k) if k < trials else None
    return RecordResult(
        design=state.design,
        trial=k - 1,
        rmse=rmse,
        trials=trials,
        next_input=nxt,
        completed_interrupted=completed_interrupted,
        repaired=state.repaired,
        notes=state.notes,
    )


def next_steps(run_dir: Path, design: str, k: int, several: bool) -> str:
    """What the user does next for design ``design`` whose next trial is ``k``."""
    option = f" --design {design}" if several else ""
    path = campaign_input(run_dir, design, k)
    return (
        f"next: play {path} (or {path.with_suffix('.npy').name}) on the machine, then record what was measured:\n"
        f"  python -m pipeline record {run_dir} MEASURED_FILE{option}\n"
        "(MEASURED_FILE: a .csv, a ROS 2 bag's .mcap or its directory; docs/rig.md)"
    )


def warn(message: str) -> None:
    warnings.warn(message, PipelineWarning, stacklevel=3)
