"""Restoring the gains a log holds as digests only: the design stage run again on the logged model.

A POILC log written with ``poilc.gain_storage: digest`` holds ``P`` and ``L`` as SHA-256 digests;
reading such a run for analysis, figures, the timeline or a replay recomputes them
(:meth:`stages.laws.base.Design.restore`) with the design rebuilt from the manifest's parameters
(:func:`rebuild_design`), and the result must match the digests bit for bit.  This runs a stage,
so it lives here, above the store that reads the files (:mod:`pipeline.store.reading`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from pipeline.config import load_array
from pipeline.errors import ConfigError, LogError, ReplayError
from pipeline.resources import blas_limits, refuse_beyond_memory, trial_lifted_size
from pipeline.seeds import Streams
from pipeline.store.log import DesignLog
from pipeline.store.manifest import MANIFEST, Manifest, blas_threads_difference
from pipeline.store.reading import read_run, run_config
from stages.artifacts import Artifact
from stages.errors import ParameterError
from stages.laws import DESIGNS, Design, Setup
from stages.update import update_rule, with_update_rule


def read_restored_run(run_dir: Path) -> tuple[Manifest, dict[str, DesignLog]]:
    """:func:`pipeline.store.reading.read_run`, with every digest-only gain restored (:func:`restore_gains`)."""
    manifest, logs = read_run(run_dir)
    restore_gains(manifest, logs)
    return manifest, logs


def rebuild_design(
    manifest: Manifest, name: str, log: DesignLog, overrides: Sequence[str] = (), source: str = MANIFEST
) -> Design:
    """The design ``name`` built from the manifest's parameters (plus overrides) and the log's dimensions."""
    config = run_config(manifest, overrides, source)
    if not log.trials:
        raise ReplayError(f"{log.path}: design {name!r} has no complete trial to replay")
    first = log.trials[0].trial
    N, l = first.u.shape  # noqa: E741
    n, m = first.x.shape[1], first.y.shape[1]
    if overrides:  # `stage --set` may ask for more than the run did (ddpilc.n_p, poilc.lifting.n_centers, ...)
        refuse_beyond_memory(config, n, l, m)
    setup = Setup(N=N, n=n, l=l, m=m, x0=first.x[0], rng=Streams(config.seed, config.spawn_key), load_array=load_array)
    try:
        return with_update_rule(DESIGNS[name].build(getattr(config, name), setup), update_rule(config.update, N))
    except ParameterError as exc:
        raise ConfigError(str(exc)) from None


def restored_gain(design: Design, rec, log: DesignLog) -> Artifact:
    """The gain of ``rec`` with every matrix: a digest-only logged gain (``P``, ``L`` as SHA-256
    digests) is recomputed by the design stage from the logged model (:meth:`Design.restore`) and
    must match its digests."""
    return _restored(design, rec, log)[0]


def _restored(design: Design, rec, log: DesignLog) -> tuple[Artifact, dict[str, float]]:
    """:func:`restored_gain` and the per-trial columns its restoration computed (``{}`` for a gain
    logged in full)."""
    gain = rec.gain
    if not gain.digest_only:
        return gain, {}
    new, known = design.restore(rec.model, gain)
    if new.for_log() != gain:
        raise LogError(
            f"{log.path}: design {log.design!r}: trial {rec.trial.trial}: the design stage does not give "
            "back the logged P and L bit for bit (their digests differ); the environment differs from the "
            "run's, or the log was altered"
        )
    return new, known


def restore_gains(manifest: Manifest, logs: dict[str, DesignLog]) -> None:
    """Replace every digest-only logged gain by the full one (see :func:`restored_gain`), in place."""
    for name, log in logs.items():
        decoded = [rec for rec in log.trials if rec is not None]  # (a partial read leaves trials undecoded)
        if not any(rec.gain.digest_only for rec in decoded):
            continue
        built = rebuild_design(manifest, name, DesignLog(path=log.path, metadata=log.metadata, trials=decoded))
        first = decoded[0].trial
        with blas_limits(trial_lifted_size(first)):
            for rec in decoded:
                try:
                    rec.gain, rec.known = _restored(built, rec, log)
                except LogError as exc:
                    raise LogError(f"{exc}{blas_threads_difference(manifest)}") from None
