"""The simulate stage: trajectories, the lifted Jacobian, divergence, user plants."""

from __future__ import annotations

import numpy as np
import pytest

from stages.errors import DivergenceError, ParameterError
from stages.simulate import (
    CaseStudyPlant,
    LinearPlant,
    Plant,
    lifted_jacobian,
    resolve_plant,
    resolve_reference,
    simulate,
)
from stages.simulate.plants import mimo_linear


class NoJacobianCaseStudy(Plant):
    """The case-study plant without its Jacobians: the stage must fall back to differences."""

    n, l, m = 2, 1, 1
    step = CaseStudyPlant.step
    output = CaseStudyPlant.output
    _C = CaseStudyPlant._C
    coupling = CaseStudyPlant.coupling


def test_case_study_trajectory_follows_the_equations(rng):
    plant, N = CaseStudyPlant(), 20
    u = rng.uniform(-0.5, 0.5, (N, 1))
    r = resolve_reference("case_study", N, 1)
    tr = simulate(plant, u, np.zeros(2), r, trial=3)
    x = np.zeros(2)
    for t in range(N):
        x = np.array([np.cos(x[0]) + 0.3 * x[0] * x[1], 0.4 * np.sin(x[0]) + np.cos(x[1]) + u[t, 0]])
        np.testing.assert_allclose(tr.x[t + 1], x, rtol=0, atol=0)
        assert tr.y[t, 0] == x[1]
    np.testing.assert_array_equal(tr.e, r - tr.y)
    assert tr.trial == 3 and tr.y0.shape == (1,)


def test_lifted_jacobian_matches_finite_differences_of_the_whole_trial(rng):
    plant, N = CaseStudyPlant(), 15
    u = rng.uniform(-0.5, 0.5, (N, 1))
    r = np.zeros((N, 1))
    tr = simulate(plant, u, np.zeros(2), r, 0)
    assert tr.jacobian_method == "analytic"
    h = 1e-6
    numeric = np.empty((N, N))
    for s in range(N):
        du = np.zeros((N, 1))
        du[s] = h
        numeric[:, s] = (simulate(plant, u + du, np.zeros(2), r, 0).y - simulate(plant, u - du, np.zeros(2), r, 0).y)[
            :, 0
        ] / (2 * h)
    np.testing.assert_allclose(tr.jacobian, numeric, atol=1e-7)
    assert not np.any(np.triu(tr.jacobian, 1))  # causal: y(t) depends on u(0..t-1)


def test_finite_difference_fallback_agrees_with_analytic(rng):
    u = rng.uniform(-0.5, 0.5, (12, 1))
    r = np.zeros((12, 1))
    analytic = simulate(CaseStudyPlant(), u, np.zeros(2), r, 0)
    fd = simulate(NoJacobianCaseStudy(), u, np.zeros(2), r, 0)
    assert fd.jacobian_method == "finite-difference"
    np.testing.assert_array_equal(fd.x, analytic.x)
    np.testing.assert_allclose(fd.jacobian, analytic.jacobian, atol=1e-8)


def test_linear_mimo_jacobian_is_the_true_lifted_matrix(rng):
    plant = mimo_linear()
    N = 6
    x = np.zeros((N + 1, plant.n))
    jac, _ = lifted_jacobian(plant, x, np.zeros((N, plant.l)))
    from stages.design import markov_blocks, toeplitz

    np.testing.assert_allclose(jac, toeplitz(markov_blocks(plant.A, plant.B, plant.C, N)), atol=1e-14)


def test_divergence_names_trial_and_first_bad_sample():
    plant = CaseStudyPlant()
    u = np.zeros((30, 1))
    u[7] = 1e9
    with pytest.raises(DivergenceError) as err:
        simulate(plant, u, np.zeros(2), np.zeros((30, 1)), trial=4, bound=1e6)
    assert err.value.trial == 4 and err.value.sample == 8
    assert "trial 4" in str(err.value) and "t=8" in str(err.value)


@pytest.mark.parametrize("bad, what", [(np.inf, "not finite"), (np.nan, "not finite"), (2e6, "exceeds the bound")])
@pytest.mark.parametrize("bound", [1e6, np.inf])
def test_divergence_is_caught_at_its_first_sample_whatever_the_bound(bad, what, bound):
    """A NaN or infinite state ends the trial even with an infinite bound; a large one only above the bound."""
    plant = LinearPlant([[1.0]], [[1.0]], [[1.0]])
    u = np.zeros((10, 1))
    u[3] = bad
    if bad == 2e6 and bound == np.inf:
        assert np.isfinite(simulate(plant, u, np.zeros(1), np.zeros((10, 1)), trial=0, bound=bound).y).all()
        return
    with pytest.raises(DivergenceError, match=what) as err:
        simulate(plant, u, np.zeros(1), np.zeros((10, 1)), trial=2, bound=bound)
    assert err.value.sample == 4


def test_user_plant_by_module_attribute():
    plant = resolve_plant("stages.simulate.plants:mimo_linear")
    assert (plant.n, plant.l, plant.m) == (4, 2, 2)
    with pytest.raises(ParameterError, match="plant.name"):
        resolve_plant("no_such_plant")
    with pytest.raises(ParameterError, match="importable"):
        resolve_plant("no.such.module:thing")
    with pytest.raises(ParameterError, match="step"):
        resolve_plant("tests.stages.test_simulate:NotAPlant")


class NotAPlant:
    n, l, m = 1, 1, 1


def test_reference_of_the_paper_and_its_long_version():
    r = resolve_reference("case_study", 50, 1)[:, 0]
    t = np.arange(1, 51)
    np.testing.assert_allclose(
        r, 0.8 * np.sin(2 * np.pi * t / 50) + 2 * np.sin(2 * np.pi * t / 25) + np.sin(2 * np.pi * t / 10)
    )
    long = resolve_reference("case_study", 2000, 1)[:, 0]
    np.testing.assert_allclose(long[39::40], r, atol=1e-12)  # same curve, 40 times denser
