"""EDMD: exact recovery on linear plants (the pykoop-style oracle) and lifting properties."""

from __future__ import annotations

import dataclasses
import re
import warnings

import numpy as np
import pytest

from stages.artifacts import Trial
from stages.errors import ShapeError
from stages.identify import Lifting, edmd, pinv_svd
from stages.simulate import LinearPlant, simulate
from stages.simulate.plants import mimo_linear


def run_trials(plant, rng, count=1, N=50):
    r = np.zeros((N, plant.m))
    return [simulate(plant, rng.uniform(-1, 1, (N, plant.l)), rng.uniform(-1, 1, plant.n), r, k) for k in range(count)]


def test_identity_lifting_recovers_mimo_plant_exactly(rng):
    plant = mimo_linear()
    assert (plant.l, plant.m) == (2, 2)
    trials = run_trials(plant, rng)
    fit = edmd(trials, Lifting("state", plant.n, np.zeros((0, plant.n))))
    np.testing.assert_allclose(fit.A, plant.A, atol=1e-9, rtol=0)
    np.testing.assert_allclose(fit.B, plant.B, atol=1e-9, rtol=0)
    np.testing.assert_allclose(fit.C, plant.C, atol=1e-9, rtol=0)
    assert fit.spectral_radius == pytest.approx(max(abs(np.linalg.eigvals(plant.A))), abs=1e-9)


def test_tps_lifting_keeps_the_linear_state_rows_exact(rng):
    """With psi = [x; TPS(x)], the x-rows of [A B] of a linear plant are [A_true 0 B_true]."""
    plant = mimo_linear()
    lifting = Lifting("tps", plant.n, rng.uniform(-1, 1, (5, plant.n)))
    fit = edmd(run_trials(plant, rng, count=2), lifting)
    n = plant.n
    np.testing.assert_allclose(fit.A[:n, :n], plant.A, atol=1e-8)
    np.testing.assert_allclose(fit.A[:n, n:], 0, atol=1e-8)
    np.testing.assert_allclose(fit.B[:n], plant.B, atol=1e-8)
    np.testing.assert_allclose(fit.C[:, :n], plant.C, atol=1e-8)


def test_several_trials_are_stacked_not_chained(rng):
    """Pairs never straddle two trials: a fit on two trials equals the fit on their columns."""
    plant = LinearPlant([[0.5, 0.2], [0.0, 0.7]], [[1.0], [0.3]], [[1.0, 0.0]])
    trials = run_trials(plant, rng, count=2, N=3)  # too short alone: only the stack has full rank
    fit = edmd(trials, Lifting("state", 2, np.zeros((0, 2))))
    np.testing.assert_allclose(fit.A, plant.A, atol=1e-9)
    np.testing.assert_allclose(fit.B, plant.B, atol=1e-9)


def test_tps_is_zero_at_its_centres_and_matches_the_formula(rng):
    centers = rng.uniform(-1, 1, (4, 2))
    lifting = Lifting("tps", 2, centers, include_state=False)
    np.testing.assert_array_equal(np.diag(lifting(centers)), 0.0)
    x = rng.uniform(-2, 2, (7, 2))
    d = np.linalg.norm(x[:, None] - centers[None], axis=2)
    np.testing.assert_allclose(lifting(x), d**2 * np.log(d), rtol=1e-12)


def test_lifting_layout_and_sizes(rng):
    c = rng.uniform(-1, 1, (3, 2))
    x = rng.uniform(-1, 1, (5, 2))
    z = Lifting("gaussian", 2, c, sigma=0.5, constant=True)(x)
    assert z.shape == (5, 2 + 3 + 1)
    np.testing.assert_array_equal(z[:, :2], x)
    np.testing.assert_array_equal(z[:, -1], 1.0)
    np.testing.assert_allclose(z[:, 2], np.exp(-np.sum((x - c[0]) ** 2, axis=1) / (2 * 0.25)))
    # polynomial of degree 3 in 2 variables after the state: x1^2, x1x2, x2^2, then 4 cubics
    zp = Lifting("polynomial", 2, np.zeros((0, 2)), degree=3)(x)
    assert zp.shape == (5, 2 + 3 + 4)
    np.testing.assert_allclose(zp[:, 3], x[:, 0] * x[:, 1])


def test_pinv_matches_numpy_and_reports_condition(rng):
    M = rng.normal(size=(6, 20))
    inv, cond = pinv_svd(M)
    np.testing.assert_allclose(inv, np.linalg.pinv(M), atol=1e-12)
    assert cond == pytest.approx(np.linalg.cond(M))
    singular = np.vstack([M, M[:1]])
    _, cond = pinv_svd(singular)
    assert cond > 1e14


def hand_trial(x, u, y=None, y0=None, k=0):
    """A Trial of given states and inputs; outputs the state unless given (EDMD reads x, u, y0, y)."""
    x, u = np.asarray(x, float), np.asarray(u, float)
    y = x[1:] if y is None else np.asarray(y, float)
    y0 = x[0] if y0 is None else np.asarray(y0, float)
    N = len(u)
    z = np.zeros((N, 1))
    return Trial(
        trial=k,
        u=u,
        x=x,
        y0=y0,
        y=y,
        r=z,
        e=z,
        fx=np.zeros((N, 1, 1)),
        fu=np.zeros((N, 1, 1)),
        hx=np.zeros((N, 1, 1)),
        jacobian_method="analytic",
    )


def rotated(rng, singular_values, shape):
    U, _ = np.linalg.qr(rng.normal(size=(shape[0], shape[0])))
    V, _ = np.linalg.qr(rng.normal(size=(shape[1], shape[1])))
    k = len(singular_values)
    return (U[:, :k] * singular_values) @ V[:, :k].T


@pytest.mark.parametrize("scale", [1.0, 1e6, 1e-6])
def test_pinv_cut_off_is_relative_to_the_largest_singular_value(scale, rng):
    """s = scale * (1, 1e-3, 1e-5) and rcond = 1e-4: only the 1e-5 direction is dropped, at any scale."""
    M = rotated(rng, scale * np.array([1.0, 1e-3, 1e-5]), (5, 3))
    inv, cond = pinv_svd(M, rcond=1e-4)
    np.testing.assert_allclose(inv, np.linalg.pinv(M, rtol=1e-4), rtol=1e-9, atol=1e-9 * np.abs(inv).max())
    # rank 2: the kept directions are inverted, the dropped one is not
    assert np.linalg.matrix_rank(inv, tol=1e-3 / scale) == 2
    np.testing.assert_allclose(np.linalg.svd(inv, compute_uv=False)[:2], [1e3 / scale, 1 / scale], rtol=1e-9)
    assert cond == pytest.approx(1e5, rel=1e-6)


def test_pinv_drops_a_singular_value_equal_to_the_cut_off():
    """``s > rcond * s[0]`` is kept, as numpy's pinv does: s = (2, 1) with rcond = 1/2 keeps only 2."""
    inv, cond = pinv_svd(np.diag([2.0, 1.0]), rcond=0.5)
    np.testing.assert_array_equal(inv, np.diag([0.5, 0.0]))
    np.testing.assert_array_equal(inv, np.linalg.pinv(np.diag([2.0, 1.0]), rtol=0.5))
    assert cond == 2.0


@pytest.mark.parametrize("shape", [(3, 2), (2, 3), (1, 1), (0, 3), (3, 0)])
def test_pinv_of_a_zero_or_empty_matrix_is_zero_with_infinite_condition(shape):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        inv, cond = pinv_svd(np.zeros(shape))
    assert inv.shape == shape[::-1] and not np.any(inv)
    assert cond == float("inf")


def test_pinv_of_exactly_rank_deficient_and_of_vector_matrices():
    inv, cond = pinv_svd(np.array([[1.0, 0.0], [0.0, 0.0]]))  # s = (1, 0) exactly
    np.testing.assert_array_equal(inv, [[1.0, 0.0], [0.0, 0.0]])
    assert cond == float("inf")
    row = np.array([[3.0, 4.0]])  # one singular value, 5
    inv, cond = pinv_svd(row)
    np.testing.assert_allclose(inv, row.T / 25, rtol=1e-15)
    assert cond == 1.0
    inv, cond = pinv_svd(row.T)
    np.testing.assert_allclose(inv, row / 25, rtol=1e-15)
    assert cond == 1.0
    a, b = np.array([1.0, 2.0, 2.0]), np.array([3.0, 0.0, 4.0, 0.0])
    inv, _ = pinv_svd(np.outer(a, b))  # rank one: (a b^T)^+ = b a^T / (|a|^2 |b|^2)
    np.testing.assert_allclose(inv, np.outer(b, a) / (9 * 25), rtol=1e-12, atol=1e-16)


def test_edmd_uses_rcond_for_both_pseudo_inverses(rng):
    """A state direction excited at 1e-3 of the other: rcond = 1e-2 drops it from [X1; U]^+ and X1^+."""
    N = 40
    x = rng.normal(size=(N + 1, 2)) * [1.0, 1e-3]
    u = rng.normal(size=(N, 1))
    y = rng.normal(size=(N, 1))
    t = hand_trial(x, u, y=y, y0=rng.normal(size=1))
    lifting = Lifting("state", 2, np.zeros((0, 2)))
    fit = edmd([t], lifting, rcond=1e-2)
    X1, X2, U = x[:-1].T, x[1:].T, u.T
    Y = np.column_stack([t.y0[:, None], y[:-1].T])
    AB = X2 @ np.linalg.pinv(np.vstack([X1, U]), rtol=1e-2)
    np.testing.assert_allclose(np.hstack([fit.A, fit.B]), AB, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(fit.C, Y @ np.linalg.pinv(X1, rtol=1e-2), rtol=1e-9, atol=1e-12)
    # and the cut-off matters here: the default keeps the weak direction
    default = edmd([t], lifting)
    assert np.abs(default.C - fit.C).max() > 1e-3 and np.abs(default.A - fit.A).max() > 1e-3


def test_edmd_of_overflowing_data_is_silent_and_has_infinite_radius():
    """Data near the float limit: [A, B] overflows; no warning, A non-finite, spectral radius inf."""
    trials = [hand_trial([[1.0], [1e308]], [[1.0]]), hand_trial([[1.001], [-1e308]], [[1.0]])]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fit = edmd(trials, Lifting("state", 1, np.zeros((0, 1))))
    assert not np.all(np.isfinite(fit.A)) and fit.spectral_radius == float("inf")
    assert np.isfinite(fit.condition_number)


# shape checks: each wrong shape raises ShapeError (a ValueError) naming the argument


def _message(name, expected, found):
    return "^" + re.escape(f"{name}: expected shape {expected}, found {found}") + "$"


@pytest.mark.parametrize("M", [np.ones(3), np.ones((2, 2, 2)), np.float64(1.0)])
def test_pinv_raises_on_a_non_matrix(M):
    with pytest.raises(ShapeError, match=_message("M", "(p, q)", np.shape(M))) as info:
        pinv_svd(M)
    assert isinstance(info.value, ValueError)


def _good_trials():
    # n = 2 states, l = 1 input, m = 1 output; N = 3 and N = 4 samples
    return [
        hand_trial(np.ones((4, 2)), np.ones((3, 1)), y=np.ones((3, 1)), y0=np.ones(1)),
        hand_trial(np.ones((5, 2)), np.ones((4, 1)), y=np.ones((4, 1)), y0=np.ones(1), k=1),
    ]


@pytest.mark.parametrize(
    "index, field, value, name, expected",
    [
        (0, "u", np.ones(3), "trials[0].u", "(N, l)"),
        (1, "u", np.ones((4, 2)), "trials[1].u", "(N, 1)"),
        (1, "u", np.ones((4, 1, 1)), "trials[1].u", "(N, 1)"),
        (0, "x", np.ones((3, 2)), "trials[0].x", "(4, 2)"),
        (1, "x", np.ones((5, 3)), "trials[1].x", "(5, 2)"),
        (1, "x", np.ones(5), "trials[1].x", "(5, 2)"),
        (1, "y", np.ones((5, 1)), "trials[1].y", "(4, 1)"),
        (1, "y", np.ones((4, 2)), "trials[1].y", "(4, 1)"),
        (0, "y0", np.ones((1, 1)), "trials[0].y0", "(m,)"),
        (1, "y0", np.ones(2), "trials[1].y0", "(1,)"),
    ],
)
def test_edmd_raises_on_a_wrong_shape_naming_the_trial_and_field(index, field, value, name, expected):
    trials = _good_trials()
    edmd(trials, Lifting("state", 2, np.zeros((0, 2))))  # the good ones fit
    trials[index] = dataclasses.replace(trials[index], **{field: value})
    with pytest.raises(ShapeError, match=_message(name, expected, np.shape(value))):
        edmd(trials, Lifting("state", 2, np.zeros((0, 2))))


def test_edmd_raises_on_no_trials():
    with pytest.raises(ShapeError, match=r"^trials: expected shape \(k,\) with k >= 1, found \(0,\)$"):
        edmd([], Lifting("state", 2, np.zeros((0, 2))))
