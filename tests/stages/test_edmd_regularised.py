"""Regularised and stable EDMD: ridge ``poilc.alpha``, truncated SVD ``poilc.rank``,
``poilc.bad_model: stabilise``.

Oracles: the unregularised path is the plain least-squares fit bit for bit (against ``pinv_svd`` and
against the design's models on the case study); ridge and truncated fits equal their closed forms; exact
recovery on a linear plant survives; the stabilised ``A`` has spectral radius the bound and the
same eigenvectors; a run with these keys set replays bit for bit.
"""

from __future__ import annotations

import re
import sys
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.config import load_config
from pipeline.errors import ConfigError
from pipeline.execution.case import prepare
from stages.artifacts import Trial
from stages.errors import BadModelError, ShapeError
from stages.identify import Lifting, edmd, pinv_svd
from stages.identify.edmd import EdmdFit, filtered_pinv, stabilise
from stages.simulate import LinearPlant, simulate
from stages.simulate.plants import mimo_linear
from tests.helpers import poilc_trials, run_cli


def random_trial(rng, N, n, l, m, k=0):  # noqa: E741
    z = np.zeros((N, m))
    return Trial(
        trial=k,
        u=rng.normal(size=(N, l)),
        x=rng.normal(size=(N + 1, n)),
        y0=rng.normal(size=m),
        y=rng.normal(size=(N, m)),
        r=z,
        e=z,
        fx=np.zeros((N, n, n)),
        fu=np.zeros((N, n, l)),
        hx=np.zeros((N, m, n)),
        jacobian_method="analytic",
    )


def data_matrices(trials, lifting):
    X1 = np.hstack([lifting(t.x[:-1]).T for t in trials])
    X2 = np.hstack([lifting(t.x[1:]).T for t in trials])
    U = np.hstack([t.u.T for t in trials])
    Y = np.hstack([np.column_stack([t.y0[:, None], t.y[:-1].T]) for t in trials])
    return X1, X2, U, Y


def today(trials, lifting, rcond=None):
    """The unregularised fit written out: ``pinv_svd`` of ``[X1; U]`` and of ``X1``, nothing else."""
    X1, X2, U, Y = data_matrices(trials, lifting)
    with np.errstate(all="ignore"):
        inv, cond = pinv_svd(np.vstack([X1, U]), rcond)
        AB = X2 @ inv
        C = Y @ pinv_svd(X1, rcond)[0]
    return AB[:, : X1.shape[0]], AB[:, X1.shape[0] :], C, cond


def state_lifting(n):
    return Lifting("state", n, np.zeros((0, n)))


# alpha = 0, rank = None: the plain least-squares fit, bit for bit


@pytest.mark.parametrize("rcond", [None, 1e-3])
def test_unregularised_fit_is_todays_bit_for_bit_on_random_data(rng, rcond):
    lifting = Lifting("tps", 3, rng.uniform(-1, 1, (6, 3)))
    trials = [random_trial(rng, 20, 3, 2, 2, k) for k in range(2)]
    A, B, C, cond = today(trials, lifting, rcond)
    for fit in (edmd(trials, lifting, rcond), edmd(trials, lifting, rcond, alpha=0.0, rank=None)):
        for got, want in ((fit.A, A), (fit.B, B), (fit.C, C)):
            assert got.tobytes() == want.tobytes()
        assert fit.condition_number == cond
    # a rank keeping every direction, with alpha = 0, is the same arithmetic: the same bits
    full = edmd(trials, lifting, rcond, rank=6 + 3 + 2)
    assert full.A.tobytes() == A.tobytes() and full.C.tobytes() == C.tobytes()


def test_filtered_pinv_without_regularisation_is_pinv_svd(rng):
    M = rng.normal(size=(5, 30))
    inv, cond = pinv_svd(M)
    got, got_cond = filtered_pinv(M)
    assert got.tobytes() == inv.tobytes() and got_cond == cond


def case_models(*overrides, trials=4):
    """POILC's models of the first ``trials`` trials of the case study (the default thin-plate-spline lifting)."""
    _, out = poilc_trials("poilc.lifting.basis=tps", *overrides, trials=trials)
    return [model for _, model, _ in out]


def test_the_designs_models_on_the_case_study_are_todays_bit_for_bit():
    """The regularisation keys at their defaults, spelled out or not, give the same KoopmanModel artifacts
    (Artifact __eq__ is bitwise), and those are what pinv_svd gives on the same data."""
    default = case_models()
    explicit = case_models("poilc.alpha=0.0", "poilc.rank=null", "poilc.bad_model=fail")
    assert default == explicit
    config, _ = load_config(None, ["designs=[poilc]"])
    case = prepare(config)
    design = case.designs["poilc"]
    trial = simulate(case.plant, case.u0, case.x0, case.r, 0)
    A, B, C, cond = today([trial], design.lifting)
    assert default[0].A.tobytes() == A.tobytes() and default[0].B.tobytes() == B.tobytes()
    assert default[0].C.tobytes() == C.tobytes() and default[0].condition_number == cond
    assert not any(m.kept_previous or m.rejection for m in default)


# ridge


def test_ridge_equals_the_closed_form(rng):
    lifting = Lifting("tps", 2, rng.uniform(-1, 1, (5, 2)))
    trials = [random_trial(rng, 30, 2, 1, 1)]
    X1, X2, U, Y = data_matrices(trials, lifting)
    M = np.vstack([X1, U])
    for alpha in (1e-6, 1e-3, 1.0, 100.0):
        fit = edmd(trials, lifting, alpha=alpha)
        AB = np.linalg.solve(M @ M.T + alpha * np.eye(len(M)), M @ X2.T).T
        C = np.linalg.solve(X1 @ X1.T + alpha * np.eye(len(X1)), X1 @ Y.T).T
        np.testing.assert_allclose(np.hstack([fit.A, fit.B]), AB, rtol=0, atol=1e-10 * max(1, np.abs(AB).max()))
        np.testing.assert_allclose(fit.C, C, rtol=0, atol=1e-10 * max(1, np.abs(C).max()))
        assert fit.condition_number == pytest.approx(np.linalg.cond(M))  # the data's, not the ridge problem's


@settings(max_examples=60, deadline=None)
@given(p=st.integers(1, 8), q=st.integers(1, 40), log_alpha=st.floats(-4, 3), seed=st.integers(0, 2**32 - 1))
def test_ridge_pinv_equals_the_closed_form_for_any_shape(p, q, log_alpha, seed):
    """M^T (M M^T + alpha I)^-1 = (M^T M + alpha I)^-1 M^T for any (p, q), well or rank deficient."""
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(p, q)) * rng.uniform(0.1, 10)
    alpha = 10.0**log_alpha
    inv, cond = filtered_pinv(M, alpha=alpha)
    closed = np.linalg.solve(M @ M.T + alpha * np.eye(p), M).T
    np.testing.assert_allclose(inv, closed, rtol=0, atol=1e-10 * max(1.0, np.abs(closed).max()))
    assert inv.shape == (q, p)


def test_alpha_and_rank_are_checked():
    with pytest.raises(ValueError, match="alpha"):
        filtered_pinv(np.eye(2), alpha=-1.0)
    with pytest.raises(ValueError, match="alpha"):
        filtered_pinv(np.eye(2), alpha=float("nan"))
    with pytest.raises(ValueError, match="rank"):
        filtered_pinv(np.eye(2), rank=0)


# the cut-off, the guards and the shape check on the regularised path (alpha > 0 or a rank)

REGULARISED = [(0.25, None), (0.0, 1), (0.25, 2)]  # (alpha, rank): each leaves pinv_svd's path


def orthogonal_pair(rng, p, q):
    U, _ = np.linalg.qr(rng.normal(size=(p, p)))
    V, _ = np.linalg.qr(rng.normal(size=(q, q)))
    return U, V


@pytest.mark.parametrize("scale", [1.0, 1e6, 1e-6])
def test_regularised_pinv_cut_off_is_relative_to_the_largest_singular_value(scale, rng):
    """s = scale * (1, 1e-3, 1e-5) and rcond = 1e-4: the 1e-5 direction is dropped at any scale, before the
    ridge or the rank act; the oracles are numpy's pinv and the ridge closed form of the matrix without it."""
    U, V = orthogonal_pair(rng, 5, 3)
    s = scale * np.array([1.0, 1e-3, 1e-5])
    M = (U[:, :3] * s) @ V.T
    kept = (U[:, :2] * s[:2]) @ V[:, :2].T  # M without the direction below the cut-off
    # alpha = 0 with a rank that truncates nothing: numpy's pinv with the same relative cut-off
    inv, cond = filtered_pinv(M, rcond=1e-4, rank=3)
    want = np.linalg.pinv(M, rtol=1e-4)
    np.testing.assert_allclose(inv, want, rtol=0, atol=1e-9 * np.abs(want).max())
    assert cond == pytest.approx(1e5, rel=1e-6)
    # ridge: M_k^T (M_k M_k^T + alpha I)^-1 of the kept part (alpha at the scale of the weak direction)
    alpha = (1e-3 * scale) ** 2
    for rank in (None, 2, 3):
        inv, cond = filtered_pinv(M, rcond=1e-4, alpha=alpha, rank=rank)
        want = np.linalg.solve(kept @ kept.T + alpha * np.eye(5), kept).T
        np.testing.assert_allclose(inv, want, rtol=0, atol=1e-9 * np.abs(want).max())
        assert cond == pytest.approx(1e5, rel=1e-6)


@pytest.mark.parametrize(("alpha", "rank"), REGULARISED)
def test_regularised_pinv_drops_a_singular_value_equal_to_the_cut_off(alpha, rank):
    """``s > rcond * s[0]`` is kept: s = (2, 1) with rcond = 1/2 keeps only 2, whose factor is 2 / (4 + alpha)."""
    inv, cond = filtered_pinv(np.diag([2.0, 1.0]), rcond=0.5, alpha=alpha, rank=rank)
    np.testing.assert_allclose(inv, np.diag([2.0 / (4.0 + alpha), 0.0]), rtol=1e-15, atol=0)
    assert cond == 2.0


@pytest.mark.parametrize("shape", [(3, 2), (2, 3), (1, 1), (0, 3), (3, 0)])
@pytest.mark.parametrize(("alpha", "rank"), REGULARISED)
def test_regularised_pinv_of_a_zero_or_empty_matrix_is_zero_with_infinite_condition(shape, alpha, rank):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        inv, cond = filtered_pinv(np.zeros(shape), alpha=alpha, rank=rank)
    assert inv.shape == shape[::-1] and not np.any(inv)
    assert cond == float("inf")


@pytest.mark.parametrize("M", [np.ones(3), np.ones((2, 2, 2)), np.float64(1.0)])
@pytest.mark.parametrize(("alpha", "rank"), [(0.0, None), *REGULARISED])
def test_filtered_pinv_raises_on_a_non_matrix_naming_M(M, alpha, rank):
    message = "^" + re.escape(f"M: expected shape (p, q), found {np.shape(M)}") + "$"
    with pytest.raises(ShapeError, match=message):
        filtered_pinv(M, alpha=alpha, rank=rank)


def test_alpha_and_rank_messages_name_the_value():
    with pytest.raises(ValueError, match=r"^alpha: expected a number >= 0, found -1\.0$"):
        filtered_pinv(np.eye(2), alpha=-1.0)
    with pytest.raises(ValueError, match=r"^rank: expected an integer >= 1 or None, found 0$"):
        filtered_pinv(np.eye(2), rank=0)
    filtered_pinv(np.eye(2), rank=1)  # the smallest rank allowed


# exact recovery on a linear plant


def test_exact_linear_plant_is_recovered_with_alpha_zero_and_full_rank(rng):
    plant = mimo_linear()
    assert isinstance(plant, LinearPlant)
    N = 50
    trials = [simulate(plant, rng.uniform(-1, 1, (N, plant.l)), rng.uniform(-1, 1, plant.n), np.zeros((N, plant.m)), 0)]
    lifting = state_lifting(plant.n)
    fit = edmd(trials, lifting, alpha=0.0, rank=plant.n + plant.l)
    np.testing.assert_allclose(fit.A, plant.A, atol=1e-9, rtol=0)
    np.testing.assert_allclose(fit.B, plant.B, atol=1e-9, rtol=0)
    np.testing.assert_allclose(fit.C, plant.C, atol=1e-9, rtol=0)
    # a small ridge biases it, by about alpha / s_min^2
    ridge = edmd(trials, lifting, alpha=1e-3)
    assert 0 < np.abs(ridge.A - plant.A).max() < 1e-2


def test_rank_above_the_regressor_rows_is_refused_at_build_naming_the_key():
    config, _ = load_config(None, ["designs=[poilc]", "poilc.rank=14"])  # case study: N_psi + l = 12 + 1
    with pytest.raises(
        ConfigError, match=r"^poilc.rank: expected null or an integer from 1 to N_psi \+ l = 12 \+ 1 = 13 .*found 14$"
    ):
        prepare(config)
    prepare(load_config(None, ["designs=[poilc]", "poilc.rank=13"])[0])


# truncated SVD


def truncated(M, r):
    U, s, Vt = np.linalg.svd(M, full_matrices=False)
    return Vt[:r].T @ np.diag(1 / s[:r]) @ U[:, :r].T


@pytest.mark.parametrize("r", [1, 3, 5, 7])
def test_rank_r_fit_equals_the_truncated_svd_solution(rng, r):
    lifting = Lifting("gaussian", 2, rng.uniform(-1, 1, (4, 2)))  # N_psi = 6, l = 1: [X1; U] has 7 rows
    trials = [random_trial(rng, 25, 2, 1, 1)]
    X1, X2, U, Y = data_matrices(trials, lifting)
    fit = edmd(trials, lifting, rank=r)
    AB = X2 @ truncated(np.vstack([X1, U]), r)
    C = Y @ truncated(X1, min(r, 6))
    np.testing.assert_allclose(np.hstack([fit.A, fit.B]), AB, rtol=0, atol=1e-10 * np.abs(AB).max())
    np.testing.assert_allclose(fit.C, C, rtol=0, atol=1e-10 * np.abs(C).max())
    # rank and ridge compose: the filter factors on the r kept directions
    both = edmd(trials, lifting, alpha=0.5, rank=r)
    Um, s, Vt = np.linalg.svd(np.vstack([X1, U]), full_matrices=False)
    AB = X2 @ (Vt[:r].T @ np.diag(s[:r] / (s[:r] ** 2 + 0.5)) @ Um[:, :r].T)
    np.testing.assert_allclose(np.hstack([both.A, both.B]), AB, rtol=0, atol=1e-10 * np.abs(AB).max())


def test_rank_never_keeps_a_direction_rcond_drops():
    inv, _ = filtered_pinv(np.diag([2.0, 1.0, 0.0]), rank=3)
    np.testing.assert_array_equal(inv, np.diag([0.5, 1.0, 0.0]))
    inv, _ = filtered_pinv(np.diag([2.0, 1.0, 0.0]), rank=1)
    np.testing.assert_array_equal(inv, np.diag([0.5, 0.0, 0.0]))


# stabilise


def with_eigenvalues(rng, lam_blocks):
    """A real matrix V D V^-1 with D block diagonal: a real eigenvalue, or (a, b) for a +- ib."""
    blocks = [np.array([[x]]) if np.isscalar(x) else np.array([[x[0], -x[1]], [x[1], x[0]]]) for x in lam_blocks]
    size = sum(len(b) for b in blocks)
    D = np.zeros((size, size))
    i = 0
    for b in blocks:
        D[i : i + len(b), i : i + len(b)] = b
        i += len(b)
    V = np.eye(size) + 0.3 * rng.normal(size=(size, size))
    return V @ D @ np.linalg.inv(V)


def match(a, b):
    """Pairs of a and b, each b the nearest to its a."""
    return [(x, b[np.argmin(np.abs(b - x))]) for x in a]


def test_stabilise_scales_the_outside_eigenvalues_onto_the_bound(rng):
    A = with_eigenvalues(rng, [12.3, (3.0, 11.0), -0.5, (0.2, 0.7), 4.0])
    bound = 10.0
    lam, V = np.linalg.eig(A)
    S, method = stabilise(A, bound)
    assert method == "eigenvalues" and S.dtype == np.float64 and S.shape == A.shape
    mu = np.linalg.eigvals(S)
    assert abs(np.max(np.abs(mu)) - bound) <= 1e-12 * bound
    expected = np.where(np.abs(lam) > bound, lam * bound / np.abs(lam), lam)
    for want, got in match(expected, mu):
        assert abs(got - want) <= 1e-12 * bound
    inside = np.abs(lam) <= bound
    for want, got in match(lam[inside], mu):
        assert abs(got - want) <= 1e-12
    # the same eigenvectors: S v = mu v for each eigenvector v of A
    for j in range(len(lam)):
        v = V[:, j]
        np.testing.assert_allclose(S @ v, expected[j] * v, atol=1e-12 * bound)


def test_stabilise_leaves_a_matrix_within_the_bound_alone(rng):
    A = with_eigenvalues(rng, [0.9, (0.1, 0.5)])
    S, method = stabilise(A, 10.0)
    assert S is A and method == ""


def test_stabilise_falls_back_to_scaling_a_defective_matrix():
    A = np.array([[12.0, 1.0], [0.0, 12.0]])  # a Jordan block: not diagonalisable
    S, method = stabilise(A, 10.0)
    assert method == "whole matrix"
    np.testing.assert_array_equal(S, A * (10.0 / 12.0))
    assert max(abs(np.linalg.eigvals(S))) == pytest.approx(10.0, rel=1e-12)


@pytest.mark.parametrize("A", [np.ones((2, 3)), np.ones(3), np.ones((2, 2, 2)), np.float64(1.0)])
def test_stabilise_raises_on_a_non_square_matrix_naming_A(A):
    message = "^" + re.escape(f"A: expected shape (p, p), found {np.shape(A)}") + "$"
    with pytest.raises(ShapeError, match=message):
        stabilise(A, 1.0)


@pytest.mark.parametrize("bound", [0.5, 2.0])
def test_stabilise_leaves_an_empty_matrix_alone(bound):
    """No eigenvalue: spectral radius 0, within any bound > 0."""
    A = np.zeros((0, 0))
    S, method = stabilise(A, bound)
    assert S is A and method == ""


@pytest.mark.parametrize(
    "A", [np.diag([2.0, -0.5]), np.array([[2.0, 1.0], [0.0, -0.5]]), np.array([[-0.5, 0.0], [3.0, 2.0]])]
)
def test_stabilise_leaves_a_spectral_radius_equal_to_the_bound_alone(A):
    """Triangular: the eigenvalues are the diagonal, exactly; rho = 2 = bound is within the bound."""
    assert max(abs(np.linalg.eigvals(A))) == 2.0
    S, method = stabilise(A, 2.0)
    assert S is A and method == ""
    S, method = stabilise(A, np.nextafter(2.0, 0.0))  # just inside: now it acts
    assert method == "eigenvalues"


def test_stabilise_uses_the_eigenvectors_up_to_the_condition_limit_included(rng, monkeypatch):
    """Only a V *worse* conditioned than EIGENVECTOR_CONDITION_MAX falls back to the whole matrix: with the
    limit set to cond(V) itself the eigenvalues are scaled, with the limit one ulp below it the whole A."""
    A = with_eigenvalues(rng, [12.0, -0.5, (0.2, 0.7)])
    cond_V = np.linalg.cond(np.linalg.eig(A)[1])
    module = sys.modules[stabilise.__module__]  # stages.identify.edmd (the package's edmd is the function)
    monkeypatch.setattr(module, "EIGENVECTOR_CONDITION_MAX", cond_V)
    S, method = stabilise(A, 10.0)
    assert method == "eigenvalues"
    mu = np.linalg.eigvals(S)
    for want, got in match([10.0, -0.5, 0.2 + 0.7j, 0.2 - 0.7j], mu):
        assert abs(got - want) <= 1e-12 * 10
    monkeypatch.setattr(module, "EIGENVECTOR_CONDITION_MAX", np.nextafter(cond_V, 0.0))
    S, method = stabilise(A, 10.0)
    assert method == "whole matrix"
    np.testing.assert_array_equal(S, A * (10.0 / max(abs(np.linalg.eigvals(A)))))


def poilc_design(*overrides):
    config, _ = load_config(None, ["designs=[poilc]", *overrides])
    case = prepare(config)
    return case, case.designs["poilc"]


def test_bad_model_stabilise_marks_the_model_and_keeps_previous_false(monkeypatch, rng):
    case, design = poilc_design("poilc.bad_model=stabilise", "poilc.max_spectral_radius=0.5")
    trial = simulate(case.plant, case.u0, case.x0, case.r, 0)
    fit = edmd([trial], design.lifting)
    assert fit.spectral_radius > 0.5  # the case study's fits have radius ~1
    model = design.identify([trial], None)
    assert not model.kept_previous and model.spectral_radius == fit.spectral_radius
    assert model.rejection.startswith(
        f"stabilised: spectral radius {fit.spectral_radius:.4g} > poilc.max_spectral_radius=0.5"
    )
    assert max(abs(np.linalg.eigvals(model.A))) == pytest.approx(0.5, rel=1e-10)
    assert model.B.tobytes() == fit.B.tobytes() and model.C.tobytes() == fit.C.tobytes()
    assert model.A.tobytes() == stabilise(fit.A, 0.5)[0].tobytes()
    design.design(model)  # a usable model

    # a badly conditioned or non-finite fit still fails, naming the reason
    strict = design.params.model_copy(update={"max_condition": 2.0})
    design.params = strict
    with pytest.raises(
        BadModelError,
        match=r"trial 0: .*condition number of \[X1; U\] .* \(poilc.bad_model=stabilise acts on the spectral radius only\)",
    ):
        design.identify([trial], None)
    bad = EdmdFit(A=np.full((12, 12), np.nan), B=fit.B, C=fit.C, spectral_radius=float("inf"), condition_number=1.0)
    monkeypatch.setattr("stages.laws.poilc.edmd", lambda *a, **k: bad)
    with pytest.raises(BadModelError, match="not finite"):
        design.identify([trial], None)


def test_stabilise_within_the_bound_is_the_fail_policy_bit_for_bit():
    assert case_models("poilc.bad_model=stabilise") == case_models()


# replay


@pytest.mark.slow
@pytest.mark.parametrize(
    "settings_",
    [["poilc.alpha=1e-3"], ["poilc.rank=8"], ["poilc.bad_model=stabilise", "poilc.max_spectral_radius=0.999"]],
)
def test_a_run_with_the_new_keys_replays_bit_for_bit(tmp_path, settings_):
    out = tmp_path / "run"
    sets = [a for s in ["designs=[poilc]", "trials=5", *settings_] for a in ("--set", s)]
    done = run_cli("run", *sets, "--out", out, "--log-only")
    assert done.returncode == 0, done.stderr
    replay = run_cli("replay", out)
    assert replay.returncode == 0, replay.stdout + replay.stderr
