"""The discounted Riccati equation (39): exact, iteration and scipy's DARE agree."""

from __future__ import annotations

import inspect
import re
import warnings

import numpy as np
import pytest
import scipy.linalg

from stages.design import SOLVERS, residual, riccati, solve, solve_exact, solve_iteration
from stages.design.riccati import gain_from_P, scalar_riccati_root
from stages.errors import ParameterError, ShapeError
from stages.laws.poilc import PoilcParams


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


CASES = ["random", "ill-conditioned", "lower-triangular", "rank-deficient", "wide", "tall"]
WEIGHTS = ["full", "diagonal", "diagonal Q, full R", "full Q, diagonal R"]


def diagonal_spd(rng, n, cond=10.0):
    return np.diag(rng.permutation(np.geomspace(1, cond, n)))


def make_case(kind, rng, weights="full"):
    n = 12
    if kind == "random":
        G = rng.normal(size=(n, n))
    elif kind == "ill-conditioned":
        G = ill_conditioned_G(rng, n)
    elif kind == "lower-triangular":
        G = np.tril(rng.normal(size=(n, n))) + np.eye(n)
    elif kind == "rank-deficient":
        G = rng.normal(size=(n, 4)) @ rng.normal(size=(4, n))
    elif kind == "wide":  # more inputs than outputs
        G = rng.normal(size=(n, n + 5))
    else:  # tall: more outputs than inputs, so U of the SVD does not span the output space
        G = rng.normal(size=(n + 5, n))
    Q = diagonal_spd(rng, G.shape[0]) if weights in ("diagonal", "diagonal Q, full R") else spd(rng, G.shape[0])
    R = (
        diagonal_spd(rng, G.shape[1], 5.0)
        if weights in ("diagonal", "full Q, diagonal R")
        else spd(rng, G.shape[1], cond=5.0)
    )
    return G, Q, R


@pytest.mark.parametrize("weights", WEIGHTS)
@pytest.mark.parametrize("kind", CASES)
@pytest.mark.parametrize("gamma", [0.5, 0.99])
def test_exact_solves_the_equation_and_matches_dare(kind, gamma, weights, rng):
    G, Q, R = make_case(kind, rng, weights)
    sol = solve_exact(G, Q, R, gamma)
    assert sol.iterations == 0 and sol.converged is True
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
    assert it.converged and it.iterations > 1000  # rate near gamma where G is weak (docs/decisions.md, "POILC's gain")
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


def closed_form_root(s, gamma):
    """Positive root of s^2 p^2 + ((1 - gamma) - s^2) p - 1 = 0 (eq. 39 per singular value), written out."""
    b = (1 - gamma) - s**2
    root = np.sqrt(b**2 + 4 * s**2)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(b >= 0, 2 / (b + root), (root - b) / (2 * s**2))


def test_exact_handles_huge_G_from_an_unstable_model(rng):
    """An identified A with spectral radius > 1 gives Markov blocks ~1e9: the gain stays right.

    With Q = I, R = r I and G / sqrt(r) = U S V^T, the closed form gives
    G L = U diag(s^2 p / (1 + s^2 p)) U^T, so I - G L = U diag(1 / (1 + s^2 p)) U^T:
    its singular values are 1 / (1 + s^2 p), tiny where G is huge, near 1 where it is weak.
    """
    n, r, gamma = 20, 5.0, 0.99
    G = np.tril(rng.normal(size=(n, n))) * np.geomspace(1, 1e9, n)[:, None]
    with warnings.catch_warnings():
        # silent: R + G^T P G (condition ~1e18) is not positive definite in floating point, and
        # the residual falls back to least squares instead of warning from a general solve
        warnings.simplefilter("error")
        sol = solve_exact(G, np.eye(n), r * np.eye(n), gamma)
    assert np.all(np.isfinite(sol.L)) and np.all(np.isfinite(sol.P))
    s = np.linalg.svd(G / np.sqrt(r), compute_uv=False)
    assert s[0] > 1e8 and s[-1] < 1e-3  # both regimes of the root are exercised
    expected = np.sort(1 / (1 + s**2 * closed_form_root(s, gamma)))
    found = np.sort(np.linalg.svd(np.eye(n) - G @ sol.L, compute_uv=False))
    np.testing.assert_allclose(found, expected, rtol=0, atol=1e-7)
    assert found[-1] <= 1 + 1e-12  # e_{k+1} = (I - G L) e_k never grows
    np.testing.assert_array_equal(sol.P, sol.P.T)


def test_scalar_root_is_silent_and_converts_integers():
    """s = 0 and huge s hit 0/0 and x/0 in the branch np.where discards: no warning; ints are floats."""
    s = [0, 1, 3, 2**32]  # as int64, s**2 = 2^64 would wrap around to 0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        p = scalar_riccati_root(s, 0.99)
        p_zero_and_huge = scalar_riccati_root(np.array([0.0, 1e12]), 0.5)
    np.testing.assert_array_equal(p, scalar_riccati_root(np.array(s, dtype=float), 0.99))
    assert p[-1] == pytest.approx(1.0, rel=1e-15)  # p -> 1 as s -> inf
    assert p_zero_and_huge[0] == 2.0 and p_zero_and_huge[1] == pytest.approx(1.0, rel=1e-15)


def test_zero_G_gives_zero_gain_and_the_undiscounted_sum_of_Q():
    """G = 0 (an identified B = 0): L = 0 and P = Q + gamma P, so P = Q / (1 - gamma), for both solvers.

    With gamma = 1/2 and Q = I the iterates P^j = 2 - 2^{1-j} are exact binary
    fractions; P^54 rounds to the fixed point P = 2 I, so even tol = 0 stops, at the
    first zero step (the stopping test is ``<=``): j = 55, with L = 0 throughout.
    """
    G, Q, R = np.zeros((3, 2)), np.eye(3), np.eye(2)
    exact = solve_exact(G, Q, R, 0.5)
    np.testing.assert_array_equal(exact.L, 0)
    np.testing.assert_allclose(exact.P, 2 * Q, rtol=1e-15)
    it = solve_iteration(G, Q, R, 0.5, tol=0.0)
    assert it.converged is True and it.iterations == 55
    np.testing.assert_array_equal(it.L, 0)
    np.testing.assert_array_equal(it.P, 2 * Q)
    assert it.residual == 0.0


def test_iteration_stops_at_the_first_iterate_that_meets_the_documented_test():
    """||L^j - L^{j-1}|| <= tol ||L^j|| and ||P^j - P^{j-1}|| <= tol ||P^j|| first hold at the returned j.

    A weak G and a small R make ||L|| ~ 60, so a test relative to ||L|| in any other way
    stops elsewhere (tol / ||L||: three iterations later).
    """
    rng = np.random.default_rng(0)
    n, tol = 6, 1e-8
    G, Q, R = 0.1 * (np.tril(rng.normal(size=(n, n))) + np.eye(n)), np.eye(n), 1e-4 * np.eye(n)
    sol = solve_iteration(G, Q, R, 0.9, tol=tol)
    assert sol.converged and np.linalg.norm(sol.L) > 10
    j = sol.iterations
    its = {i: solve_iteration(G, Q, R, 0.9, tol=tol, max_iterations=i) for i in (j - 2, j - 1)}
    assert not any(x.converged for x in its.values())
    np.testing.assert_array_equal(sol.L, solve_iteration(G, Q, R, 0.9, tol=tol, max_iterations=j).L)

    def meets(new, old):
        return np.linalg.norm(new.L - old.L) <= tol * np.linalg.norm(new.L) and np.linalg.norm(
            new.P - old.P
        ) <= tol * np.linalg.norm(new.P)

    assert meets(sol, its[j - 1]) and not meets(its[j - 1], its[j - 2])


def test_non_convergence_is_reported_as_false():
    G, Q, R = make_case("ill-conditioned", np.random.default_rng(2))
    sol = solve_iteration(G, Q, R, 0.99, tol=1e-14, max_iterations=3)
    assert sol.converged is False and sol.iterations == 3


def test_default_iteration_cap_is_reached_on_a_weak_G_with_gamma_near_one():
    """Where G is weak the rate is about gamma (docs/decisions.md, "POILC's gain"): G = 1e-6 and
    gamma = 0.9999 need about 138 000 iterations for tol = 1e-10, so the default cap of 100 000
    (``poilc.max_iterations``) ends the iteration unconverged (the only observable of the default; that
    ``solve`` has the same default and hands it on is checked by
    :func:`test_solve_dispatches_with_every_argument`)."""
    G, Q, R = np.array([[1e-6]]), np.eye(1), np.eye(1)
    cap = PoilcParams().max_iterations
    sol = solve_iteration(G, Q, R, 0.9999)
    assert sol.converged is False and sol.iterations == cap == 100_000


def test_solve_dispatches_with_every_argument():
    G, Q, R = make_case("lower-triangular", np.random.default_rng(3))
    default = solve(G, Q, R, 0.9)  # "exact" is the default solver (poilc.solver)
    exact = solve_exact(G, Q, R, 0.9)
    np.testing.assert_array_equal(default.L, exact.L)
    np.testing.assert_array_equal(default.P, exact.P)
    assert default.iterations == 0
    for tol, max_iterations in [(1e-6, 100_000), (1e-13, 7)]:
        via = solve(G, Q, R, 0.9, "iteration", tol, max_iterations)
        direct = solve_iteration(G, Q, R, 0.9, tol, max_iterations)
        assert (via.iterations, via.converged) == (direct.iterations, direct.converged)
        np.testing.assert_array_equal(via.L, direct.L)
        np.testing.assert_array_equal(via.P, direct.P)
    assert solve(G, Q, R, 0.9, "iteration", 1e-13, 7).iterations == 7
    # the defaults of solve are those of solve_iteration and of the poilc.* parameters
    via = solve(G, Q, R, 0.9, "iteration")
    direct = solve_iteration(G, Q, R, 0.9)
    np.testing.assert_array_equal(via.L, direct.L)
    params = PoilcParams()
    for name in ("tol", "max_iterations"):
        default = inspect.signature(solve).parameters[name].default
        assert default == inspect.signature(solve_iteration).parameters[name].default == getattr(params, name)
    assert inspect.signature(solve).parameters["solver"].default == params.solver == SOLVERS[0]
    with pytest.raises(ParameterError, match=r"^solver: expected one of \('exact', 'iteration'\), found 'Exact'$"):
        solve(G, Q, R, 0.9, "Exact")


@pytest.mark.parametrize("solver", SOLVERS)
def test_solve_hands_its_defaults_to_the_solver(solver, monkeypatch):
    """What ``solve`` passes on when called with the problem alone: the default tolerance and iteration
    cap (those of the ``poilc.*`` parameters) and ``with_residual=True``, as the call uses them (the
    signature could read one default and the body use another; the cap of 100 000 iterations takes
    seconds to reach)."""
    calls = []
    monkeypatch.setattr(riccati, f"solve_{solver}", lambda *args: calls.append(args) or "solution")
    G, Q, R = np.zeros((2, 2)), np.eye(2), np.eye(2)
    assert solve(G, Q, R, 0.9, solver) == "solution"
    (args,) = calls
    assert args[0] is G and args[1] is Q and args[2] is R and args[3] == 0.9
    params = PoilcParams()
    assert args[4:] == ((params.tol, params.max_iterations, True) if solver == "iteration" else (True,))
    assert (params.tol, params.max_iterations) == (1e-10, 100_000)


@pytest.mark.parametrize("solver", SOLVERS)
def test_without_the_residual_the_solution_is_the_same_and_the_residual_nan(solver):
    """``with_residual=False`` leaves out the residual (NaN) and nothing else: the same P, L and
    iterations bit for bit; by default the residual is computed, by the solver and through ``solve``."""
    G, Q, R = make_case("lower-triangular", np.random.default_rng(5))
    direct = solve_exact if solver == "exact" else solve_iteration
    full = direct(G, Q, R, 0.9)
    assert full.residual == residual(full.P, G, Q, R, 0.9) and full.residual < 1e-10
    for sol in (direct(G, Q, R, 0.9, with_residual=False), solve(G, Q, R, 0.9, solver, with_residual=False)):
        assert np.isnan(sol.residual)
        np.testing.assert_array_equal(sol.P, full.P)
        np.testing.assert_array_equal(sol.L, full.L)
        assert sol.iterations == full.iterations
    assert solve(G, Q, R, 0.9, solver).residual == full.residual


@pytest.mark.parametrize("weights", WEIGHTS)
def test_exact_returns_the_singular_values_of_H_and_their_roots(weights):
    """``s`` are the singular values of ``H = Q^{1/2} G R^{-1/2}`` (descending) and ``p`` the positive
    roots of the scalar equations at them; the iteration has neither."""
    G, Q, R = make_case("tall", np.random.default_rng(6), weights)
    Qh = scipy.linalg.sqrtm(Q).real
    Rih = np.linalg.inv(scipy.linalg.sqrtm(R).real)
    s = np.linalg.svd(Qh @ G @ Rih, compute_uv=False)
    sol = solve_exact(G, Q, R, 0.9)
    np.testing.assert_allclose(sol.s, s, rtol=1e-10, atol=0)
    np.testing.assert_allclose(sol.p, closed_form_root(s, 0.9), rtol=1e-10, atol=0)
    it = solve_iteration(G, Q, R, 0.9, max_iterations=1)
    assert it.s is None and it.p is None


def test_residual_solves_an_ill_conditioned_positive_definite_M_exactly_and_silently():
    """G = diag(1e9, 1): ``R + G^T P G`` is positive definite with condition ~4e17, beyond what the solve
    can vouch for (scipy warns), yet diagonal, so its solve is exact: the residual of the closed form's
    P is at rounding level, without a warning.  (A least-squares solve would drop the weak direction
    and give about 0.5.)"""
    G, Q, R, gamma = np.diag([1e9, 1.0]), np.eye(2), np.eye(2), 0.99
    sol = solve_exact(G, Q, R, gamma, with_residual=False)
    np.testing.assert_allclose(np.diag(sol.P), closed_form_root(np.array([1e9, 1.0]), gamma), rtol=1e-15)
    M = R + G.T @ sol.P @ G
    assert np.linalg.cond(M) > 1e17
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert residual(sol.P, G, Q, R, gamma) < 1e-14


def test_gain_refuses_a_P_for_which_the_solved_matrix_is_not_positive_definite():
    """Eq. 38's ``R + G^T P G`` is positive definite for every P >= 0 the iteration makes; it is solved by
    Cholesky, so an indefinite one is refused (``LinAlgError``, which the design reports as a
    ``RiccatiError``) instead of solved: here ``R + G^T P G = -I/2``."""
    G, R = np.eye(3), 0.5 * np.eye(3)
    with pytest.raises(np.linalg.LinAlgError):
        gain_from_P(-np.eye(3), G, R)
    np.testing.assert_allclose(gain_from_P(np.eye(3), G, R), np.eye(3) / 1.5, rtol=1e-15)


# shape checks: each wrong shape raises ShapeError (a ValueError) naming the argument


def shape_case():
    rng = np.random.default_rng(4)
    return {"G": rng.normal(size=(6, 4)), "Q": np.eye(6), "R": np.eye(4), "gamma": 0.9}


BAD_SHAPES = [
    ("G", np.ones(6), "(N*m, N*l)", "(6,)"),
    ("G", np.ones((6, 4, 1)), "(N*m, N*l)", "(6, 4, 1)"),
    ("Q", np.eye(5), "(6, 6)", "(5, 5)"),
    ("Q", np.ones((6, 5)), "(6, 6)", "(6, 5)"),
    ("Q", np.ones((5, 6)), "(6, 6)", "(5, 6)"),
    ("Q", np.ones(6), "(6, 6)", "(6,)"),
    ("R", np.eye(6), "(4, 4)", "(6, 6)"),
    ("R", np.ones((4, 3)), "(4, 4)", "(4, 3)"),
    ("R", np.ones((3, 4)), "(4, 4)", "(3, 4)"),
    ("gamma", np.array([0.9]), "()", "(1,)"),
    ("gamma", np.array([0.9, 0.9]), "()", "(2,)"),
]


def _message(name, expected, found):
    return "^" + re.escape(f"{name}: expected shape {expected}, found {found}") + "$"


@pytest.mark.parametrize("function", [solve_exact, solve_iteration, solve, "residual"])
@pytest.mark.parametrize("name, value, expected, found", BAD_SHAPES)
def test_raise_on_a_wrong_shape_naming_the_argument(function, name, value, expected, found):
    args = shape_case() | {name: value}
    with pytest.raises(ShapeError, match=_message(name, expected, found)) as info:
        if function == "residual":
            residual(np.eye(6), **args)
        elif function is solve:
            solve(**args, solver="iteration")
        else:
            function(**args)
    assert isinstance(info.value, ValueError)
    assert (info.value.name, info.value.found) == (name, np.shape(value))


@pytest.mark.parametrize("P, found", [(np.eye(4), "(4, 4)"), (np.ones((6, 5)), "(6, 5)"), (np.ones((5, 6)), "(5, 6)")])
def test_residual_raises_on_a_wrong_shape_of_P(P, found):
    with pytest.raises(ShapeError, match=_message("P", "(6, 6)", found)):
        residual(P, **shape_case())
