"""POILC end to end on linear plants, where the lifting is exact."""

from __future__ import annotations

from itertools import pairwise

import numpy as np
import pytest

from pipeline.config import load_config
from pipeline.execution.case import prepare
from stages.design import toeplitz
from stages.errors import BadModelError
from stages.simulate import simulate
from tests.helpers import poilc_trials


@pytest.mark.parametrize(
    "plant, R",
    [("mimo_linear", 5.0), ("mass_spring_damper", 1e-6)],  # the spring's G is ~1e-4: weight R to match
)
def test_exact_lifting_gives_monotone_convergence(plant, R):
    case, out = poilc_trials(f"plant.name={plant}", "N=30", f"poilc.R={R}")
    norms = np.array([np.linalg.norm(t.e) for t, _, _ in out])
    assert np.all(np.diff(norms) <= 1e-12 * norms[0]), norms
    assert norms[-1] < 0.5 * norms[0]
    for trial, _model, gain in out:
        # the identified model is the plant, so G_k is the plant's lifted Jacobian ...
        G = toeplitz(gain.markov)
        np.testing.assert_allclose(G, trial.jacobian, atol=1e-8 * np.abs(trial.jacobian).max())
        # ... and the error evolves exactly as e_{k+1} = (I - G L) e_k
    for (t0, _, g0), (t1, _, _) in pairwise(out):
        G = toeplitz(g0.markov)
        predicted = t0.e.reshape(-1) - G @ (g0.L @ t0.e.reshape(-1))
        np.testing.assert_allclose(t1.e.reshape(-1), predicted, atol=1e-8)


@pytest.mark.slow
def test_case_study_with_defaults_learns():
    case, out = poilc_trials("poilc.lifting.basis=tps", trials=25)
    rmse = [np.sqrt(np.mean(t.e**2)) for t, _, _ in out]
    assert rmse[-1] < 0.05 * rmse[0]
    assert all(g.residual < 1e-10 for _, _, g in out)


def test_bad_model_policy_fail_names_trial_and_limit():
    with pytest.raises(BadModelError, match=r"trial 0: .*poilc.max_spectral_radius=0.5"):
        poilc_trials("poilc.lifting.basis=tps", "poilc.max_spectral_radius=0.5", trials=1)


def test_keep_previous_reuses_the_last_accepted_model():
    config, _ = load_config(None, ["designs=[poilc]"])
    case = prepare(config)
    design = case.designs["poilc"]
    t0 = simulate(case.plant, case.u0, case.x0, case.r, 0)
    m0 = design.identify([t0], None)
    strict = design.params.model_copy(update={"max_condition": 2.0, "bad_model": "keep_previous"})
    design.params = strict
    t1 = simulate(case.plant, design.update(t0, design.design(m0)).u, case.x0, case.r, 1)
    m1 = design.identify([t1], m0)
    assert m1.kept_previous and "max_condition" in m1.rejection and m1.trial == 1
    np.testing.assert_array_equal(m1.A, m0.A)
    with pytest.raises(BadModelError, match="no previous model"):
        design.identify([t1], None)
