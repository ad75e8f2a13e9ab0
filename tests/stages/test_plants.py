"""The Van der Pol and two-link-arm plants: their Jacobians, their integrator, their physics, a run.

Tolerances:

- Jacobians against central differences (the simulate stage's own, step
  ``1e-6 max(1, |v|)``): the truncation error is ``h^2 |f'''| / 6 ~ 1e-12`` and
  the rounding error ``eps |f| / h ~ 1e-10`` for the O(1) states and inputs drawn
  here, so an exact analytic Jacobian agrees to about ``1e-10``; ``atol = 1e-7``
  (1000 times that) with ``rtol = 1e-6`` still fails a wrong term, whose error is
  of the order of the term (``>= 1e-4`` for any term times ``dt^2``).
- One step against an RK4 written here from independently derived continuous
  dynamics (the arm's from its Lagrangian, with ``dM/dq2`` by complex step): the
  same arithmetic up to rounding, ``atol = 1e-12``.
- One step against ``solve_ivp`` (DOP853, ``rtol = atol = 1e-13``): classical RK4
  has local error ``O(dt^5)``; halving ``dt`` divides it by about 32 (checked to
  lie in [16, 64]).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from stages.simulate import _fd_output_jacobian, _fd_step_jacobians, resolve_plant, resolve_reference, simulate
from stages.simulate.plants import PLANTS, TwoLinkArmPlant, VanDerPolPlant
from tests.helpers import run_cli

PLANT_CASES = {
    "vdp": lambda: VanDerPolPlant(),
    "vdp-mu3-substeps4": lambda: VanDerPolPlant(mu=3.0, dt=0.2, substeps=4),
    "arm": lambda: TwoLinkArmPlant(),
    "arm-gravity-substeps2": lambda: TwoLinkArmPlant(
        m1=2.0, m2=0.7, l1=0.8, l2=0.5, damping=0.3, gravity=9.81, substeps=2
    ),
}


@pytest.mark.parametrize("case", PLANT_CASES)
def test_analytic_jacobians_match_central_differences(case, rng):
    plant = PLANT_CASES[case]()
    assert plant.has_jacobians
    for _ in range(20):
        x = rng.uniform(-2.0, 2.0, plant.n)
        u = rng.uniform(-2.0, 2.0, plant.l)
        fx, fu = plant.jacobians(x, u)
        nfx, nfu = _fd_step_jacobians(plant, x, u)
        assert fx.shape == (plant.n, plant.n) and fu.shape == (plant.n, plant.l)
        np.testing.assert_allclose(fx, nfx, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(fu, nfu, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(plant.output_jacobian(x), _fd_output_jacobian(plant, x), rtol=1e-6, atol=1e-7)


def test_the_lifted_jacobian_of_a_trial_is_analytic_and_right(rng):
    """The whole-trial d y / d u the bound checks use, against differences of whole trials."""
    for name in ("van_der_pol", "two_link_arm"):
        plant, N = resolve_plant(name), 12
        u = rng.uniform(-0.5, 0.5, (N, plant.l))
        r = np.zeros((N, plant.m))
        tr = simulate(plant, u, np.zeros(plant.n), r, 0)
        assert tr.jacobian_method == "analytic"
        h = 1e-6
        numeric = np.empty((N * plant.m, N * plant.l))
        for s in range(N):
            for j in range(plant.l):
                du = np.zeros_like(u)
                du[s, j] = h
                dy = (
                    simulate(plant, u + du, np.zeros(plant.n), r, 0).y
                    - simulate(plant, u - du, np.zeros(plant.n), r, 0).y
                )
                numeric[:, s * plant.l + j] = dy.reshape(-1) / (2 * h)
        np.testing.assert_allclose(tr.jacobian, numeric, atol=1e-8)


# --- independent continuous dynamics -------------------------------------------------------------


def vdp_field(x, u, mu):
    return np.array([x[1], mu * (1 - x[0] ** 2) * x[1] - x[0] + u[0]])


def arm_mass_matrix(q, m1, m2, l1, l2):
    """``sum_i m_i Jv_i^T Jv_i + I_i Jw_i^T Jw_i`` for uniform rods (works for complex ``q``)."""
    q1, q2 = q
    lc1, lc2 = l1 / 2, l2 / 2
    I1, I2 = m1 * l1**2 / 12, m2 * l2**2 / 12
    Jv1 = np.array([[-lc1 * np.sin(q1), 0 * q2], [lc1 * np.cos(q1), 0 * q2]])
    Jv2 = np.array(
        [
            [-l1 * np.sin(q1) - lc2 * np.sin(q1 + q2), -lc2 * np.sin(q1 + q2)],
            [l1 * np.cos(q1) + lc2 * np.cos(q1 + q2), lc2 * np.cos(q1 + q2)],
        ]
    )
    Jw1, Jw2 = np.array([[1.0, 0.0]]), np.array([[1.0, 1.0]])
    return m1 * Jv1.T @ Jv1 + m2 * Jv2.T @ Jv2 + I1 * Jw1.T @ Jw1 + I2 * Jw2.T @ Jw2


def arm_field(x, tau, m1, m2, l1, l2, damping, gravity):
    """Lagrange: ``M q'' + (dM/dt) q' - 1/2 d(q'^T M q')/dq + dV/dq = tau - D q'``."""
    q, w = x[:2], x[2:]
    M = arm_mass_matrix(q, m1, m2, l1, l2)
    dM2 = arm_mass_matrix(q + np.array([0, 1e-30j]), m1, m2, l1, l2).imag / 1e-30  # complex step: exact
    Mdot_w = dM2 @ w * w[1]
    dT_dq = np.array([0.0, 0.5 * w @ dM2 @ w])
    lc1, lc2 = l1 / 2, l2 / 2
    dV = gravity * np.array(
        [(m1 * lc1 + m2 * l1) * np.cos(q[0]) + m2 * lc2 * np.cos(q[0] + q[1]), m2 * lc2 * np.cos(q[0] + q[1])]
    )
    qdd = np.linalg.solve(M, tau - damping * w - Mdot_w + dT_dq - dV)
    return np.concatenate([w, qdd])


def rk4(field, x, u, dt, substeps):
    h = dt / substeps
    for _ in range(substeps):
        k1 = field(x, u)
        k2 = field(x + h / 2 * k1, u)
        k3 = field(x + h / 2 * k2, u)
        k4 = field(x + h * k3, u)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def field_of(plant):
    if isinstance(plant, VanDerPolPlant):
        return lambda x, u: vdp_field(x, u, plant.mu)
    return lambda x, u: arm_field(x, u, plant.m1, plant.m2, plant.l1, plant.l2, plant.damping, plant.gravity)


@pytest.mark.parametrize("case", PLANT_CASES)
def test_one_step_is_classical_rk4_of_the_continuous_dynamics(case, rng):
    plant = PLANT_CASES[case]()
    field = field_of(plant)
    for _ in range(10):
        x = rng.uniform(-2.0, 2.0, plant.n)
        u = rng.uniform(-2.0, 2.0, plant.l)
        np.testing.assert_allclose(plant.step(x, u), rk4(field, x, u, plant.dt, plant.substeps), rtol=0, atol=1e-12)


@pytest.mark.parametrize("make", [VanDerPolPlant, TwoLinkArmPlant])
def test_rk4_local_error_is_fifth_order_against_a_tight_ode_solve(make, rng):
    for _ in range(5):
        x = rng.uniform(-1.0, 1.0, make().n)
        u = rng.uniform(-1.0, 1.0, make().l)
        errors = []
        for dt in (make().dt, make().dt / 2):
            plant = make(dt=dt)
            exact = solve_ivp(
                lambda t, s, plant=plant, u=u: plant.dynamics(s, u), (0, dt), x, method="DOP853", rtol=1e-13, atol=1e-13
            ).y[:, -1]
            errors.append(np.abs(plant.step(x, u) - exact).max())
        assert errors[0] < 1e-4  # the default sample time is well resolved
        assert 16 < errors[0] / errors[1] < 64, errors


# --- known properties ----------------------------------------------------------------------------


@pytest.mark.parametrize("gravity, substeps", [(0.0, 1), (9.81, 8)])
def test_arm_without_torque_or_damping_conserves_energy(gravity, substeps, rng):
    """RK4 is not symplectic: the energy error is that of the integrator, O(h^4) over a fixed
    horizon.  Over 50 samples (2.5 s) from random states (speeds up to 1 rad/s) it stays within
    1e-6 of the energy scale at the default dt = 0.05 without gravity, and halving the RK4 step
    divides it by about 16 (checked > 8).  With gravity the falling arm whips up to about
    7 rad/s and one step per 0.05 s loses up to a third of the energy: gravity needs substeps
    (8 here, to 1e-4)."""
    for _ in range(5):
        x0 = np.concatenate([rng.uniform(-np.pi, np.pi, 2), rng.uniform(-1.0, 1.0, 2)])
        drift = []
        for s in (substeps, 2 * substeps):
            plant = TwoLinkArmPlant(damping=0.0, gravity=gravity, substeps=s)
            E0, x = plant.energy(x0), x0
            scale = abs(E0) + 0.5 * x0[2:] @ plant.mass_matrix(x0[:2]) @ x0[2:]
            worst = 0.0
            for _ in range(50):
                x = plant.step(x, np.zeros(2))
                worst = max(worst, abs(plant.energy(x) - E0))
            drift.append(worst)
        assert drift[0] <= (1e-6 if gravity == 0 else 1e-4) * scale
        if drift[0] > 1e3 * np.finfo(float).eps * scale:  # above rounding: the order shows
            assert drift[0] / drift[1] > 8, drift  # 16 asymptotically; up to 32 seen pre-asymptotically


def test_arm_damping_dissipates_energy(rng):
    plant = TwoLinkArmPlant()
    x = np.array([0.3, -0.5, 1.0, -0.8])
    energies = []
    for _ in range(50):
        x = plant.step(x, np.zeros(2))
        energies.append(plant.energy(x))
    assert np.all(np.diff(energies) < 0)


@pytest.mark.parametrize("x0", [[0.1, 0.0], [3.0, 0.0]])
def test_unforced_van_der_pol_approaches_its_limit_cycle(x0):
    """From inside and outside the cycle: amplitude 2.0086 and period 6.6633 s for mu = 1
    (the known values); after 100 s both agree to 1e-3 (RK4 at dt = 0.1)."""
    plant = VanDerPolPlant()
    x = np.array(x0, dtype=float)
    xs = [x]
    for _ in range(1000):
        x = plant.step(x, np.zeros(1))
        xs.append(x)
    tail = np.array(xs[-200:])
    assert abs(np.abs(tail[:, 0]).max() - 2.0086) < 1e-3
    # period: successive upward zero crossings of x1, interpolated linearly
    x1 = tail[:, 0]
    i = np.nonzero((x1[:-1] < 0) & (x1[1:] >= 0))[0]
    crossings = (i - x1[i] / (x1[i + 1] - x1[i])) * plant.dt
    assert abs(np.diff(crossings)[-1] - 6.6633) < 1e-2


# --- registration and references -----------------------------------------------------------------


@pytest.mark.parametrize("name, dims", [("van_der_pol", (2, 1, 1)), ("two_link_arm", (4, 2, 2))])
def test_registered_with_a_reference_that_starts_at_rest(name, dims):
    assert name in PLANTS
    plant = resolve_plant(name)
    assert (plant.n, plant.l, plant.m) == dims
    N = 50
    r = resolve_reference(name, N, plant.m)
    assert r.shape == (N, plant.m)
    # y_r(0) = 0 and a zero slope at t = 0: the curves' values at t = 1 are O(1/N^2) of their range
    assert np.all(np.abs(r[0]) < 0.01 * np.abs(r).max())
    # smooth: second differences small compared with the range
    assert np.abs(np.diff(r, 2, axis=0)).max() < 0.01 * np.abs(r).max()
    assert np.isclose(r[-1, 0], 1.0 if name == "two_link_arm" else 0.0, atol=1e-12)


# --- end to end ----------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("name, designs", [("van_der_pol", None), ("two_link_arm", "[poilc,ptype]")])
def test_each_plant_runs_end_to_end_and_is_analysed_with_bounds(name, designs, tmp_path):
    out = tmp_path / name
    extra = ["--set", f"designs={designs}"] if designs else []
    run = run_cli(
        "run",
        "--set",
        f"plant.name={name}",
        "--set",
        f"reference.name={name}",
        "--set",
        "trials=5",
        *extra,
        "--out",
        str(out),
        "--no-figures",
        "--no-view",
    )
    assert run.returncode == 0, run.stdout + run.stderr  # no design fails in 5 trials on these plants
    assert "poilc" in run.stdout and "ptype" in run.stdout
    analysed = run_cli("analyse", str(out), "--bounds")
    assert analysed.returncode == 0, analysed.stdout + analysed.stderr
    assert "poilc" in analysed.stdout


@pytest.mark.slow
def test_the_siso_designs_refuse_the_arm_cleanly(tmp_path):
    run = run_cli(
        "run",
        "--set",
        "plant.name=two_link_arm",
        "--set",
        "reference.name=two_link_arm",
        "--set",
        "trials=5",
        "--out",
        str(tmp_path / "arm"),
        "--no-figures",
        "--no-view",
    )
    assert run.returncode == 2
    assert "Traceback" not in run.stderr
    lines = [line for line in run.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "single-input single-output" in lines[0] and "ddoilc" in lines[0], run.stderr
