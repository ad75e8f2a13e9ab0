"""The trial loop: the only place that sequences the stages.

:func:`pipeline.execution.case.prepare` resolves everything a run needs (plant,
reference, initial input, the designs with their parameters) and raises
:class:`~pipeline.errors.ConfigError` before anything is written.  ``run`` then
takes the run directory's lock (:class:`pipeline.store.rundir.RunLock`) and, for
each design, loops over trials:

    simulate -> /trial -> identify -> /model -> design -> /gain -> update -> /input -> /trial_end

appending each artifact to the design's log before the next stage consumes it.
A stage error (divergence, a rejected model, a failed Riccati solve) ends that
design: its earlier trials stay in the log, the manifest records the failure, and
the other designs still run.

``run(..., resume=True)`` continues an interrupted run in the same directory
(:func:`pipeline.execution.resume.plan_resume`): the parameters must equal the
manifest's; each design that did not finish
continues after the last complete trial of its log (:meth:`LogWriter.resume`),
from the logged state (the last model, the last trials, the next input), so
the logs end with the same decoded content as an uninterrupted run's.
"""

from __future__ import annotations

import time
import traceback
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import cast

import numpy as np

from pipeline.config import EXTERNAL
from pipeline.errors import ConfigError, PipelineWarning, RunDirError
from pipeline.execution.case import Case, prepare
from pipeline.execution.resume import plan_resume
from pipeline.resources import blas_limits, lifted_size
from pipeline.store.inputs import input_files
from pipeline.store.log import UNCERTAINTY_TOPIC, LogWriter, TrialRecord, log_path
from pipeline.store.manifest import (
    MANIFEST,
    PARAMS_DIGEST,
    DesignEntry,
    InputFile,
    Manifest,
    Resumed,
    Status,
    encode_manifest,
    fingerprint,
    new_manifest,
    params_digest,
    utc_now,
    write_manifest,
)
from pipeline.store.rundir import RunLock, clear_run_dir, prepare_run_dir, refuse_links
from stages.artifacts import Artifact, Trial
from stages.errors import StageError
from stages.laws import Design
from stages.laws.base import STAGES, step
from stages.simulate import Plant, simulate


@dataclass
class DesignOutcome:
    design: str
    trials: int
    error: str | None = None
    seconds: float = 0.0
    stage_seconds: dict[str, float] = field(default_factory=dict)
    #: the traceback of an error the stages did not raise on purpose (a user plant's, a numerical failure)
    traceback: str | None = None


#: what a stage raises on a numerical failure of its own (an SVD that does not converge on non-finite
#: data, Python float overflow): it ends the design, as a stage error does, never the run
NUMERICAL_FAILURES = (np.linalg.LinAlgError, OverflowError)


#: the log topic of each stage's artifact
TOPICS = {"identify": "/model", "design": "/gain", "update": "/input"}


def numerical_failure(name: str, k: int, stage: str, exc: Exception) -> str:
    """The manifest's error of design ``name`` whose ``stage`` failed numerically on trial ``k``."""
    return f"design {name!r}: trial {k}: {stage} stage: numerical failure ({type(exc).__name__}: {exc})"


def run_design(
    case: Case, name: str, design: Design, writer: LogWriter, progress, done: Sequence[TrialRecord] = ()
) -> DesignOutcome:
    """Run the trials of one design after those in ``done``, logging every artifact; stage errors end the design.

    So do a user plant's errors (:class:`~stages.errors.PlantError`, its traceback in the outcome) and
    numerical failures of a stage (``numpy.linalg.LinAlgError``, e.g. an SVD that does not converge on
    non-finite data; ``OverflowError`` of Python float arithmetic).  Floating-point warnings are silenced: a non-finite result is caught as a
    divergence, a rejected model or a failed design, naming the trial.
    """
    cfgc = case.config
    plant = cast(Plant, case.plant)  # simulated: run refuses plant.name external (a campaign's, recorded)
    outcome = DesignOutcome(
        design=name,
        trials=len(done),
        stage_seconds=dict.fromkeys(("simulate", "identify", "design", "update", "log"), 0.0),
    )
    clock = outcome.stage_seconds
    history: list[Trial] = design.window([rec.trial for rec in done])
    model = done[-1].model if done else None
    u = done[-1].input.u if done else case.u0
    start = time.perf_counter()
    k, stage = len(done), "simulate"
    mark = start

    def logged(name: str, artifact: Artifact) -> None:  # each stage's artifact, as step makes it: timed, logged
        nonlocal stage, mark
        t = time.perf_counter()
        clock[name] += t - mark
        writer.write(TOPICS[name], artifact)
        if name == "update":
            writer.end_trial()
        else:
            stage = STAGES[STAGES.index(name) + 1]
        mark = time.perf_counter()
        clock["log"] += mark - t

    try:
        with np.errstate(all="ignore"):
            for k in range(len(done), cfgc.trials):
                stage = "simulate"
                t0 = time.perf_counter()
                if case.uncertainty is None:
                    trial, realisation = simulate(plant, u, case.x0, case.r, k, cfgc.plant.bound), None
                else:
                    trial, realisation = case.uncertainty.run(simulate, plant, u, case.x0, case.r, k, cfgc.plant.bound)
                t1 = time.perf_counter()
                if realisation is not None:
                    writer.write(UNCERTAINTY_TOPIC, realisation)
                writer.write("/trial", trial)
                mark = time.perf_counter()
                clock["simulate"] += t1 - t0
                clock["log"] += mark - t1
                stage = STAGES[0]
                model, _, nxt = step(design, history, model, trial, on_stage=logged)
                history = design.window([*history, trial])
                outcome.trials = k + 1
                u = nxt.u
                progress.update(1)
    except StageError as exc:
        outcome.error = f"design {name!r}: {exc}"
        outcome.traceback = getattr(exc, "traceback", None) or None
    except NUMERICAL_FAILURES as exc:  # a numerical failure of this design, not of the run
        outcome.error = numerical_failure(name, k, stage, exc)
        outcome.traceback = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__, limit=-20))
    outcome.seconds = time.perf_counter() - start
    return outcome


def run(
    config,
    source: str,
    force: bool = False,
    show_progress: bool = True,
    resume: bool = False,
    on_design_done: Callable[[str], None] | None = None,
    after: Callable[[Manifest], None] | None = None,
) -> Manifest:
    """Run every design of ``config``; returns the manifest (also written to the run directory).

    With ``resume``, continue the interrupted run in ``config.out`` instead
    (designs already complete or failed are left as they are).  ``on_design_done(name)``
    is called when a design has finished (complete or failed), its log closed and the
    manifest saying so written (:mod:`pipeline.execution.postrun` starts its analysis then);
    ``after(manifest)`` when every design has, still under the run's lock (the tables,
    figures and timeline are written then, so that no second run can write between them).
    """
    if config.plant.name == EXTERNAL:
        raise ConfigError(
            "plant.name = 'external': a campaign's trials are measured on the machine, not simulated; "
            "start it with python -m pipeline run and record each trial with python -m pipeline record "
            "(docs/rig.md); a sweep cannot run it"
        )
    case = prepare(config)
    out = Path(config.out)
    if resume and not (out / MANIFEST).is_file():
        raise RunDirError(f"{out}: no run to resume ({MANIFEST} not found); run without --resume")
    if not resume:
        prepare_run_dir(out, force)
    with RunLock(out):  # held from here to the last derived file: no second run writes beside this one
        refuse_links(out)
        manifest = _start(case, config, source, out, resume, show_progress, on_design_done)
        if after is not None:
            after(manifest)
        return manifest


def _start(
    case: Case,
    config,
    source: str,
    out: Path,
    resume: bool,
    show_progress: bool,
    on_design_done: Callable[[str], None] | None,
) -> Manifest:
    if resume:
        manifest, done, repair = plan_resume(config, out)
        now = fingerprint()
        if manifest.fingerprint.digest != now["digest"]:
            warnings.warn(
                f"{out}: resuming in another environment than the run's (fingerprint {now['digest'][:12]}, "
                f"run {manifest.fingerprint.digest[:12]}): the resumed trials may differ "
                "in the last bits from an uninterrupted run",
                PipelineWarning,
                stacklevel=2,
            )
        before = manifest.designs and next(iter(manifest.designs.values())).trials_requested
        extended = [before, config.trials] if before and before != config.trials else None
        manifest.resumed = [
            *manifest.resumed,
            Resumed(
                at=utc_now(),
                fingerprint=now["digest"],
                from_trial={d: len(r) for d, r in done.items()},
                **({"trials": extended} if extended else {}),
            ),
        ]
        if extended:  # the parameters are the extension's now (the resumed entry keeps the earlier trials)
            manifest.params_source = source
        for entry in manifest.designs.values():
            entry.trials_requested = config.trials
        manifest.status = Status.RUNNING
    else:
        # everything that can fail is done before anything is deleted: the input files are read, the
        # manifest is built and encoded, and the directory is checked (again, under the lock) to hold
        # nothing but a run of ours
        params = config.model_dump(mode="json", by_alias=True)
        inputs = input_files(params)
        manifest = new_manifest(params, source, config.seed, config.spawn_key)
        manifest.inputs = {key: InputFile.model_validate(entry) for key, entry in inputs.items()}
        manifest.seeds.streams = case.streams.used
        for name in case.designs:
            manifest.designs[name] = DesignEntry(
                log=log_path(out, name).name,
                trials_completed=0,
                trials_requested=config.trials,
                status=Status.PENDING,
                error=None,
            )
        encode_manifest(manifest)
        clear_run_dir(out)
        done, repair = {name: [] for name in case.designs}, {}
    return _run(case, config, out, manifest, done, repair, show_progress, on_design_done)


def log_metadata(config, manifest: Manifest) -> dict[str, str]:
    """The metadata record of every design log of the run (checked by :func:`pipeline.store.rundir.refuse_foreign_log`)."""
    return {
        "seed": str(config.seed),
        "trials": str(config.trials),
        "N": str(config.N),
        PARAMS_DIGEST: params_digest(manifest.params),
    }


def _run(
    case: Case,
    config,
    out: Path,
    manifest: Manifest,
    done: dict,
    repair: dict,
    show_progress: bool,
    on_design_done: Callable[[str], None] | None,
) -> Manifest:
    meta = log_metadata(config, manifest)
    write_manifest(out, manifest)  # first: a log rewritten below for an extended run is then one of its logs
    for name, records in repair.items():
        LogWriter.resume(log_path(out, name), name, meta, records).close()
    from tqdm import tqdm

    todo = {name: design for name, design in case.designs.items() if name in done}
    total = sum(config.trials - len(done[name]) for name in todo)
    with tqdm(total=total, unit="trial", disable=None if show_progress else True, leave=False) as bar:
        for name, design in todo.items():
            bar.set_description(name)
            path = log_path(out, name)
            entry = manifest.designs.setdefault(name, DesignEntry(log=path.name, trials_requested=config.trials))
            entry.status, entry.trials_completed, entry.error = Status.RUNNING, len(done[name]), None
            write_manifest(out, manifest)
            opened = LogWriter.resume(path, name, meta, done[name]) if done[name] else LogWriter(path, name, meta)
            with opened as writer, blas_limits(lifted_size(config.N, case.plant.l, case.plant.m)):
                outcome = run_design(case, name, design, writer, bar, done[name])
            bar.update(config.trials - outcome.trials)
            # after a resume, the seconds are those of the resumed trials
            entry.log, entry.trials_completed, entry.trials_requested = path.name, outcome.trials, config.trials
            entry.status = Status.FAILED if outcome.error else Status.COMPLETE
            entry.error = outcome.error
            if outcome.traceback:
                entry.traceback = outcome.traceback
            entry.seconds = round(outcome.seconds, 4)
            entry.stage_seconds = {k: round(v, 4) for k, v in outcome.stage_seconds.items()}
            write_manifest(out, manifest)
            if on_design_done is not None:
                on_design_done(name)
    failed = [d for d, v in manifest.designs.items() if v.status != Status.COMPLETE]
    manifest.status = Status.FAILED if failed else Status.COMPLETE
    write_manifest(out, manifest)
    return manifest
