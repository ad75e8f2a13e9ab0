"""Analysis from the logs alone: polars tables per design, trial and sample.

Nothing here imports the simulator: every number is computed from the artifacts
in the design logs listed by the run's manifest, through the design modules'
pure analysis hooks (``lifted``, ``predict``).  What is computed from each design's log is
kept in its analysis cache (:mod:`pipeline.analysis.cache`), so that a log that grew is analysed
only where it is new (:func:`extended_state`, bit for bit :func:`fresh_state`).  Three tables,
written as parquet in the run directory by :func:`write_tables`:

``metrics.parquet``, one row per design x trial:
    ``design``, ``trial``; ``rmse`` (eq. 70 over the ``N*m`` entries of ``e_k``, the error of
    the true output); ``rmse_measured`` (the same of the error the design saw, against the
    measured output: different only under ``uncertainty.output_noise``; in a campaign, whose
    true output is unknown, both are the measured one's);
    ``modelling_error`` (eq. 69, ``||y_k - y_m|| / ||y_k||`` with ``y_m`` the output
    of the model identified after trial ``k`` driven by ``u_k``: in-sample) and
    ``modelling_error_ahead`` (the model after trial ``k-1``, the one the gain of
    ``u_k`` was designed with: one-trial-ahead), null where the design has no
    model or it cannot predict; ``J`` (eq. 34, ``e_k^T P_k e_k``, null without a
    ``P``); the bound-check columns of :mod:`pipeline.analysis.bounds`; then every scalar
    field of the design's model and gain artifacts (for POILC
    ``spectral_radius``, ``condition_number``, ``kept_previous``, ``residual``,
    ``iterations``, ...).
``samples.parquet``, one row per design x trial x sample x channel:
    ``design``, ``trial``, ``t`` (1..N), ``channel``; ``r``, ``y``, ``e`` at time
    ``t`` (the true output and its error), ``y_measured`` (what the design saw) and ``u``,
    the input ``u_k(t-1)`` (null where the channel has no output or no input).

Under uncertainty (:mod:`stages.simulate.uncertainty`) every quantity but ``rmse_measured``
and ``y_measured`` is of the true output: the modelling errors, ``J`` and the bound checks
too.
``bounds.parquet``, one row per design x check of Theorems 4.1 and 4.2:
    ``design``, ``check``, ``observed``, ``limit``, ``holds``, ``margin``, ``C``,
    ``note`` (see :func:`pipeline.analysis.bounds.checks`).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.analysis import bounds as bc
from pipeline.analysis import spans as spans_module
from pipeline.errors import PipelineWarning, RunDirError, TableError
from pipeline.store.atomic import atomic_path
from pipeline.store.log import DesignLog, TrialRecord
from pipeline.store.manifest import Manifest, read_manifest
from pipeline.store.reading import SOURCES_KEY, finished_designs, read_design, sources_digest, tables_current
from pipeline.store.rundir import TABLES, table_path
from stages.artifacts import field_kinds
from stages.laws import DESIGNS
from stages.measure import is_measured
from stages.update import UpdateRule, update_rule


def modelling_error(y: np.ndarray, y_model: np.ndarray | None) -> float | None:
    """Eq. 69: ``||y - y_model|| / ||y||`` (None when there is no model output)."""
    if y_model is None:
        return None
    return float(np.linalg.norm(y - y_model) / np.linalg.norm(y))


def rms(e: np.ndarray) -> float:
    """``sqrt(mean(e^2))`` (eq. 70), and for an error so large that its squares overflow, the same by
    ``max |e| * sqrt(mean((e / max |e|)^2))``: finite for every finite ``e``."""
    with np.errstate(over="ignore"):
        value = float(np.sqrt(np.mean(e**2)))
    if np.isinf(value) and np.all(np.isfinite(e)):
        top = float(np.max(np.abs(e)))
        value = top * float(np.sqrt(np.mean((e / top) ** 2)))
    return value


def true_output(rec: TrialRecord) -> tuple[np.ndarray, np.ndarray]:
    """``(y, e)`` of the trial's true output, ``(N, m)`` each: the realisation's under uncertainty, else the trial's own."""
    t, real = rec.trial, rec.uncertainty
    if real is None:
        return t.y, t.e
    return real.y_true, t.r - real.y_true


def lifted_trials(
    name: str, records: list[TrialRecord], rule: UpdateRule | None = None
) -> list[bc.TrialMatrices] | None:
    """Each trial's lifted ``G_k``, ``L_k``, ``J_k``, ``d_k`` (None when the design has no ``lifted`` hook, or
    when ``rule``, the run's ``update.*``, filters the whole input: its update is not ``u + L e``).
    ``L_k`` is the learning matrix of the update applied (:meth:`UpdateRule.effective_gain`)."""
    spec = DESIGNS.get(name)
    if spec is None or spec.lifted is None:
        return None
    if rule is not None and not rule.lifted_form:
        return None
    return [_trial_matrices(spec, rec, rule) for rec in records]


def _trial_matrices(spec, rec: TrialRecord, rule: UpdateRule | None) -> bc.TrialMatrices:
    G, L = spec.lifted(rec.trial, rec.model, rec.gain)
    t = rec.trial
    known = dict(rec.known)
    if rule is not None:
        L = rule.effective_gain(L, t.trial, t.u.shape[1])
        known = {k: v for k, v in known.items() if k == "norm_G"}  # norm_L is of the design's own L_k
    d = getattr(rec.gain, "d", None)
    J = None if is_measured(t) else t.jacobian  # a measured plant's Jacobian is not known
    y, e = true_output(rec)
    return bc.TrialMatrices(G=G, L=L, J=J, d=d, u=t.u.reshape(-1), y=y.reshape(-1), e=e.reshape(-1), known=known)


def _large_trial_columns(name: str, records: list[TrialRecord], rule: UpdateRule | None):
    """For lifted matrices above :data:`pipeline.analysis.spans.DENSE_MAX`: the per-trial columns and
    ``I - L_k J_k``, ``I - J_k L_k`` of each trial, computed one trial at a time, its ``G_k`` and
    ``J_k`` let go before the next (the memory of the long-trial case: ``G_k``, ``J_k``, ``L_k``,
    ``P_k`` and the two products are 32 MB each at ``N = 2000``); ``(cols, M42, M50, plant)``, the
    values :func:`pipeline.analysis.bounds.per_trial` gives for all of them at once (it computes
    large matrices one by one too)."""
    spec = DESIGNS[name]
    parts, M42, M50, plant, same = [], [], [], True, True
    for rec in records:
        t = _trial_matrices(spec, rec, rule)
        plant = plant and t.J is not None
        if t.J is None:
            parts.append(bc.per_trial_without_plant([t]))
        else:
            m42, m50 = bc.contraction_matrices([t])
            parts.append(bc.per_trial([t], m42, m50))
            same = same and m50 is m42
            M42 += m42
            M50 += m50
        del t
        rec.trial.__dict__.pop("jacobian", None)  # its cached lifted Jacobian (computed again if asked)
    cols = {c: np.concatenate([part[c] for part in parts]) for c in bc.TRIAL_COLUMNS}
    if not plant:
        cols = {c: (np.full(len(records), np.nan) if c in bc.PLANT_COLUMNS else v) for c, v in cols.items()}
    return cols, M42, (M42 if same else M50), plant


def design_tables(
    name: str, log: DesignLog, rule: UpdateRule | None = None, horizon: int | None = None
) -> tuple[list[dict], dict[str, np.ndarray], list[dict]]:
    """The metrics rows, the samples columns and the bound-check rows of one design (``rule``: the run's
    ``update.*``, see :func:`lifted_trials`; the bound checks' spans exact up to ``horizon`` trials,
    all when None)."""
    return outputs(fresh_state(name, log.trials, horizon, log.digests, rule))


def _rows(name: str, records: list[TrialRecord], start: int) -> list[dict]:
    """The metrics rows of trials ``start ..`` (records before ``start - 1`` are not used), without the
    bound-check columns."""
    spec = DESIGNS.get(name)
    predict = spec.predict if spec is not None else None
    rows = []
    for k in range(start, len(records)):
        rec = records[k]
        t = rec.trial
        y_true, e_true = true_output(rec)
        e = e_true.reshape(-1)
        previous = records[k - 1] if k else None
        row: dict[str, Any] = {"design": name, "trial": t.trial, "rmse": rms(e), "rmse_measured": rms(t.e.reshape(-1))}
        if predict is not None:
            prev_trial = previous.trial if previous else None
            row["modelling_error"] = modelling_error(y_true, predict(rec.model, rec.gain, prev_trial, t.u))
            row["modelling_error_ahead"] = (
                modelling_error(y_true, predict(previous.model, previous.gain, prev_trial, t.u)) if previous else None
            )
        else:
            row["modelling_error"] = row["modelling_error_ahead"] = None
        P = getattr(rec.gain, "P", None)
        row["J"] = float(e @ P @ e) if P is not None else None
        rows.append(row)
    return rows


def _model_fields(rows: list[dict], records: list[TrialRecord]) -> None:
    for row, rec in zip(rows, records, strict=True):
        for art in (rec.model, rec.gain):
            for field, kind in field_kinds(type(art)).items():
                if field != "trial" and kind is not np.ndarray:
                    row[field] = getattr(art, field)


def _signals(records: list[TrialRecord]) -> dict[str, np.ndarray]:
    """``r``, ``y`` and ``e`` (of the true output), ``y_measured`` (what the design saw) and ``u`` of
    every trial, stacked."""
    true = [true_output(rec) for rec in records]
    return {
        "r": np.stack([rec.trial.r for rec in records]),
        "y": np.stack([y for y, _ in true]),
        "e": np.stack([e for _, e in true]),
        "y_measured": np.stack([rec.trial.y for rec in records]),
        "u": np.stack([rec.trial.u for rec in records]),
    }


def _no_bound_columns(name: str, rows: list[dict]) -> None:
    """A design with a ``lifted`` hook whose update is not ``u + L e`` (a Q-filter on the whole input,
    :func:`lifted_trials`): its bound-check columns null, not absent."""
    spec = DESIGNS.get(name)
    if spec is not None and spec.lifted is not None:
        for row in rows:
            row.update(dict.fromkeys(bc.TRIAL_COLUMNS))


def fresh_state(
    name: str,
    records: list[TrialRecord],
    horizon: int | None,
    digests: list[str] | None = None,
    rule: UpdateRule | None = None,
    context: str = "",
):
    """The analysis of design ``name`` from all its (decoded) trials (``rule``: the run's ``update.*``;
    ``context``: what else the cache is keyed by): a :class:`pipeline.analysis.cache.DesignState`."""
    from pipeline.analysis.cache import DesignState

    K = len(records)
    H = K if horizon is None else horizon
    rows = _rows(name, records, 0)
    spans, same, plant = None, False, True
    if lifted_trials(name, [], rule) is None:  # no lifted hook, or an update not of the form u + L e
        _no_bound_columns(name, rows)
    elif records:
        if _size(records) > spans_module.DENSE_MAX:
            cols, M42, M50, plant = _large_trial_columns(name, records, rule)
        else:
            lifted = lifted_trials(name, records, rule)
            assert lifted is not None  # the design has the hook and the update its form (checked above)
            plant = all(t.J is not None for t in lifted)
            if plant:
                M42, M50 = bc.contraction_matrices(lifted)
                cols = bc.per_trial(lifted, M42, M50)
            else:
                cols = bc.per_trial_without_plant(lifted)
        spans = {}
        if plant:
            same = M50 is M42
            spans = bc.products([], M42, M50, H, cols)
            cols["product_42"], cols["product_50"] = spans["42"].first, spans["50"].first
            if same:
                spans = {"42": spans["42"]}
        _trial_columns(rows, cols)
    else:
        spans = {}
    _model_fields(rows, records)
    return DesignState(
        design=name,
        horizon=H,
        digests=list(digests) if digests is not None else [""] * K,
        rows=rows,
        signals=_signals(records) if records else {},
        x0=records[0].trial.x[0] if records else None,
        spans=spans,
        same=same,
        plant=plant,
        context=context,
    )


def _trial_columns(rows: list[dict], cols: dict[str, np.ndarray]) -> None:
    for k, row in enumerate(rows):
        row.update({c: None if np.isnan(cols[c][k]) else float(cols[c][k]) for c in bc.TRIAL_COLUMNS})


def extended_state(state, name: str, records: list, digests: list[str], rule: UpdateRule | None = None):
    """``state`` (the analysis of the first ``K`` trials) extended by the trials ``K ..`` of
    ``records`` (decoded from ``max(0, K - H + 1)`` on, the trials before may be
    :data:`pipeline.store.log.NOT_DECODED`): bit for bit :func:`fresh_state` of all of them
    (``tests/analysis/test_analysis_cache.py``), or None where it cannot be extended (the new trials have
    the plant's Jacobian and the old ones not, or the other way round; no running product kept)."""
    from pipeline.analysis.cache import DesignState
    from pipeline.analysis.spans import extend_spans

    K, K2, H = state.trials, len(records), state.horizon
    start = max(0, min(K - 1, K - H + 1))  # the earliest trial needed: spans, and the one before a new trial
    if K == 0 or K2 <= K or any(rec is None for rec in records[start:]):
        return None
    if state.spans and any(s.running is None for s in state.spans.values()):
        return None  # large matrices keep no running product (their chains formed one at a time): afresh
    rows = _rows(name, records, K)
    lifted = lifted_trials(name, records[start:], rule)
    spans = state.spans
    if lifted is not None:
        plant = all(t.J is not None for t in lifted)
        if plant != state.plant or state.spans is None:
            return None
        new = lifted[K - start :]
        if plant:
            M42, M50 = bc.contraction_matrices(lifted)
            if (M50 is M42) != state.same:
                return None
            cols = bc.per_trial(new, M42[K - start :], M50[K - start :])
            try:
                spans = {"42": extend_spans(state.spans["42"], M42, start, H)}
                if not state.same:
                    spans["50"] = extend_spans(state.spans["50"], M50, start, H)
            except ValueError:
                return None
            both = spans["42"], spans.get("50", spans["42"])
            cols["product_42"], cols["product_50"] = both[0].first[K:], both[1].first[K:]
        else:
            cols = bc.per_trial_without_plant(new)
        _trial_columns(rows, cols)
    elif state.spans is not None:
        return None
    else:
        _no_bound_columns(name, rows)
    _model_fields(rows, records[K:])
    added = _signals(records[K:])
    if set(added) != set(state.signals):
        return None
    signals = {k: np.concatenate([state.signals[k], v]) for k, v in added.items()}
    return DesignState(
        design=name,
        horizon=H,
        digests=list(digests),
        rows=state.rows + rows,
        signals=signals,
        x0=state.x0,
        spans=spans,
        same=state.same,
        plant=state.plant,
        context=state.context,
    )


def outputs(state) -> tuple[list[dict], dict[str, np.ndarray], list[dict]]:
    """The metrics rows, the samples columns and the bound-check rows of a design's analysis."""
    rows = [dict(row) for row in state.rows]
    K = len(rows)
    check_rows: list[dict] = []
    if state.spans is not None and K:
        cols = {
            c: np.array([np.nan if row[c] is None else row[c] for row in rows], dtype=float) for c in bc.TRIAL_COLUMNS
        }
        r, x0, u0 = state.signals["r"][0], state.x0, state.signals["u"][0].reshape(-1)
        if state.plant:
            spans = dict(state.spans)
            spans.setdefault("50", spans["42"])
            check_rows = bc.checks(state.design, K, u0, cols, spans, r, x0)
        else:
            check_rows = bc.checks_without_plant(state.design, K, u0, cols, r, x0)
    return rows, samples_columns(state.design, state.signals, [row["trial"] for row in rows]), check_rows


def samples_columns(name: str, signals: dict[str, np.ndarray], trials) -> dict[str, np.ndarray]:
    """Columns of ``samples.parquet`` for one design (see the module docstring) from its stacked signals."""
    if not signals or not len(signals["y"]):
        return {}
    K, N, m = signals["y"].shape
    l = signals["u"].shape[2]  # noqa: E741
    c = max(m, l)

    def padded(values: np.ndarray, width: int) -> np.ndarray:  # (K, N, width) -> (K, N, c), NaN padding
        out = np.full((K, N, c), np.nan)
        out[:, :, :width] = values
        return out

    trial = np.asarray(trials)
    return {
        "design": np.full(K * N * c, name, dtype=object),
        "trial": np.repeat(trial, N * c),
        "t": np.tile(np.repeat(np.arange(1, N + 1), c), K),
        "channel": np.tile(np.arange(c), K * N),
        "r": padded(signals["r"], m).reshape(-1),
        "y": padded(signals["y"], m).reshape(-1),
        "e": padded(signals["e"], m).reshape(-1),
        "y_measured": padded(signals["y_measured"], m).reshape(-1),
        "u": padded(signals["u"], l).reshape(-1),
        "valid_y": np.tile(np.arange(c) < m, K * N),
        "valid_u": np.tile(np.arange(c) < l, K * N),
    }


@dataclass
class Tables:
    """The three analysis tables (polars DataFrames)."""

    metrics: Any
    samples: Any
    bounds: Any


METRICS_SCHEMA = {
    "design": "String",
    "trial": "Int64",
    "rmse": "Float64",
    "rmse_measured": "Float64",
    "modelling_error": "Float64",
    "modelling_error_ahead": "Float64",
    "J": "Float64",
}
BOUNDS_SCHEMA = {
    "design": "String",
    "check": "String",
    "observed": "Float64",
    "limit": "Float64",
    "holds": "Boolean",
    "margin": "Float64",
    "C": "Float64",
    "note": "String",
}
SAMPLES_SCHEMA = {
    "design": "String",
    "trial": "Int64",
    "t": "Int64",
    "channel": "Int64",
    "r": "Float64",
    "y": "Float64",
    "e": "Float64",
    "y_measured": "Float64",
    "u": "Float64",
}


def _schema(spec: dict[str, str]):
    import polars as pl

    return {k: getattr(pl, v) for k, v in spec.items()}


def design_job(run_dir: Path, name: str):
    """:func:`design_tables` of design ``name`` of the run at ``run_dir`` (a finished design: its
    log is complete and the manifest says so), as :func:`analyse` computes it."""
    return _design_job(run_dir, name, read_manifest(run_dir))


def horizon_of(manifest: Manifest) -> int:
    """The run's ``analysis.horizon`` (its default for a manifest written before the key existed)."""
    return manifest.config().analysis.horizon


def cache_context(manifest: Manifest) -> str:
    """The run's parameters besides the horizon that the analysis of a log depends on (``update.*``:
    the learning matrix of the bound checks), as the JSON the analysis cache is keyed by."""
    import json

    return json.dumps({"update": manifest.config().update.model_dump(mode="json")}, sort_keys=True)


def _design_job(run_dir: Path, name: str, manifest: Manifest):
    """One design's tables, through its analysis cache (:mod:`pipeline.analysis.cache`), the cache
    written when it changed (see :func:`_design_state`)."""
    from pipeline.analysis import cache

    state, changed = _design_state(run_dir, name, manifest)
    if changed:
        cache.save(run_dir, state)
    return outputs(state)


def _analysed(run_dir: Path, name: str, manifest: Manifest):
    """One design's tables and, when its cache changed, the state to write once every design is
    analysed (:func:`analyse`: a run with one damaged log gets no file written, not even another
    design's cache)."""
    state, changed = _design_state(run_dir, name, manifest)
    return outputs(state), state if changed else None


def _design_state(run_dir: Path, name: str, manifest: Manifest, use_cache: bool = True):
    """``(state, changed)``: one design's analysis (a :class:`pipeline.analysis.cache.DesignState`)
    from its cache where the log's trials are those it was made from (nothing computed when the log
    has no other trial, ``changed`` false), extended by the new trials, or (no cache, or a trial
    differs) computed afresh."""
    from pipeline.analysis import cache
    from pipeline.analysis.restore import restore_gains
    from pipeline.resources import blas_limits

    horizon = horizon_of(manifest)
    config = manifest.config()
    rule = update_rule(config.update, config.N)
    context = cache_context(manifest)
    state = cache.load(run_dir, name, horizon, context) if use_cache else None
    K = state.trials if state is not None else 0
    start = max(0, min(K - 1, K - horizon + 1))  # what extending the cached analysis needs decoded
    log = read_design(run_dir, name, manifest, decode_from=start if state is not None else 0)
    result = None
    if state is not None and len(log.digests) >= K and log.digests[:K] == state.digests:
        if len(log.digests) == K:
            return state, False
        restore_gains(manifest, {name: log})
        with blas_limits(_size(log.trials)):
            result = extended_state(state, name, log.trials, log.digests, rule)
    if result is None:
        if log.decoded_from:
            log = read_design(run_dir, name, manifest)
        restore_gains(manifest, {name: log})
        with blas_limits(_size(log.trials)):
            result = fresh_state(name, log.trials, horizon, log.digests, rule, context)
    return result, True


def _size(records: Sequence[TrialRecord | None]) -> int:
    """The lifted size ``N * max(l, m)`` of the trials (0 with none decoded)."""
    from pipeline.resources import trial_lifted_size

    first = next((rec.trial for rec in records if rec is not None), None)
    return 0 if first is None else trial_lifted_size(first)


def assemble(results) -> Tables:
    """The three polars tables from each design's ``(rows, samples, checks)``."""
    import polars as pl

    metric_frames, sample_frames, check_rows = [], [], []
    for rows, samples, checks in results:
        if rows:
            frame = pl.DataFrame(rows, infer_schema_length=None)
            metric_frames.append(frame.with_columns([pl.col(c).cast(t) for c, t in _schema(METRICS_SCHEMA).items()]))
        if samples:
            frame = pl.DataFrame({k: v for k, v in samples.items() if not k.startswith("valid_")})
            frame = frame.with_columns(
                [
                    pl.when(pl.Series(samples["valid_y"])).then(pl.col(c)).otherwise(None).alias(c)
                    for c in ("r", "y", "e", "y_measured")
                ]
                + [pl.when(pl.Series(samples["valid_u"])).then(pl.col("u")).otherwise(None).alias("u")]
            )
            sample_frames.append(frame.cast(_schema(SAMPLES_SCHEMA)))
        check_rows += checks
    metrics = (
        pl.concat(metric_frames, how="diagonal_relaxed")
        if metric_frames
        else pl.DataFrame(schema=_schema(METRICS_SCHEMA))
    )
    samples = pl.concat(sample_frames) if sample_frames else pl.DataFrame(schema=_schema(SAMPLES_SCHEMA))
    bounds = pl.DataFrame(check_rows, schema=_schema(BOUNDS_SCHEMA))
    return Tables(metrics=metrics, samples=samples, bounds=bounds)


def derived_problems(run_dir: Path, tables: Sequence[str] = TABLES) -> list[str]:
    """Where the derived numbers of the run at ``run_dir`` are not those of a fresh analysis of its
    logs (the analysis cache not read): each table file on disk (``metrics``, ``samples``,
    ``bounds``), and each design's analysis cache as far as it goes, compared cell for cell with the
    recomputation; one line per file, naming the first column that differs.  Files that are missing
    or unreadable are not judged here (``check`` reports them otherwise)."""
    import polars as pl

    from pipeline.analysis import cache
    from pipeline.store.rundir import cache_path

    manifest = read_manifest(run_dir)
    names = finished_designs(run_dir, manifest)
    horizon, context = horizon_of(manifest), cache_context(manifest)
    fresh_states = {name: _design_state(run_dir, name, manifest, use_cache=False)[0] for name in names}
    fresh = assemble([outputs(state) for state in fresh_states.values()])
    problems = []
    for name in tables:
        path = table_path(run_dir, name)
        try:
            disk = read_table(path)
        except TableError:
            continue
        column = _first_difference(disk, getattr(fresh, name))
        if column is not None:
            problems.append(
                f"{path}: not the numbers of a fresh analysis of the logs ({column}); `analyse` rebuilds it"
            )
    for name, state in fresh_states.items():
        cached = cache.load(run_dir, name, horizon, context)
        if cached is None or not cached.rows:
            continue
        K = len(cached.rows)
        if K == len(state.rows):  # everything it holds: rows, signals, span norms
            got, want = assemble([outputs(cached)]), assemble([outputs(state)])
            column = next((c for t in TABLES if (c := _first_difference(getattr(got, t), getattr(want, t)))), None)
        else:  # a log that grew since: the rows of the trials it holds
            column = _first_difference(pl.DataFrame(cached.rows), pl.DataFrame(state.rows[:K]))
        if column is not None:
            problems.append(
                f"{cache_path(run_dir, name)}: its rows are not those of a fresh analysis of the log ({column}): "
                "altered or damaged; delete it (a cache never changes a result)"
            )
    return problems


def _first_difference(a, b) -> str | None:
    """``column X`` (and the first row that differs) where two frames differ, ``the shape`` for
    other rows or columns, None when they are equal cell for cell."""
    if a.equals(b):
        return None
    if a.columns != b.columns or a.height != b.height:
        return f"its shape: {a.height} rows of {len(a.columns)} columns, a fresh analysis gives {b.height} of {len(b.columns)}"
    for column in a.columns:
        if not a[column].equals(b[column]):
            rows = [
                i
                for i, (x, y) in enumerate(zip(a[column].to_list(), b[column].to_list(), strict=True))
                if x != y and not (x != x and y != y)
            ]
            return f"column {column!r}" + (f", row {rows[0]}" if rows else "")
    return "its types"


def analyse(run_dir: Path, workers: int | None = None) -> Tables:
    """Build the tables of the run at ``run_dir`` from its logs (one worker process per design, see
    :mod:`pipeline.resources`; ``workers=1``: all in this process), through each design's analysis
    cache (written too)."""
    from pipeline.analysis import cache
    from pipeline.analysis.cache import code_version
    from pipeline.resources import BLAS_THREADS_FROM, map_ordered

    manifest = read_manifest(run_dir)
    names = finished_designs(run_dir, manifest)
    # long trials: one design at a time, each on every core (as its run), not a worker per design
    large = manifest.config().N >= BLAS_THREADS_FROM
    code_version()  # once, inherited by the workers
    jobs = [(run_dir, name, manifest) for name in names]
    results = list(map_ordered(_analysed, jobs, 1 if large else workers, meanwhile=_import_polars_beside))
    for _, state in results:  # every design analysed: now its cache
        if state is not None:
            cache.save(run_dir, state)
    return assemble([tables for tables, _ in results])


def _import_polars_beside() -> None:
    """Import polars (for :func:`assemble`) in a thread of this process while the workers analyse."""
    import importlib
    import sys
    import threading

    if "polars" not in sys.modules:
        threading.Thread(target=importlib.import_module, args=("polars",), name="import polars", daemon=True).start()


def metrics(run_dir: Path):
    """The per-trial table (``metrics.parquet``'s content) of the run at ``run_dir``."""
    return analyse(run_dir).metrics


def table_sources(path: Path) -> str | None:
    """The sources stamp (:data:`pipeline.store.reading.SOURCES_KEY`) a table file records, or None
    (read from its parquet metadata: polars' errors for a file that is not parquet propagate)."""
    import polars as pl

    return pl.read_parquet_metadata(path).get(SOURCES_KEY)


def write_tables(run_dir: Path, tables: Tables) -> list[Path]:
    """Write the tables as parquet, each through a temporary file and a rename, each stamped with the
    identity of the logs they come from (:func:`pipeline.store.reading.sources_digest`)."""
    paths = []
    stamp = {SOURCES_KEY: sources_digest(run_dir)}
    for name in TABLES:
        path = table_path(run_dir, name)
        try:
            with atomic_path(path) as tmp:
                getattr(tables, name).write_parquet(tmp, metadata=stamp)
        except OSError as exc:
            raise RunDirError(f"{path}: cannot write the {name} table ({exc.strerror or exc})") from None
        paths.append(path)
    return paths


def load_tables(run_dir: Path) -> Tables:
    """The tables from the run's parquet files; built from the logs (and written) when any is
    missing or older than a log or the manifest, and also, with a warning on standard error that
    names the file and why, when any is not a regular file (a FIFO, a link to a device), cannot be
    read as parquet, or is not what :func:`analyse` writes (:func:`table_problem`: a column
    missing or of another type, rows of other designs or trials than the logs').  Every derived
    table can be rebuilt from the logs, so a wrong one is replaced, never used.  A directory in
    a table's place is not replaced: :class:`RunDirError` names it."""

    from pipeline.store.regular_files import regular_kind

    paths = {name: table_path(run_dir, name) for name in TABLES}
    for name, path in paths.items():
        if regular_kind(path) == "a directory":
            raise RunDirError(
                f"{path}: a directory where the {name} table belongs; remove it and run "
                f"`python -m pipeline analyse {run_dir}`"
            )
    why = [f"{p}: {k}, not a regular file" for p in paths.values() if (k := regular_kind(p)) not in (None, "missing")]
    if not why and tables_current(run_dir):
        manifest = read_manifest(run_dir)
        logs = sources_digest(run_dir, manifest)
        frames = {}
        for name, path in paths.items():
            try:
                frames[name] = read_table(path)
            except TableError as exc:
                why.append(str(exc))
                continue
            problem = table_problem(name, frames[name], manifest)
            if problem is None and table_sources(path) != logs:  # copied from another run, or stripped of its stamp
                problem = f"not made from the logs in {run_dir} (its {SOURCES_KEY} differs)"
            if problem:
                why.append(f"{path}: {problem}")
        if not why:
            return Tables(**frames)
    if why:
        warnings.warn(
            f"{why[0]}{f' (and {len(why) - 1} more)' if len(why) > 1 else ''}; rebuilding the tables from the logs",
            PipelineWarning,
            stacklevel=2,
        )
    tables = analyse(run_dir)
    write_tables(run_dir, tables)
    return tables


def read_table(path: Path):
    """The parquet table at ``path`` as a polars DataFrame; :class:`TableError` naming the file when
    it is not a regular file (refused without being opened) or cannot be read as parquet."""
    import io

    import polars as pl

    from pipeline.store.regular_files import NotRegularFile, read_regular

    try:
        data = read_regular(path)
    except NotRegularFile as exc:
        raise TableError(f"{path}: {exc.kind}, not a regular file") from None
    except OSError as exc:
        raise TableError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    try:
        return pl.read_parquet(io.BytesIO(data))
    except (OSError, pl.exceptions.PolarsError, pl.exceptions.PanicException) as exc:
        text = str(exc).strip().splitlines()
        raise TableError(f"{path}: not a readable parquet table ({text[0] if text else type(exc).__name__})") from None


#: the per-trial bound-check columns: present in ``metrics`` when a design with a ``lifted`` hook has trials
_TRIAL_DTYPES = ("Float64", "Null")


def table_problem(name: str, frame, manifest: Manifest | None = None) -> str | None:
    """What is wrong with the table ``name`` (``metrics``, ``samples``, ``bounds``) as :func:`analyse`
    writes it, or None: a column of :data:`METRICS_SCHEMA` / :data:`SAMPLES_SCHEMA` /
    :data:`BOUNDS_SCHEMA` missing or of another type (and in ``metrics`` the bound-check columns
    :data:`pipeline.analysis.bounds.TRIAL_COLUMNS` when a design with a ``lifted`` hook has trials);
    with the ``manifest``, a design it does not list, or, per design, other trials than its
    ``trials_completed`` (``0 .. n-1``) in ``metrics`` and ``samples``."""
    import polars as pl

    spec = {"metrics": METRICS_SCHEMA, "samples": SAMPLES_SCHEMA, "bounds": BOUNDS_SCHEMA}[name]
    schema = frame.schema
    for column, dtype in spec.items():
        if column not in schema:
            return f"no column {column!r} (not a {name} table of this package)"
        if str(schema[column]) != dtype:
            return f"column {column!r} is {schema[column]}, expected {dtype}"
    if manifest is None:
        return None
    trials = {d: e.trials_completed for d, e in manifest.designs.items()}
    if name == "metrics" and any(
        n and DESIGNS.get(d) is not None and DESIGNS[d].lifted is not None for d, n in trials.items()
    ):
        for column in bc.TRIAL_COLUMNS:
            if column not in schema:
                return f"no column {column!r} (a design with a lifted model has trials)"
            if str(schema[column]) not in _TRIAL_DTYPES:
                return f"column {column!r} is {schema[column]}, expected Float64"
    found = frame.get_column("design").unique().to_list()
    other = sorted(str(d) for d in found if d not in trials)
    if other:
        return f"rows of design {other[0]!r}, which the run does not have"
    if name == "bounds":
        return None
    for design, n in trials.items():
        got = frame.filter(pl.col("design") == design).get_column("trial").unique().sort().to_list()
        if got != list(range(n)):
            shown = f"{len(got)} trials ({got[0]} to {got[-1]})" if got else "no rows"
            return f"design {design!r} has {shown}, its log {n} complete trials" + (f" (0 to {n - 1})" if n else "")
        if name == "metrics" and frame.filter(pl.col("design") == design).height != n:
            return f"design {design!r} has {frame.filter(pl.col('design') == design).height} rows for {n} trials"
    return None
