"""POILC on delay coordinates (``poilc.lifting.delays``): outputs and inputs only."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from pipeline.config import load_config
from pipeline.errors import ConfigError
from pipeline.execution.case import prepare
from pipeline.seeds import Streams
from stages.artifacts import Trial
from stages.design import toeplitz
from stages.errors import ParameterError
from stages.identify import Lifting, edmd
from stages.identify.delays import delay_size, delay_trial, delay_vectors
from stages.laws import Setup
from stages.laws.base import Dims
from stages.laws.poilc import SPEC, KoopmanModel, LiftingParams, PoilcParams, build, footprint
from stages.measure import measured_trial
from stages.simulate import LinearPlant, simulate
from tests.helpers import ROOT, run_cli


def small_trial(N=4, l=2, m=1) -> Trial:  # noqa: E741
    """A trial whose entries name themselves: y(t) = 10 t + channel, u(t) = 100 + 10 t + channel."""
    y = np.array([[10.0 * t + c for c in range(m)] for t in range(N + 1)])
    u = np.array([[100.0 + 10 * t + c for c in range(l)] for t in range(N)])
    return measured_trial(0, u, y, np.zeros((N + 1, 0)), np.zeros((N, m)))


def setup_for(n: int, l: int, m: int, N: int, seed: int = 0) -> Setup:  # noqa: E741
    return Setup(N=N, n=n, l=l, m=m, x0=np.zeros(n), rng=Streams(seed), load_array=lambda key, path: np.load(path))


def run_poilc(design, plant, u, x0, r, trials, hide_state=False):
    """``trials`` POILC iterations on ``plant``; with ``hide_state`` the design sees measured trials with no state."""
    model, out, history = None, [], []
    for k in range(trials):
        trial = simulate(plant, u, x0, r, k)
        if hide_state:
            y = np.vstack([trial.y0[None, :], trial.y])
            trial = measured_trial(k, trial.u, y, np.zeros((trial.u.shape[0] + 1, 0)), trial.r)
        history.append(trial)
        model = design.identify(history, model)
        gain = design.design(model)
        out.append((trial, model, gain))
        u = design.update(trial, gain).u
    return out


# --- the delay vector ----------------------------------------------------------------------------


def test_delay_vector_entry_by_entry_with_the_at_rest_history():
    trial = small_trial(N=4, l=2, m=1)  # y(t) = 10 t, u(t) = (100 + 10 t, 101 + 10 t)
    Z = delay_vectors(trial, 3)
    assert Z.shape == (5, delay_size(3, 2, 1)) == (5, 3 * 1 + 2 * 2)
    # [y(t), y(t-1), y(t-2), u(t-1) (2 channels), u(t-2) (2 channels)]; y(-j) = y(0) = 0, u(-j) = 0
    expected = [
        [0, 0, 0, 0, 0, 0, 0],  # t = 0: all history at rest
        [10, 0, 0, 100, 101, 0, 0],  # t = 1 < d - 1: y(-1) = y(0), u(-1) = 0
        [20, 10, 0, 110, 111, 100, 101],  # t = 2 = d - 1: the first full window
        [30, 20, 10, 120, 121, 110, 111],
        [40, 30, 20, 130, 131, 120, 121],  # t = N: needs u up to u(N-1) only
    ]
    np.testing.assert_array_equal(Z, expected)


def test_delay_vector_holds_y0_not_zero_before_the_start_and_handles_d_beyond_N():
    y = np.array([[5.0, -1.0], [6.0, -2.0], [7.0, -3.0]])  # m = 2, N = 2
    u = np.array([[1.0], [2.0]])
    trial = measured_trial(0, u, y, np.zeros((3, 0)), np.zeros((2, 2)))
    np.testing.assert_array_equal(delay_vectors(trial, 1), y)  # d = 1: y(t) alone
    Z = delay_vectors(trial, 4)  # d = 4 > N: every row has padded entries
    assert Z.shape == (3, 4 * 2 + 3 * 1)
    np.testing.assert_array_equal(Z[0], [5, -1, 5, -1, 5, -1, 5, -1, 0, 0, 0])
    np.testing.assert_array_equal(Z[1], [6, -2, 5, -1, 5, -1, 5, -1, 1, 0, 0])
    np.testing.assert_array_equal(Z[2], [7, -3, 6, -2, 5, -1, 5, -1, 2, 1, 0])
    view = delay_trial(trial, 4)
    np.testing.assert_array_equal(view.x, Z)
    for name in ("u", "y0", "y", "r", "e"):
        assert getattr(view, name).tobytes() == getattr(trial, name).tobytes()


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2"])
def test_delays_must_be_a_positive_integer_or_null(bad):
    with pytest.raises(ConfigError, match=r"poilc\.lifting\.delays"):
        load_config(None, ["designs=[poilc]", f"poilc.lifting.delays={bad if not isinstance(bad, str) else repr(bad)}"])
    assert load_config(None, ["poilc.lifting.delays=null"])[0].poilc.lifting.delays is None
    assert load_config(None, ["poilc.lifting.delays=3"])[0].poilc.lifting.delays == 3


# --- delays: null is the state lifting of before, bit for bit ------------------------------------


@pytest.mark.parametrize("basis", ["tps", "gaussian", "polynomial", "state"])
def test_null_delays_is_the_state_lifting_bit_for_bit(tmp_path, basis):
    text = (ROOT / "params.yaml").read_text()
    without = "".join(line for line in text.splitlines(keepends=True) if not line.lstrip().startswith("delays:"))
    assert without != text
    (tmp_path / "old.yaml").write_text(without)
    sets = ["designs=[poilc]", f"poilc.lifting.basis={basis}", "poilc.window=all"]
    runs = []
    for params in (None, tmp_path / "old.yaml"):
        config, _ = load_config(params, sets)
        assert config.poilc.lifting.delays is None
        case = prepare(config)
        runs.append(run_poilc(case.designs["poilc"], case.plant, case.u0, case.x0, case.r, trials=4))
    # ... and the same as EDMD on the state x with the centres drawn as before the key existed
    lp = config.poilc.lifting
    radial = basis in ("tps", "gaussian")
    centers = (
        Streams(config.seed)("poilc.centers").uniform(lp.centers_low, lp.centers_high, (lp.n_centers, 2))
        if radial
        else np.zeros((0, 2))
    )
    lifting = Lifting(basis, 2, centers, sigma=lp.sigma, degree=lp.degree)
    trials = [t for t, _, _ in runs[0]]
    for k, ((_, m0, g0), (_, m1, g1)) in enumerate(zip(*runs, strict=True)):
        assert m0 == m1 and g0 == g1
        fit = edmd(trials[: k + 1], lifting)
        for name in ("A", "B", "C"):
            assert getattr(m0, name).tobytes() == getattr(fit, name).tobytes(), name
        assert m0.z0.tobytes() == lifting(trials[k].x[0])[0].tobytes()
        assert m0.centers.tobytes() == centers.tobytes()


# --- the exact linear oracle ---------------------------------------------------------------------


def second_order_plant() -> LinearPlant:
    return LinearPlant([[1.2, -0.5], [1.0, 0.0]], [[1.0], [0.0]], [[0.4, 0.3]])  # poles 0.6 +- 0.37i


def test_delays_give_the_exact_arx_model_of_a_second_order_linear_plant(rng):
    """y(t+1) = -a1 y(t) - a2 y(t-1) + b1 u(t) + b2 u(t-1) exactly; from x(0) = 0 at rest, also at t = 0."""
    plant, N = second_order_plant(), 60
    params = PoilcParams(lifting=LiftingParams(basis="state", delays=2))
    design = build(params, setup_for(n=0, l=1, m=1, N=N))
    x0, r = np.zeros(2), np.zeros((N, 1))
    trial = simulate(plant, rng.uniform(-1, 1, (N, 1)), x0, r, 0)
    model = design.identify([trial], None)
    gain = design.design(model)
    # the model is the ARX form in z = [y(t), y(t-1), u(t-1)]
    a1, a2 = np.poly(plant.A)[1:]
    CB, CAB = (plant.C @ plant.B)[0, 0], (plant.C @ plant.A @ plant.B)[0, 0]
    b1, b2 = CB, CAB + a1 * CB
    np.testing.assert_allclose(model.A, [[-a1, -a2, b2], [1, 0, 0], [0, 0, 0]], atol=1e-9)
    np.testing.assert_allclose(model.B, [[b1], [0], [1]], atol=1e-9)
    np.testing.assert_allclose(model.C, [[1, 0, 0]], atol=1e-9)
    np.testing.assert_array_equal(model.z0, [0, 0, 0])
    # ... so it predicts a fresh input's output, and its lifted model is the plant's Jacobian
    u_new = rng.uniform(-2, 2, (N, 1))
    fresh = simulate(plant, u_new, x0, r, 1)
    predicted = SPEC.predict(model, gain, trial, u_new)
    np.testing.assert_allclose(predicted, fresh.y, atol=1e-9 * np.abs(fresh.y).max())
    np.testing.assert_allclose(toeplitz(gain.markov), trial.jacobian, atol=1e-9)


def test_one_delay_is_not_enough_for_a_second_order_plant(rng):
    """The oracle is not trivially met: with d = 1 (y(t) alone) the same fit mispredicts."""
    plant, N = second_order_plant(), 60
    design = build(PoilcParams(lifting=LiftingParams(basis="state", delays=1)), setup_for(n=0, l=1, m=1, N=N))
    r = np.zeros((N, 1))
    trial = simulate(plant, rng.uniform(-1, 1, (N, 1)), np.zeros(2), r, 0)
    model = design.identify([trial], None)
    u_new = rng.uniform(-2, 2, (N, 1))
    fresh = simulate(plant, u_new, np.zeros(2), r, 1)
    error = np.abs(SPEC.predict(model, design.design(model), trial, u_new) - fresh.y).max()
    assert error > 1e-2 * np.abs(fresh.y).max()


# --- plants without a measured state -------------------------------------------------------------


def test_no_measured_state_works_with_delays_and_never_reads_x():
    """POILC with delays on measured trials with no state (n = 0) equals it on the simulated trials."""
    config, _ = load_config(None, ["designs=[poilc]", "poilc.lifting.delays=2"])
    case = prepare(config)
    full = run_poilc(case.designs["poilc"], case.plant, case.u0, case.x0, case.r, trials=5)
    hidden_design = build(config.poilc, setup_for(n=0, l=1, m=1, N=config.N, seed=config.seed))
    hidden = run_poilc(hidden_design, case.plant, case.u0, case.x0, case.r, trials=5, hide_state=True)
    for (_t0, m0, g0), (t1, m1, g1) in zip(full, hidden, strict=True):
        assert t1.x.shape == (config.N + 1, 0)
        assert m0 == m1 and g0 == g1
        assert m0.centers.shape == (10, delay_size(2, 1, 1))
    assert np.sqrt(np.mean(hidden[-1][0].e ** 2)) < 0.5 * np.sqrt(np.mean(hidden[0][0].e ** 2))


def test_no_measured_state_without_delays_is_refused_naming_the_key():
    with pytest.raises(ParameterError, match=r"poilc\.lifting\.delays.*no measured state") as info:
        build(PoilcParams(), setup_for(n=0, l=1, m=1, N=10))
    assert info.value.key == "poilc.lifting.delays"


def test_centers_file_has_the_delay_vector_s_columns(tmp_path):
    params = PoilcParams(lifting=LiftingParams(delays=2, centers_file=str(tmp_path / "c.npy")))
    np.save(tmp_path / "c.npy", np.zeros((4, 2)))  # the state's n = 2 columns: wrong with delays
    with pytest.raises(ParameterError, match=r"shape \(n_centers, 3\)"):
        build(params, setup_for(n=2, l=1, m=1, N=10))
    np.save(tmp_path / "c.npy", np.ones((4, 3)))
    design = build(params, setup_for(n=2, l=1, m=1, N=10))
    assert design.lifting.n == 3 and design.lifting.centers.shape == (4, 3)


def test_footprint_uses_the_delay_vector_s_length():
    dims = Dims(N=50, n=0, l=2, m=3, trials=10)
    lp = LiftingParams(delays=4, n_centers=7)  # z has 4*3 + 3*2 = 18 entries
    parts = {what: (keys, size) for keys, what, size in footprint(PoilcParams(lifting=lp), dims)}
    keys, data = parts["the lifted data X1, X2, [X1; U] of the window and A_k"]
    assert "poilc.lifting.delays" in keys
    assert data == 3 * (18 + 7) * 50 + (18 + 7) ** 2
    assert parts["the squared distances to the centres, (N+1) x n_centers x n"][1] == 51 * 7 * 18
    # without delays, n = 0: only the centres count (and the build then refuses the plant)
    parts = {what: size for _, what, size in footprint(PoilcParams(lifting=LiftingParams(n_centers=7)), dims)}
    assert parts["the squared distances to the centres, (N+1) x n_centers x n"] == 0


def test_a_huge_delay_count_is_refused_by_the_memory_check_before_anything_is_allocated():
    config, _ = load_config(None, ["designs=[poilc]", "poilc.lifting.delays=100000000000"])
    with pytest.raises(ConfigError, match=r"poilc\.lifting\.delays = 100000000000.*memory"):
        prepare(config)


# --- end to end ----------------------------------------------------------------------------------


@pytest.mark.slow
def test_run_with_delays_then_replay_is_bit_identical(tmp_path):
    out = tmp_path / "run"
    cmd = [
        sys.executable,
        "-m",
        "pipeline",
        "run",
        "--set",
        "designs=[poilc]",
        "--set",
        "trials=20",
        "--set",
        "poilc.lifting.delays=2",
        "--out",
        str(out),
        "--no-figures",
        "--no-view",
    ]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    replay = run_cli("replay", out)
    assert replay.returncode == 0, replay.stdout + replay.stderr
    assert "all 60 stage outputs identical bit for bit" in replay.stdout
    analyse = run_cli("analyse", out)
    assert analyse.returncode == 0, analyse.stdout + analyse.stderr


def test_the_logged_model_is_on_the_delay_vector():
    config, _ = load_config(None, ["designs=[poilc]", "poilc.lifting.delays=3", "poilc.lifting.basis=tps"])
    case = prepare(config)
    trial, model, _ = run_poilc(case.designs["poilc"], case.plant, case.u0, case.x0, case.r, trials=1)[0]
    assert isinstance(model, KoopmanModel)
    dz = delay_size(3, 1, 1)
    assert model.centers.shape == (10, dz) and model.A.shape == (dz + 10, dz + 10)
    np.testing.assert_array_equal(model.z0[:dz], [trial.y0[0], trial.y0[0], trial.y0[0], 0, 0])
