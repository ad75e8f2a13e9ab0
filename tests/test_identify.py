"""EDMD: exact recovery on linear plants (the pykoop-style oracle) and lifting properties."""

from __future__ import annotations

import numpy as np
import pytest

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
