"""The discounted Riccati equation (39): exact, iteration and scipy's DARE agree."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from stages.design import residual, solve_exact, solve_iteration
from stages.design.riccati import gain_from_P, scalar_riccati_root


def spd(rng, n, cond=10.0):
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return (Q * np.geomspace(1, cond, n)) @ Q.T


def dare(G, Q, R, gamma):
    n = G.shape[0]
    return scipy.linalg.solve_discrete_are(np.sqrt(gamma) * np.eye(n), -np.sqrt(gamma) * G, Q, gamma * R)


def ill_conditioned_G(rng, n, cond=1e6):
    U, _ = np.linalg.qr(rng.normal(size=(n, n)))
    V, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return (U * np.geomspace(1, 1 / cond, n)) @ V.T


CASES = ["random", "ill-conditioned", "lower-triangular", "rank-deficient", "wide"]


def make_case(kind, rng):
    n = 12
    if kind == "random":
        G = rng.normal(size=(n, n))
    elif kind == "ill-conditioned":
        G = ill_conditioned_G(rng, n)
    elif kind == "lower-triangular":
        G = np.tril(rng.normal(size=(n, n))) + np.eye(n)
    elif kind == "rank-deficient":
        G = rng.normal(size=(n, 4)) @ rng.normal(size=(4, n))
    else:  # more inputs than outputs
        G = rng.normal(size=(n, n + 5))
    return G, spd(rng, G.shape[0]), spd(rng, G.shape[1], cond=5.0)


@pytest.mark.parametrize("kind", CASES)
@pytest.mark.parametrize("gamma", [0.5, 0.99])
def test_exact_solves_the_equation_and_matches_dare(kind, gamma, rng):
    G, Q, R = make_case(kind, rng)
    sol = solve_exact(G, Q, R, gamma)
    assert sol.residual < 1e-10
    assert residual(sol.P, G, Q, R, gamma) == sol.residual
    np.testing.assert_allclose(sol.P, sol.P.T, atol=0)
    assert np.linalg.eigvalsh(sol.P)[0] > 0
    np.testing.assert_allclose(sol.L, gain_from_P(sol.P, G, R), rtol=1e-8, atol=1e-10 * np.abs(sol.L).max())
    if kind != "wide":  # scipy's DARE needs b of full column rank for a well-posed r-term
        P = dare(G, Q, R, gamma)
        np.testing.assert_allclose(sol.P, P, rtol=1e-7, atol=1e-8 * np.abs(P).max())


@pytest.mark.parametrize("kind", ["random", "lower-triangular", "rank-deficient"])
def test_iteration_converges_to_the_exact_solution(kind, rng):
    G, Q, R = make_case(kind, rng)
    exact = solve_exact(G, Q, R, 0.9)
    it = solve_iteration(G, Q, R, 0.9, tol=1e-13)
    assert it.converged and it.iterations > 1
    np.testing.assert_allclose(it.P, exact.P, rtol=1e-9, atol=1e-9 * np.abs(exact.P).max())
    np.testing.assert_allclose(it.L, exact.L, rtol=1e-8, atol=1e-9 * np.abs(exact.L).max())
    assert it.residual < 1e-10


def test_iteration_on_ill_conditioned_G_is_slow_but_agrees(rng):
    G = ill_conditioned_G(rng, 8, cond=1e3)
    Q, R = np.eye(8), 5 * np.eye(8)
    exact = solve_exact(G, Q, R, 0.99)
    it = solve_iteration(G, Q, R, 0.99, tol=1e-12)
    assert it.converged and it.iterations > 1000  # rate near gamma where G is weak (SPEC section 3)
    np.testing.assert_allclose(it.L, exact.L, rtol=1e-7, atol=1e-9)


def test_iteration_start_up_trap_is_avoided(rng):
    """From P^0 = 0, L^0 = 0, a literal reading (L^1 from P^0) gives L^1 = L^0 and stops at L = 0."""
    G, Q, R = make_case("random", rng)
    # the trap itself: eq. 40 with P^0 = 0 gives a zero gain
    assert not np.any(gain_from_P(np.zeros_like(Q), G, R))
    # our first iteration updates P before comparing: P^1 = Q and L^1 = (R + G'QG)^{-1} G'Q != 0
    first = solve_iteration(G, Q, R, 0.9, max_iterations=1)
    np.testing.assert_allclose(first.P, Q)
    np.testing.assert_allclose(first.L, gain_from_P(Q, G, R))
    assert not first.converged and np.abs(first.L).max() > 0.01
    # even with a huge tolerance the result is never the zero gain
    loose = solve_iteration(G, Q, R, 0.9, tol=0.5)
    assert np.abs(loose.L).max() > 0.01


def test_iteration_reports_non_convergence(rng):
    G, Q, R = make_case("ill-conditioned", rng)
    sol = solve_iteration(G, Q, R, 0.99, tol=1e-14, max_iterations=5)
    assert not sol.converged and sol.iterations == 5


def test_scalar_root_is_accurate_for_tiny_and_huge_singular_values():
    gamma = 0.99
    s = np.array([0.0, 1e-12, 1e-3, 0.1, 1.0, 10.0, 1e4, 1e8, 1e12])
    p = scalar_riccati_root(s, gamma)
    assert p[0] == pytest.approx(1 / (1 - gamma), rel=1e-15)
    b = (1 - gamma) - s**2
    # the quadratic, scaled by its largest term, vanishes
    q = s**2 * p**2 + b * p - 1
    scale = np.maximum.reduce([s**2 * p**2, np.abs(b * p), np.ones_like(p)])
    assert np.all(np.abs(q) / scale < 1e-14)
    assert np.all(p > 0) and np.all(np.isfinite(p))


def test_exact_handles_huge_G_from_an_unstable_model(rng):
    """An identified A with spectral radius > 1 gives Markov blocks ~1e9: the gain stays sane."""
    G = np.tril(rng.normal(size=(20, 20))) * np.geomspace(1, 1e9, 20)[:, None]
    sol = solve_exact(G, np.eye(20), 5 * np.eye(20), 0.99)
    assert np.all(np.isfinite(sol.L)) and np.all(np.isfinite(sol.P))
    s = np.linalg.svd(G, compute_uv=False)
    assert np.linalg.norm(sol.L, 2) <= 1 / np.sqrt(5) * 10  # gains are small where G is huge
    assert s[0] > 1e8
