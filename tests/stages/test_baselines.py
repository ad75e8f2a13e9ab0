"""DDOILC and DDPILC (paper eqs. 60-68; docs/decisions.md, "The baselines"): estimators against true plants,
resets, the trap."""

from __future__ import annotations

from itertools import pairwise

import numpy as np
import pytest

from pipeline.config import load_config
from pipeline.errors import ConfigError
from pipeline.execution.case import prepare
from stages.artifacts import Trial
from stages.design import markov_blocks, toeplitz
from stages.identify.estimators import reset_mask
from stages.laws.ddoilc import Ddoilc, DdoilcParams
from stages.laws.ddpilc import Ddpilc, DdpilcParams
from stages.simulate import LinearPlant, simulate


def run_design(name, *overrides, trials=50, seed=0):
    config, _ = load_config(None, [f"designs=[{name}]", f"seed={seed}", *overrides])
    case = prepare(config)
    design = case.designs[name]
    u, model, history, rmse, models = case.u0, None, [], [], []
    for k in range(trials):
        trial = simulate(case.plant, u, case.x0, case.r, k)
        history = (history + [trial])[-2:]
        model = design.identify(history, model)
        models.append(model)
        u = design.update(trial, design.design(model)).u
        rmse.append(float(np.sqrt(np.mean(trial.e**2))))
    return np.array(rmse), models


PLANT = LinearPlant([[0.3]], [[1.0]], [[1.0]])  # Markov parameters 1, 0.3, 0.09, ...


def excited_trials(rng, count, N):
    """Trials of PLANT driven by independent random inputs: persistently exciting differences."""
    return [simulate(PLANT, rng.normal(size=(N, 1)), np.zeros(1), np.zeros((N, 1)), k) for k in range(count)]


def test_ddoilc_estimate_approaches_the_true_lifted_matrix(rng):
    N = 8
    design = Ddoilc(DdoilcParams(eta=1.0), N)
    truth = toeplitz(markov_blocks(PLANT.A, PLANT.B, PLANT.C, N))
    model = None
    trials = excited_trials(rng, 400, N)
    first_error = None
    for a, b in pairwise(trials):
        model = design.identify([a, b], model)
        first_error = first_error or np.linalg.norm(model.Phi - truth)
    assert model.estimated and not model.reset.any()
    assert np.linalg.norm(model.Phi - truth) < 1e-6 < first_error
    np.testing.assert_array_equal(np.triu(model.Phi, 1), 0)


def test_ddpilc_estimate_approaches_the_true_direct_gain(rng):
    """From G_0 = 0.3, away from the truth CB = 1 (same sign: no reset), the estimate moves to CB."""
    N = 10
    CB = (PLANT.C @ PLANT.B).item()
    G0 = 0.3
    design = Ddpilc(DdpilcParams(eta=0.05, G0=G0), N, np.eye(3)[0])
    model = None
    trials = excited_trials(rng, 1500, N)
    estimates = []
    for a, b in pairwise(trials):
        model = design.identify([a, b], model)
        estimates.append(model.G)
    assert model.estimated and not model.reset.any()
    late = np.mean(estimates[-500:], axis=0)  # the other Markov terms act as noise: average
    assert abs(np.mean(late) - CB) < 0.05 and np.max(np.abs(late - CB)) < 0.15
    # it started near G_0, not at the truth, and closed more than 90 % of the gap
    assert np.max(np.abs(estimates[0] - G0)) < 0.1
    assert abs(np.mean(late) - CB) < 0.1 * abs(G0 - CB)


@pytest.mark.parametrize(
    "lead, lead0, data, expected",
    [
        ([0.5], [1.0], [1.0], False),  # healthy: no reset
        ([1e-5], [1.0], [1.0], True),  # |lead| <= eps
        ([1e-4], [1.0], [1.0], True),  # boundary counts
        ([-0.5], [1.0], [1.0], True),  # sign change
        ([-0.5], [-1.0], [1.0], False),  # negative, as initially: fine
        ([0.5], [1.0], [1e-5], True),  # no excitation
        ([0.5], [1.0], [2e-4], False),
    ],
)
def test_each_reset_condition_fires_when_it_should_and_only_then(lead, lead0, data, expected):
    assert reset_mask(np.array(lead), np.array(lead0), np.array(data), 1e-4)[0] == expected


def _trial(k, u, y):
    N = len(u)
    z = np.zeros((N, 1))
    return Trial(
        trial=k,
        u=np.asarray(u, float)[:, None],
        x=np.zeros((N + 1, 1)),
        y0=np.zeros(1),
        y=np.asarray(y, float)[:, None],
        r=z,
        e=z,
        fx=np.zeros((N, 1, 1)),
        fu=np.zeros((N, 1, 1)),
        hx=np.zeros((N, 1, 1)),
        jacobian_method="analytic",
    )


def test_ddoilc_resets_exactly_the_rows_that_meet_a_condition():
    design = Ddoilc(DdoilcParams(eta=1.0, mu=1e-9), 3)
    m0 = design.identify([_trial(0, [0, 0, 0], [0, 0, 0])], None)
    assert not m0.estimated and np.array_equal(m0.Phi, np.eye(3))
    # du = (1, 0, 0): row 0 sees dy(1) = -1 -> diagonal turns negative -> reset;
    # rows 1, 2 have ||DeltaU|| = 1, their diagonals stay 1 since du(1) = du(2) = 0 (no reset)
    m1 = design.identify([_trial(0, [0, 0, 0], [0, 0, 0]), _trial(1, [1, 0, 0], [-1, 0.5, 0.2])], m0)
    assert m1.reset.tolist() == [True, False, False]
    np.testing.assert_array_equal(m1.Phi[0], [1, 0, 0])
    np.testing.assert_allclose(m1.Phi[1], [0.5, 1, 0], atol=1e-8)
    # no input change at all: every row resets (||DeltaU(t)|| = 0)
    m2 = design.identify([_trial(1, [1, 0, 0], [0, 0, 0]), _trial(2, [1, 0, 0], [0, 0, 0])], m1)
    assert m2.reset.all() and np.array_equal(m2.Phi, np.eye(3))


def test_ddpilc_resets_exactly_the_steps_that_meet_a_condition():
    design = Ddpilc(DdpilcParams(eta=1.0, mu=1e-9), 3, np.eye(3)[0])
    a = _trial(0, [0, 0, 0], [0, 0, 0])
    m0 = design.identify([a], None)
    assert not m0.estimated and np.array_equal(m0.G, np.ones(3))
    b = _trial(1, [1, 1, 0], [-2, 0.5, 0])  # t=0: G -> -2 (sign), t=1: G -> 0.5 (kept), t=2: du = 0
    m1 = design.identify([a, b], m0)
    assert m1.reset.tolist() == [True, False, True]
    np.testing.assert_allclose(m1.G, [1, 0.5, 1], atol=1e-8)


def test_ddpilc_trap_only_predicting_with_zero_gamma0_hardly_learns():
    variants = {
        "default": [],
        "predictor first": ["ddpilc.first=predictor"],
        "zero Gamma0": ["ddpilc.Gamma0=zero"],
        "trap": ["ddpilc.first=predictor", "ddpilc.Gamma0=zero"],
    }
    final = {name: run_design("ddpilc", *o, trials=51)[0] for name, o in variants.items()}
    for name, rmse in final.items():
        if name == "trap":
            assert rmse[50] > 0.8 * rmse[0], name  # G^m ~ 0: almost no learning
        else:
            assert rmse[50] < 0.05 * rmse[0], name


def test_predictor_horizon_with_persistence_repeats_the_estimate():
    _, models = run_design("ddpilc", trials=3)
    m = models[-1]
    assert m.Gm.shape == (50, 2)
    np.testing.assert_array_equal(m.Gm[:, 0], m.G)  # first entry from the estimator
    np.testing.assert_allclose(m.Gm[:, 1], m.G, atol=0.05)  # persistence predicts "no change"


@pytest.mark.parametrize("name", ["ddoilc", "ddpilc"])
def test_baselines_refuse_mimo_plants(name):
    with pytest.raises(ConfigError, match=rf"plant.name.*{name}.*l=2 inputs and m=2 outputs"):
        prepare(load_config(None, [f"designs=[{name}]", "plant.name=mimo_linear"])[0])


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_four_way_comparison_on_the_case_study(seed):
    curves = {name: run_design(name, trials=30, seed=seed)[0] for name in ("poilc", "ptype", "ddoilc", "ddpilc")}
    for name, rmse in curves.items():
        assert rmse[-1] < rmse[0], name
    others = np.min([curves[n] for n in ("ptype", "ddoilc", "ddpilc")], axis=0)
    assert np.all(curves["poilc"][5:] < others[5:])


def test_paper_names_are_the_parameter_keys(tmp_path):
    config, _ = load_config(None, ["ddoilc.lambda=2.5"])
    assert config.ddoilc.lam == 2.5
    assert config.model_dump(mode="json", by_alias=True)["ddoilc"]["lambda"] == 2.5
    with pytest.raises(ConfigError, match="ddoilc.lam"):
        load_config(None, ["ddoilc.lam=2.5"])
    with pytest.raises(ConfigError, match="ddoilc.eta"):
        load_config(None, ["ddoilc.eta=2.5"])
    with pytest.raises(ConfigError, match="ddpilc.Gamma0"):
        prepare(load_config(None, ["designs=[ddpilc]", "ddpilc.Gamma0=[1, 0]"])[0])
