"""Analysis from the log alone: tables, modelling error, J and bound checks against independent oracles."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

import pipeline.execution.trials
import stages.simulate
from pipeline.analysis import bounds as bc
from pipeline.analysis import spans as sp
from pipeline.analysis.tables import analyse, load_tables, write_tables
from pipeline.cli import main
from pipeline.execution.trials import run
from pipeline.store.log import read_log
from pipeline.store.rundir import table_path
from stages.design import rollout
from stages.simulate.plants import LinearPlant
from tests.helpers import rewrite_gain, small_config


@pytest.mark.slow
def test_analysis_figures_and_view_need_no_simulator(tmp_path, monkeypatch):
    """Metrics computed from the log equal those of the live trials, with the simulator gone."""
    live: dict[tuple[int, int], float] = {}
    simulate = pipeline.execution.trials.simulate
    calls = {"design": 0}

    def recording(plant, u, x0, r, k, bound):
        trial = simulate(plant, u, x0, r, k, bound)
        live[(calls["design"], k)] = float(np.sqrt(np.mean(trial.e**2)))
        calls["design"] += k == 3  # four trials per design
        return trial

    monkeypatch.setattr(pipeline.execution.trials, "simulate", recording)
    out = tmp_path / "run"
    config, source = small_config(out)
    run(config, source, show_progress=False)

    def unavailable(*args, **kwargs):
        raise AssertionError("the simulator was called during analysis")

    monkeypatch.setattr(pipeline.execution.trials, "simulate", unavailable)
    monkeypatch.setattr(stages.simulate, "simulate", unavailable)
    monkeypatch.setattr(stages.simulate.CaseStudyPlant, "step", unavailable)
    for argv in (["analyse", str(out)], ["figures", str(out)], ["view", str(out)]):
        assert main(argv) == 0
    metrics = pl.read_parquet(out / "metrics.parquet")
    designs = list(config.designs)
    for (d, k), value in live.items():
        row = metrics.filter((pl.col("design") == designs[d]) & (pl.col("trial") == k))
        assert row["rmse"].item() == value  # same numbers, bit for bit
    assert len(metrics) == len(live) == 16
    assert (out / "run.rrd").stat().st_size > 0
    assert {p.name for p in (out / "figures").iterdir()} >= {"fig2_output.png", "fig6_rmse.png", "fig7_bounds.png"}


def test_modelling_error_and_J_from_raw_artifacts(small_run):
    """Eq. 69 and eq. 34 recomputed by a few independent lines of numpy."""
    metrics = analyse(small_run).metrics

    def column(design, name):
        return metrics.filter(pl.col("design") == design).sort("trial")[name].to_list()

    poilc = read_log(small_run / "poilc.mcap").trials
    for k, rec in enumerate(poilc):
        y, u, e = rec.trial.y, rec.trial.u, rec.trial.e.reshape(-1)
        m = rec.model  # in-sample: the model after trial k, rolled out step by step
        ym = rollout(m.A, m.B, m.C, m.z0, u)
        assert column("poilc", "modelling_error")[k] == pytest.approx(
            np.linalg.norm(y - ym) / np.linalg.norm(y), rel=1e-9
        )
        assert column("poilc", "J")[k] == pytest.approx(float(e @ rec.gain.P @ e), rel=1e-12)
        if k:
            p = poilc[k - 1].model  # one trial ahead: the model the gain of u_k came from
            ym = rollout(p.A, p.B, p.C, p.z0, u)
            assert column("poilc", "modelling_error_ahead")[k] == pytest.approx(
                np.linalg.norm(y - ym) / np.linalg.norm(y), rel=1e-9
            )
        else:
            assert column("poilc", "modelling_error_ahead")[k] is None

    dd = read_log(small_run / "ddpilc.mcap").trials
    assert column("ddpilc", "modelling_error")[0] is None
    for k in range(1, len(dd)):
        prev, cur = dd[k - 1].trial, dd[k].trial
        for name, G in (("modelling_error", dd[k].model.G), ("modelling_error_ahead", dd[k - 1].model.G)):
            ym = [prev.y[t, 0] + G[t] * (cur.u[t, 0] - prev.u[t, 0]) for t in range(len(G))]
            expected = np.linalg.norm(cur.y[:, 0] - ym) / np.linalg.norm(cur.y[:, 0])
            assert column("ddpilc", name)[k] == pytest.approx(expected, rel=1e-12)
    oilc = read_log(small_run / "ddoilc.mcap").trials
    for k in range(1, len(oilc)):
        prev, cur = oilc[k - 1].trial, oilc[k].trial
        ym = prev.y[:, 0] + oilc[k].model.Phi @ (cur.u[:, 0] - prev.u[:, 0])
        assert column("ddoilc", "modelling_error")[k] == pytest.approx(
            np.linalg.norm(cur.y[:, 0] - ym) / np.linalg.norm(cur.y[:, 0]), rel=1e-12
        )
    assert set(column("ptype", "modelling_error")) == {None} and set(column("ptype", "J")) == {None}


def test_samples_table_is_the_logged_signals(small_run):
    samples = analyse(small_run).samples
    rec = read_log(small_run / "ddpilc.mcap").trials[2]
    sub = samples.filter((pl.col("design") == "ddpilc") & (pl.col("trial") == 2)).sort("t")
    assert sub["t"].to_list() == list(range(1, rec.trial.y.shape[0] + 1))
    for name in ("y", "r", "e", "u"):
        np.testing.assert_array_equal(sub[name].to_numpy(), getattr(rec.trial, name)[:, 0])


def first_order() -> LinearPlant:
    """``x(t+1) = 0.8 x + u``, ``y = x``: relative degree one, a well-conditioned lifted ``G``."""
    return LinearPlant([[0.8]], [[1.0]], [[1.0]])


def linear_poilc_run(tmp_path, *extra):
    out = tmp_path / "linear"
    config, source = small_config(
        out,
        "designs=[poilc, ptype]",
        "plant.name=tests.analysis.test_analysis:first_order",
        "N=10",
        "trials=5",
        "poilc.lifting.basis=state",
        "poilc.Q=1.0",
        "poilc.R=0.5",
        "poilc.gamma=0.9",
        "ptype.alpha=0.3",
        *extra,
    )
    run(config, source, show_progress=False)
    return out


def test_bound_checks_on_a_linear_plant_give_the_known_contraction_factor(tmp_path):
    """With an exact model, ||I - G L|| = max_i r / (r + s_i^2 p_i) over the singular values s_i of G,
    p_i the root of the scalar discounted Riccati equation (scipy's DARE, independent of our solvers)."""
    out = linear_poilc_run(tmp_path)
    tables = analyse(out)
    poilc = tables.metrics.filter(pl.col("design") == "poilc").sort("trial")
    J = read_log(out / "poilc.mcap").trials[0].trial.jacobian
    q, r, gamma = 1.0, 0.5, 0.9
    factors = []
    for s in np.linalg.svd(J, compute_uv=False):
        p = scipy.linalg.solve_discrete_are(
            np.array([[np.sqrt(gamma)]]), np.array([[s]]), np.array([[q]]), np.array([[r]])
        )[0, 0]
        factors.append(r / (r + s * s * p))
    known = max(factors)
    np.testing.assert_allclose(poilc["contraction_model"].to_numpy(), known, rtol=1e-8)
    np.testing.assert_allclose(poilc["contraction_plant"].to_numpy(), known, rtol=1e-8)
    np.testing.assert_allclose(poilc["contraction_plant_input"].to_numpy(), known, rtol=1e-8)
    np.testing.assert_allclose(poilc["contraction_model_rho"].to_numpy(), known, rtol=1e-8)  # I - G L is symmetric here
    assert poilc["model_error_jacobian"].max() < 1e-8 * np.linalg.norm(J, 2)
    # the running product of a constant contraction: ||(I - L J)^(k+1)|| = known^(k+1)
    np.testing.assert_allclose(poilc["product_42"].to_numpy(), known ** np.arange(1, 6), rtol=1e-7)
    checks = {row["check"].split(":")[0]: row for row in tables.bounds.filter(pl.col("design") == "poilc").to_dicts()}
    assert checks["Remark 1"]["holds"] and checks["Remark 1"]["observed"] == pytest.approx(known, rel=1e-8)
    fitted = next(r for c, r in checks.items() if c.startswith("(42) fitted"))
    assert fitted["observed"] == pytest.approx(known, rel=1e-6) and fitted["holds"]
    assert fitted["C"] == pytest.approx(known, rel=1e-6)  # s(h) = known^(h+1) = C lambda^h


def test_ptype_contraction_on_a_linear_plant(tmp_path):
    """P-type: L = alpha I, so I - J L has spectral radius |1 - alpha C B| (lower triangular)."""
    out = linear_poilc_run(tmp_path)
    ptype = analyse(out).metrics.filter(pl.col("design") == "ptype").sort("trial")
    rec = read_log(out / "ptype.mcap").trials[0]
    J = rec.trial.jacobian
    np.testing.assert_allclose(
        ptype["contraction_plant"].to_numpy(), np.linalg.norm(np.eye(J.shape[0]) - 0.3 * J, 2), rtol=1e-12
    )
    assert ptype["contraction_model"].is_null().all() and ptype["model_error_jacobian"].is_null().all()
    assert J[0, 0] == 1.0  # C B
    M = np.eye(J.shape[0]) - 0.3 * J
    assert np.max(np.abs(np.linalg.eigvals(M))) == pytest.approx(0.7, rel=1e-10)
    checks = {
        row["check"].split(":")[0]: row for row in analyse(out).bounds.filter(pl.col("design") == "ptype").to_dicts()
    }
    assert checks["Remark 2"]["observed"] == pytest.approx(np.linalg.norm(M, 2), rel=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_span_norms_are_exact(seed):
    """The pruned search finds the same worst products as forming every product's norm."""
    rng = np.random.default_rng(seed)
    K, n = 9, 6
    base = rng.standard_normal((n, n)) * 0.3
    M = [base + 0.2 * rng.standard_normal((n, n)) for _ in range(K)]
    spans = sp.span_norms(M)
    for h in range(K):
        norms = []
        for j in range(K - h):
            P = np.eye(n)
            for i in range(j, j + h + 1):
                P = M[i] @ P
            norms.append(np.linalg.norm(P, 2))
        assert spans.worst[h] == pytest.approx(max(norms), rel=1e-12)
        assert norms[spans.argmax[h]] == pytest.approx(max(norms), rel=1e-12)
        assert spans.first[h] == pytest.approx(norms[0], rel=1e-12)


def test_fit_envelope_bounds_every_span():
    worst = np.array([2.0, 1.5, 0.9, 0.7, 0.4, 0.31])
    env = bc.fit_envelope(worst)
    assert env.lam < 1
    assert np.all(worst <= env.C * env.lam ** np.arange(len(worst)) * (1 + 1e-12))
    assert np.any(np.isclose(worst, env.C * env.lam ** np.arange(len(worst))))  # tight
    growing = bc.fit_envelope(np.array([1.0, 1.2, 1.5, 1.9]))
    assert growing.lam > 1


def test_tables_are_written_and_reloaded(small_run):
    tables = analyse(small_run)
    write_tables(small_run, tables)
    again = load_tables(small_run)
    for name in ("metrics", "samples", "bounds"):
        assert getattr(again, name).equals(getattr(tables, name)), name
        assert table_path(small_run, name).is_file()
    assert not list(small_run.glob(".*.tmp"))


def test_compact_gain_storage_gives_the_same_tables_and_replays(tmp_path):
    """poilc.gain_storage=digest logs P and L as digests; analysis and replay recompute them bit for bit."""
    full, compact = tmp_path / "full", tmp_path / "compact"
    for out, storage in ((full, "full"), (compact, "digest")):
        config, source = small_config(out, "designs=[poilc]", f"poilc.gain_storage={storage}")
        run(config, source, show_progress=False)
    logged = read_log(compact / "poilc.mcap").trials
    assert all(r.gain.compact and r.gain.P.size == 0 and r.gain.L.size == 0 for r in logged)
    assert (compact / "poilc.mcap").stat().st_size < 0.8 * (full / "poilc.mcap").stat().st_size
    a = analyse(full).metrics.drop("compact")
    b = analyse(compact).metrics.drop("compact")
    assert a.equals(b)
    assert main(["replay", str(compact)]) == 0


def test_a_compact_gain_whose_digest_does_not_match_is_refused(tmp_path, capsys):
    out = tmp_path / "compact"
    config, source = small_config(out, "designs=[poilc]", "poilc.gain_storage=digest")
    run(config, source, show_progress=False)
    rewrite_gain(out / "poilc.mcap", "poilc", 1, L_sha256="0" * 64)
    assert main(["analyse", str(out)]) == 2
    err = capsys.readouterr().err
    assert "trial 1" in err and "digests differ" in err


def test_fig7_draws_the_fitted_envelopes_of_the_real_bounds_table(small_run):
    from pipeline.outputs.figures import make_figures

    tables = analyse(small_run)
    fig = make_figures(tables.metrics, tables.samples, tables.bounds)["fig7_bounds.png"]
    labels = [line.get_label() for ax in fig.axes for line in ax.get_lines()]
    assert sum("fit C λ^k" in label for label in labels) == 2 * 4  # (42) and (50) for each of the four designs


def test_large_matrix_path_agrees_with_the_small_one(monkeypatch):
    """Above bounds.DENSE_MAX the products are formed chain by chain: the same norms."""
    rng = np.random.default_rng(7)
    M = [np.eye(8) * 0.9 + 0.1 * rng.standard_normal((8, 8)) for _ in range(6)]
    small = sp.span_norms(M)
    monkeypatch.setattr(sp, "DENSE_MAX", 4)
    large = sp.span_norms(M)
    np.testing.assert_allclose(large.worst, small.worst, rtol=1e-12)
    np.testing.assert_allclose(large.first, small.first, rtol=1e-12)
    A = M[0]
    assert sp.spectral_radius(A) == pytest.approx(np.max(np.abs(np.linalg.eigvals(A))), rel=1e-9)


def _brute_span_norms(M):
    """Every product's spectral norm, formed as span_norms forms them: (worst, argmax, first) per span."""
    M = np.asarray(M)
    K = len(M)
    P = M.copy()
    worst, argmax, first = np.empty(K), np.empty(K, dtype=int), np.empty(K)
    for h in range(K):
        if h:
            P = np.matmul(M[h:], P[: K - h])
        values = np.linalg.svd(P, compute_uv=False)[:, 0]
        worst[h], argmax[h], first[h] = values.max(), np.argmax(values), values[0]
    return worst, argmax, first


def _span_norms(M, path, monkeypatch):
    if path == "chain":
        monkeypatch.setattr(sp, "DENSE_MAX", 0)
    return sp.span_norms(M)


def _assert_exact(M, path, monkeypatch):
    spans = _span_norms(M, path, monkeypatch)
    worst, argmax, first = _brute_span_norms(M)
    if path == "dense":  # the chain path forms the products one by one: the same up to rounding
        assert np.array_equal(spans.worst, worst) and np.array_equal(spans.first, first)
        assert np.array_equal(spans.argmax, argmax)
    else:
        np.testing.assert_allclose(spans.worst, worst, rtol=1e-13)
        np.testing.assert_allclose(spans.first, first, rtol=1e-13)
        M = np.asarray(M)
        for h in range(len(M)):  # the chain path's argmax attains its own worst
            P = M[spans.argmax[h]]
            for i in range(spans.argmax[h] + 1, spans.argmax[h] + h + 1):
                P = M[i] @ P
            assert np.linalg.norm(P, 2) == pytest.approx(spans.worst[h], rel=1e-13)


def _matrices(kind: str, rng, K: int, n: int) -> list[np.ndarray]:
    base = np.eye(n) * 0.95 + 0.05 * rng.standard_normal((n, n))
    if kind.startswith("spread"):
        spread = float(kind.split()[1])
        return [base + spread * rng.standard_normal((n, n)) for _ in range(K)]
    if kind == "rank one":  # converging laws: products become nearly rank one (Frobenius = spectral norm)
        u, v = rng.standard_normal(n), rng.standard_normal(n)
        return [np.outer(u, v) * rng.uniform(0.5, 1.0) + 1e-9 * rng.standard_normal((n, n)) for _ in range(K)]
    if kind == "rank one, near ties":  # Frobenius norm = spectral norm, products within 1e-9 of each other
        u, v = rng.standard_normal(n), rng.standard_normal(n)
        return [np.outer(u, v) * (1 + 1e-9 * rng.standard_normal()) for _ in range(K)]
    if kind == "misleading":  # scaled identities (large Frobenius) beside rank-one matrices (large spectral norm)
        return [
            np.eye(n) * rng.uniform(0.9, 1.1)
            if rng.random() < 0.5
            else np.outer(rng.standard_normal(n), rng.standard_normal(n)) * rng.uniform(0.1, 0.5)
            for _ in range(K)
        ]
    scale = {"tiny": 1e-158, "small": 1e-25, "huge": 1e25}[kind]  # products reach 1e-300 .. 1e300
    return [scale * (base + 0.3 * rng.standard_normal((n, n))) for _ in range(K)]


KINDS = [
    "spread 0",
    "spread 1e-12",
    "spread 1e-6",
    "spread 1e-3",
    "spread 0.3",
    "rank one",
    "rank one, near ties",
    "misleading",
    "tiny",
    "small",
    "huge",
]


@pytest.mark.parametrize("path", ["dense", "chain"])
@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), kind=st.sampled_from(KINDS))
def test_span_norms_equal_decomposing_every_product(path, seed, kind):
    """Exact ties (spread 0: every product of a span is the same matrix), near-ties (the baselines'
    products are within 1% of one another), spread-out norms, nearly rank-one products, a Frobenius
    order that misleads, tiny and huge scales: the pruned search gives the maximum over every
    product's decomposition, bit for bit, and the smallest j attaining it."""
    with pytest.MonkeyPatch.context() as monkeypatch:
        _assert_exact(_matrices(kind, np.random.default_rng(seed), 12, 8), path, monkeypatch)


@pytest.mark.parametrize("path", ["dense", "chain"])
def test_span_norms_regressions(path, monkeypatch):
    """Edge cases of the certified norms: a rank-one product whose decomposition is one ulp above its Frobenius
    norm; Frobenius norms of tiny matrices; a tie; the worst found late, after a batch that raised
    the largest norm found (the re-certification)."""
    rng = np.random.default_rng(3)
    u, v = rng.standard_normal(4), rng.standard_normal(4)
    B = np.outer(u, v)
    while np.linalg.norm(B, 2) <= np.linalg.norm(B):  # until the decomposition rounds above Frobenius
        u, v = rng.standard_normal(4), rng.standard_normal(4)
        B = np.outer(u, v)
    A = np.zeros((4, 4))
    A[0, 0] = np.linalg.norm(B)
    cases = [
        [A, B, A],
        [np.array([[1e-200]]), np.array([[2e-200]]), np.array([[3e-200]])],
        [np.diag([0.5, 0.5]), np.diag([1.0, 0.5]), np.diag([1.0, 0.9])],
    ]
    # B ties the worst, found first (its Frobenius norm is one ulp below it): only the margin of the
    # Frobenius skip keeps B, the smallest j attaining the worst, from being skipped
    sigma = np.linalg.norm(B, 2)
    tie = np.zeros((4, 4))
    tie[0, 0] = sigma
    cases.append([0.1 * np.eye(4), B] + [0.9 * sigma * np.eye(4)] * 3 + [tie])
    # the worst of span 0 found only in a later batch, after an earlier one raised the largest norm
    # found to 2, so that the remaining candidate must be certified again, against 2
    n = 10
    late = [0.5 * np.eye(n), np.eye(n)]  # j = 0, the first decomposition, and the largest Frobenius norm
    late += [np.diag([s] + [0.8] * (n - 1)) for s in [2.0, 1.1, 1.15, 1.2, 1.22, 1.25, 1.28, 1.3]]  # batches
    late.append(np.diag([2.0 * (1 + 1e-8)] + [0.0] * (n - 1)))  # the worst (by 1e-8), the smallest Frobenius norm
    cases.append(late)
    u, v = rng.standard_normal(5), rng.standard_normal(5)  # nearly rank one and within 1e-9 of each other
    cases.append([np.outer(u, v) * (1 + 1e-9 * rng.standard_normal()) for _ in range(9)])
    cases.append([np.outer(u, v) + 0.3 * np.eye(5)] * 9)  # exact ties
    R = np.outer(u, v) / np.linalg.norm(np.outer(u, v), 2)  # the worst is not a seed, its Frobenius norm
    cases.append([R, 0.5 * np.eye(5), R * (1 + 1e-6)])  # within 1e-6 of the largest norm found
    for M in cases:
        _assert_exact(M, path, monkeypatch)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 40),
    exponent=st.floats(-150, 150),
    ratio=st.sampled_from([0.5, 1 - 1e-6, 1 - 1e-9, 1 - 2e-10, 1 - 1e-11, 1.0, 1 + 1e-13, 1 + 1e-8, 2.0]),
)
def test_the_certificate_never_clears_a_product_that_is_not_smaller(seed, n, exponent, ratio):
    rng = np.random.default_rng(seed)
    P = rng.standard_normal((n, n)) * 10.0**exponent
    sigma = np.linalg.svd(P, compute_uv=False)[0]
    bound = sigma / ratio  # so that ||P|| = ratio * bound
    certified = sp.certified_below([(P / sigma).T @ (P / sigma)], bound / sigma)[0]
    if ratio >= 1 - 5e-11:
        assert not certified  # within the margin (at least 1e-10) or above: never skipped
    if ratio <= 1 - 1e-6:
        assert certified  # clearly smaller: skipped (else the search gains nothing)


def test_non_finite_products_give_nan_spans():
    spans = sp.span_norms([np.eye(2), np.full((2, 2), np.nan)])
    assert np.isnan(spans.worst).all() and np.isnan(spans.first).all()


def test_the_envelope_of_a_long_campaign_is_computed_without_overflow():
    """At 1600 trials a product that decays to zero made ``s / lambda^h`` overflow in
    ``fit_envelope`` (a RuntimeWarning on the user's terminal) and the sums of beta_u, beta_e
    invalid.  Now C comes from logarithms: finite where it is, an upper envelope everywhere."""
    import warnings

    from pipeline.analysis.bounds import TINY, _sup_e, _sup_u, fit_envelope

    h = np.arange(1600)
    for worst in (np.maximum(0.5**h, 0.0), np.r_[np.ones(800), np.zeros(800)], 0.99**h):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            env = fit_envelope(worst)
            bounds = _sup_u(env.C, env.lam, 2.0, 1.0, 1600), _sup_e(env.C, env.lam, 2.0, 1.0, 1600)
        assert np.isfinite(env.C) and 0 < env.lam < 1 and all(np.isfinite(b) for b in bounds)
        logs = np.log(np.maximum(worst, TINY))
        assert np.all(np.log(env.C) + h * np.log(env.lam) >= logs - 1e-9 * np.maximum(1, np.abs(logs)))
