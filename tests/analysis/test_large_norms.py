"""The norms of the bound checks for large lifted matrices (above ``spans.DENSE_MAX``), and the norms
taken from a decomposition already made instead of computed again.

Oracles: a singular value decomposition and numpy's dense eigenvalues of the same matrix; for the
values taken from elsewhere, the value computed directly, bit for bit.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from pipeline.analysis import bounds as bc
from pipeline.analysis import spans as sp
from stages.design import riccati


def _svd_norm(M: np.ndarray) -> float:
    return float(np.linalg.svd(M, compute_uv=False)[0])


def _radius(M: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(M))))


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    rows=st.integers(1, 12),
    cols=st.integers(1, 12),
    log_scale=st.sampled_from([0.0, -200.0, -160.0, -150.0, -100.0, 100.0, 150.0, 200.0]),
    rank=st.sampled_from(["full", "one", "zero"]),
)
@example(seed=0, rows=5, cols=4, log_scale=-160.0, rank="full")  # subnormal squares, every run
@example(seed=0, rows=5, cols=4, log_scale=-170.0, rank="full")  # squares that underflow to 0
def test_the_gram_norm_of_a_large_matrix_is_its_largest_singular_value(seed, rows, cols, log_scale, rank):
    """Above DENSE_MAX, ``spectral_norm`` is ``sqrt(lambda_max)`` of the smaller Gram matrix: within
    GRAM_NORM_RTOL of the decomposition's, tall or wide, of any rank, at scales whose squares
    underflow or overflow, or are subnormal (1e-160: a Gram matrix LAPACK takes, inexact)."""
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((rows, cols))
    if rank == "one":
        M = np.outer(rng.standard_normal(rows), rng.standard_normal(cols))
    elif rank == "zero":
        M = np.zeros((rows, cols))
    M = M * 10.0**log_scale
    expected = _svd_norm(M)
    with pytest.MonkeyPatch.context() as monkeypatch:
        monkeypatch.setattr(sp, "DENSE_MAX", 0)
        got = sp.spectral_norm(M)
    if expected == 0.0:
        assert got == 0.0
    else:
        assert got == pytest.approx(expected, rel=sp.GRAM_NORM_RTOL)


@pytest.mark.slow
def test_the_gram_norm_at_a_real_size():
    """At n = 600 (above the real DENSE_MAX) against the decomposition, and NaN for a non-finite matrix."""
    rng = np.random.default_rng(3)
    n = 600
    M = np.eye(n) - rng.standard_normal((n, n)) / np.sqrt(n)
    assert n > sp.DENSE_MAX
    assert sp.spectral_norm(M) == pytest.approx(_svd_norm(M), rel=sp.GRAM_NORM_RTOL)
    M[3, 4] = np.inf
    assert np.isnan(sp.spectral_norm(M))


def _poilc_contraction(rng, n: int, Q: np.ndarray) -> np.ndarray:
    """``I - G L`` with ``L`` POILC's exact Riccati gain for a random causal ``G``."""
    G = np.tril(rng.standard_normal((n, n))) / np.sqrt(n) + 0.5 * np.eye(n)
    L = riccati.solve_exact(G, Q, 5.0 * np.eye(n), 0.99).L
    return bc.identity_minus(G, L)


def test_a_symmetric_contraction_takes_its_norm_and_radius_from_one_eigenvalue_decomposition(monkeypatch):
    """POILC's ``I - G L`` with a scalar ``Q`` is symmetric up to rounding: its norm and spectral radius
    both from the eigenvalues of the symmetric part (the Arnoldi iteration and the norm not asked),
    within their stated tolerance of the dense decomposition and eigenvalues."""
    rng = np.random.default_rng(11)
    M = _poilc_contraction(rng, 30, np.eye(30))
    monkeypatch.setattr(sp, "DENSE_MAX", 10)

    def refuse(_):
        raise AssertionError("the symmetric path computes no separate norm or radius")

    monkeypatch.setattr(sp, "spectral_norm", refuse)
    monkeypatch.setattr(sp, "spectral_radius", refuse)
    norm, radius = sp.norm_and_radius(M)
    assert norm == pytest.approx(_svd_norm(M), rel=1e-12)
    assert radius == pytest.approx(_radius(M), rel=sp.SYMMETRIC_RTOL)
    assert norm == radius


def test_a_contraction_that_is_not_symmetric_gets_its_own_norm_and_radius(monkeypatch):
    """A non-scalar ``Q`` makes ``I - G L = Q^{-1/2} (..) Q^{1/2}`` non-symmetric: the norm and the
    Arnoldi radius are computed, not the symmetric part's (which would be wrong)."""
    rng = np.random.default_rng(12)
    M = _poilc_contraction(rng, 30, np.diag(np.linspace(0.1, 10.0, 30)))
    assert np.linalg.norm(M - M.T) > 1e-3
    monkeypatch.setattr(sp, "DENSE_MAX", 10)
    norm, radius = sp.norm_and_radius(M)
    assert norm == pytest.approx(_svd_norm(M), rel=sp.GRAM_NORM_RTOL)
    assert radius == pytest.approx(_radius(M), rel=1e-9)


def test_large_model_contraction_columns_agree_with_the_small_path(monkeypatch):
    """The per-trial columns ``contraction_model`` and ``contraction_model_rho`` above DENSE_MAX (the
    symmetric path for POILC's scalar ``Q``, the norm and the Arnoldi radius for a diagonal one)
    against the batched small path."""
    rng = np.random.default_rng(13)
    trials = []
    for k in range(3):
        n = 24
        G = np.tril(rng.standard_normal((n, n))) / np.sqrt(n) + 0.5 * np.eye(n)
        Q = np.eye(n) if k < 2 else np.diag(np.linspace(0.1, 10.0, n))  # the last: not symmetric, norm != radius
        L = riccati.solve_exact(G, Q, 5.0 * np.eye(n), 0.99).L
        J = G + 0.01 * rng.standard_normal((n, n))
        u, y = rng.standard_normal(n), rng.standard_normal(n)
        trials.append(bc.TrialMatrices(G=G, L=L, J=J, d=np.zeros(n), u=u, y=y, e=-y))
    small = bc.per_trial(trials)
    monkeypatch.setattr(bc, "DENSE_MAX", 10)
    monkeypatch.setattr(sp, "DENSE_MAX", 10)
    large = bc.per_trial(trials)
    for column in bc.TRIAL_COLUMNS:
        if column.startswith("product"):
            continue
        tol = sp.SYMMETRIC_RTOL if column == "contraction_model_rho" else sp.GRAM_NORM_RTOL
        np.testing.assert_allclose(large[column], small[column], rtol=tol, err_msg=column)


@pytest.mark.parametrize("path", ["dense", "chain"])
def test_span_norms_take_the_single_trial_norms_bit_for_bit(path, monkeypatch):
    """The span of one trial is the per-trial column ``||M_k||``: given it (``single``), the spans are
    those computed without it, bit for bit, on both paths (ties included: two equal matrices)."""
    rng = np.random.default_rng(5)
    M = [np.eye(6) * 0.9 + 0.2 * rng.standard_normal((6, 6)) for _ in range(7)]
    M[2] = 2.0 * M[2]
    M[4] = M[2].copy()  # the worst of span 0 twice: the smaller j is its argmax
    if path == "chain":
        monkeypatch.setattr(sp, "DENSE_MAX", 0)
        single = np.array([sp.spectral_norm(m) for m in M])
    else:
        single = np.linalg.svd(np.asarray(M), compute_uv=False)[:, 0]
    for horizon in (None, 3):
        without = sp.span_norms(M, horizon)
        given_ = sp.span_norms(M, horizon, single)
        for field in ("first", "worst", "argmax", "groups"):
            assert np.array_equal(getattr(given_, field), getattr(without, field)), (field, horizon)
        assert given_.argmax[0] == 2


def test_the_chain_path_breaks_ties_towards_the_earliest_start(monkeypatch):
    """Every trial's matrix the same: every product of a span is the same matrix, and the chain path
    (which forms the latest chains first) names the smallest start trial, as the dense path does."""
    rng = np.random.default_rng(6)
    A = np.eye(5) * 0.8 + 0.2 * rng.standard_normal((5, 5))
    M = [A.copy() for _ in range(6)]
    assert np.array_equal(sp.span_norms(M).argmax, np.zeros(6))
    monkeypatch.setattr(sp, "DENSE_MAX", 0)
    assert np.array_equal(sp.span_norms(M).argmax, np.zeros(6))


def test_the_per_trial_columns_are_the_spans_of_one_trial():
    """``contraction_plant_input`` and ``contraction_plant`` are exactly ``worst``/``first`` of span 0 of
    conditions (42) and (50) (the same decomposition, taken once), and P-type's two conditions share
    one list of matrices and one column of norms."""
    rng = np.random.default_rng(8)
    n, trials = 9, []
    for _ in range(5):
        L, J = 0.3 * rng.standard_normal((n, n)), np.tril(rng.standard_normal((n, n)))
        trials.append(
            bc.TrialMatrices(
                G=None, L=L, J=J, d=None, u=rng.standard_normal(n), y=rng.standard_normal(n), e=rng.standard_normal(n)
            )
        )
    cols, _ = bc.design_bounds("x", trials, np.zeros(n), np.zeros(1))
    M42, M50 = bc.contraction_matrices(trials)
    direct42 = np.linalg.svd(np.asarray(M42), compute_uv=False)[:, 0]
    direct50 = np.linalg.svd(np.asarray(M50), compute_uv=False)[:, 0]
    assert np.array_equal(cols["contraction_plant_input"], direct42)
    assert np.array_equal(cols["contraction_plant"], direct50)
    assert cols["product_42"][0] == direct42[0] and cols["product_50"][0] == direct50[0]
    ptype = [bc.TrialMatrices(G=None, L=0.5 * np.eye(n), J=t.J, d=None, u=t.u, y=t.y, e=t.e) for t in trials]
    cols, _ = bc.design_bounds("ptype", ptype, np.zeros(n), np.zeros(1))
    assert np.array_equal(cols["contraction_plant"], cols["contraction_plant_input"])


def test_the_chain_path_finds_the_worst_of_growing_products_first(monkeypatch):
    """Products that grow with the start trial (a diverging campaign, as the long-trial case's): the
    chain path, latest start first, decomposes fewer products than there are, and its spans are
    those of decomposing every product."""
    rng = np.random.default_rng(21)
    n, K = 6, 8
    M = [np.eye(n) * (1.0 + 0.6 * k) + 0.05 * rng.standard_normal((n, n)) for k in range(K)]
    dense = sp.span_norms(M)
    monkeypatch.setattr(sp, "DENSE_MAX", 0)
    calls = []
    norm = sp.spectral_norm
    monkeypatch.setattr(sp, "spectral_norm", lambda P: calls.append(1) or norm(P))
    chain = sp.span_norms(M)
    np.testing.assert_allclose(chain.worst, dense.worst, rtol=1e-12)
    np.testing.assert_allclose(chain.first, dense.first, rtol=1e-12)
    assert np.array_equal(chain.argmax, dense.argmax)
    # every first product M_h .. M_0 (K) and the worst of each span found at once: far fewer than all
    assert len(calls) <= 2 * K < K * (K + 1) // 2


def test_the_residual_can_be_left_out_and_nothing_else_changes():
    """``with_residual=False`` (the analysis restoring a digest-only gain) gives the same ``P`` and ``L``,
    bit for bit, and a NaN residual; both solvers."""
    rng = np.random.default_rng(2)
    G = np.tril(rng.standard_normal((12, 12))) + np.eye(12)
    Q, R = np.eye(12), 5.0 * np.eye(12)
    for solver in riccati.SOLVERS:
        full = riccati.solve(G, Q, R, 0.9, solver)
        short = riccati.solve(G, Q, R, 0.9, solver, with_residual=False)
        assert np.array_equal(full.P, short.P) and np.array_equal(full.L, short.L)
        assert np.isnan(short.residual) and full.residual < 1e-10


def test_the_fallback_certificate_decides_as_numpys_batched_one(monkeypatch):
    """Without numpy's batched Cholesky ufunc, scipy's LAPACK decides the same certificates; a batch
    with one matrix that is not below the bound certifies the others."""
    rng = np.random.default_rng(4)
    P = rng.standard_normal((9, 7, 7))
    norms = np.linalg.svd(P, compute_uv=False)[:, 0]
    bound = float(np.median(norms))
    grams = np.matmul(np.swapaxes(P, -1, -2), P) / bound**2
    expected = norms < bound * (1 - sp.skip_margin(7))
    batched = sp.certified_below(grams, 1.0)
    monkeypatch.setattr(sp, "_batched_cholesky", lambda: None)
    fallback = sp.certified_below(grams, 1.0)
    assert np.array_equal(batched, expected) and np.array_equal(fallback, expected)
    assert 0 < expected.sum() < len(expected)


@pytest.mark.slow
def test_an_analysis_imports_no_scipy(small_run, tmp_path):
    """Reading the logs and analysing the case study import no scipy (a third of a warm ``analyse``):
    every certificate and norm of the case study is numpy's.  As the command line does it (its BLAS
    policy set before numpy is imported); a program of the user's that set no BLAS variable loads
    scipy to give its BLAS the policy's thread count too (``pipeline.resources.blas_limits``)."""
    import shutil
    import subprocess
    import sys

    run_dir = tmp_path / "run"
    shutil.copytree(small_run, run_dir)
    for cache in run_dir.glob("*.cache.npz"):
        cache.unlink()
    code = (
        "import sys; from pipeline.resources import single_threaded_blas_by_default; single_threaded_blas_by_default(); "
        "from pipeline.analysis.tables import analyse; analyse(sys.argv[1], workers=1); "
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'scipy'))"
    )
    done = subprocess.run([sys.executable, "-c", code, str(run_dir)], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"


def test_long_trials_are_analysed_one_trial_at_a_time_with_the_same_columns(small_run, monkeypatch):
    """Above DENSE_MAX the per-trial columns are computed trial by trial, each trial's ``G_k`` and its
    cached ``J_k`` let go: the same columns (to the large path's tolerance) as the batched path."""
    from pipeline.analysis.tables import fresh_state
    from pipeline.store.manifest import read_manifest
    from pipeline.store.reading import read_design

    manifest = read_manifest(small_run)
    for name in ("poilc", "ptype", "ddoilc", "ddpilc"):
        small = fresh_state(name, read_design(small_run, name, manifest).trials, 100)
        records = read_design(small_run, name, manifest).trials
        with pytest.MonkeyPatch.context() as patch:
            patch.setattr(bc, "DENSE_MAX", 0)
            patch.setattr(sp, "DENSE_MAX", 0)
            large = fresh_state(name, records, 100)
        assert all("jacobian" not in rec.trial.__dict__ for rec in records)
        assert large.same == small.same and large.plant == small.plant
        for a, b in zip(large.rows, small.rows, strict=True):
            for column in bc.TRIAL_COLUMNS:
                tol = sp.SYMMETRIC_RTOL if column == "contraction_model_rho" else 1e-10
                assert (a[column] is None) == (b[column] is None), (name, column)
                if a[column] is not None:
                    assert a[column] == pytest.approx(b[column], rel=tol), (name, column)
        for key in small.spans:
            np.testing.assert_allclose(large.spans[key].worst, small.spans[key].worst, rtol=1e-10)


def test_restoring_a_digest_only_gain_takes_the_logged_residual_and_checks_the_digests(tmp_path, monkeypatch):
    """The analysis restores a digest-only POILC gain without computing its Riccati residual (taken
    from the log); its ``P`` and ``L`` are still checked against the digests, and ``replay``, which runs
    the design stage in full, still compares the residual."""
    from pipeline.analysis.restore import restore_gains
    from pipeline.cli import main
    from pipeline.execution.trials import run
    from pipeline.store.manifest import read_manifest
    from pipeline.store.reading import read_design
    from tests.helpers import rewrite_gain, small_config

    out = tmp_path / "compact"
    config, source = small_config(out, "designs=[poilc]", "poilc.gain_storage=digest")
    run(config, source, show_progress=False)
    calls = []
    residual = riccati.residual
    monkeypatch.setattr(riccati, "residual", lambda *a: calls.append(1) or residual(*a))
    manifest = read_manifest(out)
    log = read_design(out, "poilc", manifest)
    restore_gains(manifest, {"poilc": log})
    assert not calls and all(rec.gain.P.size and rec.gain.L.size for rec in log.trials)
    monkeypatch.undo()
    rewrite_gain(out / "poilc.mcap", "poilc", 1, residual=0.5)  # forged: restoring takes it, replay finds it
    assert main(["replay", str(out)]) != 0


def test_a_diagonal_weight_has_its_diagonal_as_eigenvalues():
    """``poilc.Q``/``R`` given as a number or a diagonal: its smallest eigenvalue is the smallest
    entry (no eigenvalue decomposition of an N*m x N*m matrix), and a non-positive one is refused
    naming the key, as for a full matrix."""
    from stages.errors import ParameterError
    from stages.laws.poilc import weight_matrix

    assert np.array_equal(weight_matrix(2.0, 4, "poilc.Q"), 2.0 * np.eye(4))
    assert np.array_equal(weight_matrix([1.0, 3.0], 2, "poilc.R"), np.diag([1.0, 3.0]))
    for bad in ([1.0, -2.0, 3.0], [0.0, 1.0, 1.0], -1.0):
        with pytest.raises(ParameterError, match="poilc.Q.*smallest eigenvalue"):
            weight_matrix(bad, 3, "poilc.Q")
    with pytest.raises(ParameterError, match="poilc.R.*smallest eigenvalue"):
        weight_matrix([[1.0, 2.0], [2.0, 1.0]], 2, "poilc.R")  # eigenvalues 3 and -1


def test_a_large_analysis_is_not_extended_but_made_afresh(small_run, monkeypatch):
    """Large matrices keep no running product: the analysis of a grown log is made afresh (before
    any of the new trials' matrices are formed), not extended."""
    from pipeline.analysis.tables import extended_state, fresh_state
    from pipeline.store.manifest import read_manifest
    from pipeline.store.reading import read_design

    records = read_design(small_run, "poilc", read_manifest(small_run)).trials
    monkeypatch.setattr(bc, "DENSE_MAX", 0)
    monkeypatch.setattr(sp, "DENSE_MAX", 0)
    state = fresh_state("poilc", records[:3], 100)
    assert state.spans["42"].running is None
    monkeypatch.setattr(bc, "per_trial", lambda *a, **k: pytest.fail("no new trial's columns computed"))
    assert extended_state(state, "poilc", records, [""] * len(records)) is None


@pytest.mark.slow
def test_a_gram_matrix_equal_to_the_identity_up_to_rounding_falls_back_to_the_decomposition():
    """LAPACK's syevr fails ("Internal Error") on a Gram matrix that is ``I`` up to rounding, such as
    P-type's ``I - alpha J`` with a tiny ``alpha``: the norm is then the decomposition's."""
    rng = np.random.default_rng(0)
    n = 450
    J = np.tril(rng.standard_normal((n, n)))
    M = bc.identity_minus(1e-18 * np.eye(n), J)
    assert n > sp.DENSE_MAX
    assert sp.spectral_norm(M) == _svd_norm(M)
    Q = np.linalg.qr(rng.standard_normal((n, n)))[0]  # orthogonal: its Gram matrix is I up to rounding
    assert sp.spectral_norm(Q) == pytest.approx(1.0, rel=1e-12)


def test_a_tiny_matrix_that_is_not_symmetric_is_not_taken_as_symmetric(monkeypatch):
    """The asymmetry of entries whose squares underflow is measured scaled: a nilpotent matrix of
    entries near 1e-200 is not symmetric, and its norm is its largest singular value."""
    rng = np.random.default_rng(1)
    M = np.triu(rng.standard_normal((20, 20)), 1) * 1e-200
    monkeypatch.setattr(sp, "DENSE_MAX", 4)
    norm, radius = sp.norm_and_radius(M)
    assert norm == pytest.approx(_svd_norm(M), rel=sp.GRAM_NORM_RTOL)
    assert radius < 0.5 * norm  # (nilpotent: 0; the Arnoldi iteration of so ill-conditioned eigenvalues gives 1e-2)


@pytest.mark.parametrize("batched", [True, False])
def test_a_certificate_of_a_non_finite_gram_or_an_overflowing_bound_is_refused(batched, monkeypatch):
    """NaN or inf in a Gram matrix certifies nothing (LAPACK's dpotrf succeeds on NaN), and neither does
    a bound whose square overflows (it raised OverflowError)."""
    if not batched:
        monkeypatch.setattr(sp, "_batched_cholesky", lambda: None)
    grams = np.array([[[np.nan, 0.0], [0.0, 0.1]], [[np.inf, 0.0], [0.0, 0.1]], [[0.1, 0.0], [0.0, 0.1]]])
    assert sp.certified_below(grams, 1.0).tolist() == [False, False, True]
    assert not sp.certified_below(grams[2:], 1e200).any()


@pytest.mark.parametrize(
    "sets", [[], ["update.learning_rate=0.5"], ["poilc.R=1e-10"], ["poilc.Q=1e-160", "poilc.R=1e150"]]
)
def test_the_norms_from_the_gain_designs_decomposition_are_those_of_the_matrices(sets, tmp_path):
    """Restoring a digest-only POILC gain (the exact solver's SVD of ``H = Q^{1/2} G R^{-1/2}``) gives
    ``||G_k||`` and ``||L_k||`` from the singular values: above DENSE_MAX these are taken (no norm of
    those matrices computed) and every per-trial column equals, to 1e-12, what the same run logged
    in full gives from the matrices, also for an ill-conditioned ``G`` (``poilc.R = 1e-10``: the
    contraction ``||I - G_k L_k||`` is always the matrices', as its verdict must be) and weights
    whose ratio overflows; at the case study's size nothing is taken. Under an update rule the
    learning matrix is the rule's, ``a_k L_k``: only ``||G_k||`` is taken."""
    from pipeline.analysis.restore import restore_gains
    from pipeline.analysis.tables import fresh_state
    from pipeline.execution.trials import run
    from pipeline.store.manifest import read_manifest
    from pipeline.store.reading import read_design
    from stages.update import update_rule
    from tests.helpers import small_config

    states = {}
    for storage in ("full", "digest"):
        out = tmp_path / storage
        config, source = small_config(out, "designs=[poilc]", f"poilc.gain_storage={storage}", *sets)
        run(config, source, show_progress=False)
        manifest = read_manifest(out)
        log = read_design(out, "poilc", manifest)
        restore_gains(manifest, {"poilc": log})
        records = log.trials
        assert set().union(*(rec.known for rec in records)) == (set(bc.KNOWN_COLUMNS) if storage == "digest" else set())
        update = update_rule(config.update, config.N)
        states[storage, "small"] = fresh_state("poilc", records, 100, rule=update)
        with pytest.MonkeyPatch.context() as patch:
            patch.setattr(bc, "DENSE_MAX", 0)
            patch.setattr(sp, "DENSE_MAX", 0)
            if storage == "digest":
                computed = []
                norms = bc._norms
                patch.setattr(
                    bc,
                    "_norms",
                    lambda stack, computed=computed, norms=norms: computed.append(len(stack)) or norms(stack),
                )
            states[storage, "large"] = fresh_state("poilc", records, 100, rule=update)
    # the digest log's analysis computed no norm of G_k (and of L_k unless a rule changes it)
    assert sum(computed) == (5 if update is not None else 4) * len(records)
    for column in bc.TRIAL_COLUMNS:
        full = np.array([np.nan if row[column] is None else row[column] for row in states["full", "large"].rows])
        known = np.array([np.nan if row[column] is None else row[column] for row in states["digest", "large"].rows])
        np.testing.assert_allclose(known, full, rtol=1e-12, err_msg=column)
        assert np.isfinite(known).tolist() == np.isfinite(full).tolist(), column
        assert [r[column] for r in states["digest", "small"].rows] == [r[column] for r in states["full", "small"].rows]


@pytest.mark.parametrize("Q", ["scalar", "diagonal"])
def test_the_spectral_norms_of_the_exact_solution(Q):
    """``spectral_norms`` against the matrices themselves, for scalar weights only; tall and wide
    ``G``; nothing from the value iteration."""
    from stages.laws.poilc import spectral_norms

    rng = np.random.default_rng(9)
    n = 14
    G = np.tril(rng.standard_normal((n, n))) / np.sqrt(n) + 0.3 * np.eye(n)
    Qm = 2.0 * np.eye(n) if Q == "scalar" else np.diag(np.linspace(0.5, 4.0, n))
    R = 5.0 * np.eye(n)
    sol = riccati.solve_exact(G, Qm, R, 0.99)
    known = spectral_norms(sol, Qm, R)
    if Q == "scalar":
        assert known["norm_G"] == pytest.approx(_svd_norm(G), rel=1e-12)
        assert known["norm_L"] == pytest.approx(_svd_norm(sol.L), rel=1e-12)
    else:
        assert known == {}
    assert spectral_norms(riccati.solve_iteration(G, Qm, R, 0.99), Qm, R) == {}
    wide = np.hstack([G, G])
    for H in (wide, wide.T):
        Rh, Qh = 5.0 * np.eye(H.shape[1]), 2.0 * np.eye(H.shape[0])
        s = riccati.solve_exact(H, Qh, Rh, 0.99)
        got = spectral_norms(s, Qh, Rh)
        assert got["norm_G"] == pytest.approx(_svd_norm(H), rel=1e-12)
        assert got["norm_L"] == pytest.approx(_svd_norm(s.L), rel=1e-12)
    # an ill-conditioned G (an identified model of spectral radius 1.8 over 50 samples): still exact
    a = 0.1 * 1.8 ** np.arange(50)
    G = np.array([[a[i - j] if i >= j else 0.0 for j in range(50)] for i in range(50)])
    s = riccati.solve_exact(G, np.eye(50), 5.0 * np.eye(50), 0.99)
    got = spectral_norms(s, np.eye(50), 5.0 * np.eye(50))
    assert got["norm_G"] == pytest.approx(_svd_norm(G), rel=1e-12)
    assert got["norm_L"] == pytest.approx(_svd_norm(s.L), rel=1e-12)
