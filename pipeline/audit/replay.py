"""Stage replay: run one stage again from its logged inputs and compare with its logged output.

For trial ``k`` of a design the logged inputs of each stage are

- ``identify``: the trials of its data window (the last ``memory`` trials up to
  ``k``) and the model logged after trial ``k-1`` (none for ``k = 0``);
- ``design``: the model logged after trial ``k``;
- ``update``: trial ``k`` and the gain logged after it,

and the logged outputs are the model, the gain and the next input of trial ``k``.
The design is rebuilt from the parameters in the run's manifest (with ``--set``
overrides, e.g. ``poilc.solver=iteration``) and the plant dimensions read from
the log, never from the plant itself: replay needs neither the simulator nor the
plant's code.  Without overrides a replayed output must equal the logged one
bit for bit (:meth:`stages.artifacts.Artifact.__eq__`); :func:`compare` says how
far it is otherwise, field by field.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.analysis.restore import rebuild_design, restore_gains, restored_gain
from pipeline.errors import ReplayError
from pipeline.resources import blas_limits, trial_lifted_size
from pipeline.store.log import DesignLog
from pipeline.store.manifest import MANIFEST, Manifest, read_manifest
from pipeline.store.reading import finished_designs, read_design
from stages.artifacts import Artifact, field_kinds
from stages.errors import StageError
from stages.laws import Design
from stages.laws.base import STAGES


@dataclass(frozen=True)
class FieldDifference:
    """How one field of a replayed artifact differs from the logged one."""

    field: str
    equal: bool  # bit for bit
    max_abs: float | None = None  # arrays and floats of equal shape
    max_rel: float | None = None  # max |new - old| / max |old|
    note: str = ""


@dataclass(frozen=True)
class StageResult:
    design: str
    trial: int
    stage: str
    equal: bool
    fields: tuple[FieldDifference, ...]
    error: str | None = None  # the stage raised on replay

    def describe(self) -> str:
        head = f"{self.design} trial {self.trial} {self.stage}"
        if self.error:
            return f"{head}: the stage raised on replay: {self.error}"
        if self.equal:
            return f"{head}: identical bit for bit"
        diffs = [f for f in self.fields if not f.equal]
        parts = []
        for f in diffs:
            if f.max_abs is not None:
                parts.append(f"{f.field} (max |diff| {f.max_abs:.3g}, relative {f.max_rel:.3g})")
            else:
                parts.append(f"{f.field} ({f.note})")
        return f"{head}: differs in {', '.join(parts)}"


def compare(new: Artifact, logged: Artifact) -> tuple[FieldDifference, ...]:
    """Field-by-field differences between a replayed and a logged artifact of the same type."""
    out = []
    for name, kind in field_kinds(type(logged)).items():
        a, b = getattr(new, name), getattr(logged, name)
        if kind is np.ndarray:
            if a.shape != b.shape or a.dtype != b.dtype:
                out.append(
                    FieldDifference(name, False, note=f"shape/dtype {a.shape} {a.dtype} vs logged {b.shape} {b.dtype}")
                )
                continue
            equal = a.tobytes() == b.tobytes()
            if a.dtype.kind in "fc" and a.size:
                with np.errstate(all="ignore"):
                    diff = float(np.max(np.abs(a - b)))
                    scale = float(np.max(np.abs(b)))
                out.append(
                    FieldDifference(name, equal, diff, diff / scale if scale else (0.0 if diff == 0 else float("inf")))
                )
            else:
                out.append(FieldDifference(name, equal, note="" if equal else f"{int(np.sum(a != b))} entries differ"))
        elif kind is float:
            equal = np.float64(a).tobytes() == np.float64(b).tobytes()
            diff = abs(a - b)
            out.append(FieldDifference(name, equal, diff, diff / abs(b) if b else (0.0 if diff == 0 else float("inf"))))
        else:
            out.append(FieldDifference(name, a == b, note="" if a == b else f"{a!r} vs logged {b!r}"))
    return tuple(out)


def replay_stage(design: Design, log: DesignLog, k: int, stage: str) -> tuple[Artifact | None, Artifact, str | None]:
    """``(replayed, logged, error)`` for ``stage`` of trial ``k`` (``error`` when the stage raised)."""
    records = log.trials
    rec = records[k]
    try:
        if stage == "identify":
            history = [r.trial for r in design.window(records[: k + 1])]
            previous = records[k - 1].model if k else None
            return design.identify(history, previous), rec.model, None
        if stage == "design":  # a digest-only logged gain is restored (open_run): compare every matrix
            return design.design(rec.model), rec.gain, None
        if stage == "update":
            return design.update(rec.trial, restored_gain(design, rec, log)), rec.input, None
    except StageError as exc:
        return None, getattr(rec, {"identify": "model", "design": "gain", "update": "input"}[stage]), str(exc)
    raise ValueError(f"unknown stage {stage!r}")


def run_stage(design: Design, log: DesignLog, name: str, k: int, stage: str) -> StageResult:
    first = log.trials[0].trial
    with blas_limits(trial_lifted_size(first)):  # as the run had it
        new, logged, error = replay_stage(design, log, k, stage)
    if error is not None:
        return StageResult(name, k, stage, False, (), error)
    assert new is not None  # replay_stage gives no artifact only with an error
    fields = compare(new, logged)
    return StageResult(name, k, stage, new == logged, fields)


def open_run(run_dir: Path, designs: Sequence[str] | None = None) -> tuple[Manifest, dict[str, DesignLog]]:
    """The manifest and the logs of ``designs`` (all by default), digest-only gains restored with the
    run's own parameters (so that ``--set`` changes only the replayed stage)."""
    manifest = read_manifest(run_dir)
    names = finished_designs(run_dir, manifest)
    unknown = [d for d in designs or () if d not in names]
    if unknown:
        raise ReplayError(f"{run_dir}: no design {unknown[0]!r} in this run (it has {', '.join(names)})")
    logs = {d: read_design(run_dir, d, manifest) for d in (designs or names)}
    restore_gains(manifest, logs)
    return manifest, logs


def stage(run_dir: Path, stage_name: str, design: str, trial: int, overrides: Sequence[str] = ()) -> StageResult:
    """Replay one stage of one trial of one design of the run at ``run_dir``."""
    manifest, logs = open_run(run_dir, [design])
    log = logs[design]
    if not log.trials:
        raise ReplayError(f"{log.path}: design {design!r} has no complete trial to replay")
    if not 0 <= trial < len(log.trials):
        last = len(log.trials) - 1
        raise ReplayError(f"{log.path}: design {design!r} has trials 0..{last}, not trial {trial}")
    built = rebuild_design(manifest, design, log, overrides, str(Path(run_dir) / MANIFEST))
    return run_stage(built, log, design, trial, stage_name)


def replay(run_dir: Path, designs: Sequence[str] | None = None) -> list[StageResult]:
    """Every stage of every trial of every design (or of ``designs``), from the logged inputs."""
    manifest, logs = open_run(run_dir, designs)
    results = []
    for name, log in logs.items():
        if not log.trials:
            continue
        built = rebuild_design(manifest, name, log, (), str(Path(run_dir) / MANIFEST))
        for k in range(len(log.trials)):
            for s in STAGES:
                results.append(run_stage(built, log, name, k, s))
    return results
