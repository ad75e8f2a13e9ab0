"""Uncertainty models of the simulate stage (``uncertainty.*``) and the update rule (``update.*``).

Oracles:

- noise-free is today's run, bit for bit: every model at zero (written out) logs exactly what
  the defaults log, and the default log equals the digests recorded before this code existed
  (``tests/data/noise_free_digests.json``, checked where the numerical environment is that one);
- noise drawn in a run is reproduced from the seed: the logged realisation equals a fresh draw
  of the same named per-trial streams; the measured output is the true one plus that noise;
  every design meets the same draws; an extension draws what a longer run drew;
- a repeating disturbance on an exact linear plant with the exact lifted model is learned away
  to the tolerance (the error obeys ``e_{k+1} = (I - G L) e_k``, the disturbance cancels);
- the Q-filter has the response it claims: ``|H|^2`` of the Butterworth filter, no phase shift;
- the learning matrix the analysis uses is the one the update applied: ``u_{k+1} - u_k = L' e_k``
  for every logged trial.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from pipeline.config import load_config
from pipeline.execution.case import build_uncertainty
from pipeline.execution.trials import run
from pipeline.seeds import Streams
from pipeline.store.log import read_log
from pipeline.store.manifest import blas_fingerprint, read_manifest, versions
from stages.design.lifted import markov_blocks, toeplitz
from stages.design.riccati import solve_exact
from stages.simulate import simulate
from stages.simulate.plants import CaseStudyPlant, TwoLinkArmPlant, VanDerPolPlant, mimo_linear
from stages.simulate.uncertainty import Uncertainty, repeating_disturbance
from stages.update import UpdateRule, q_filter_matrix, q_response
from tests.helpers import ROOT, run_cli

DESIGNS = ("poilc", "ptype", "ddoilc", "ddpilc")
NOISY = [
    "uncertainty.output_noise=0.01",
    "uncertainty.process_noise=0.002",
    "uncertainty.x0_std=0.05",
    "uncertainty.drift=0.002",
    "uncertainty.repeating_disturbance.size=0.1",
]


def run_dir(tmp_path: Path, name: str, *sets: str, trials: int = 6) -> Path:
    out = tmp_path / name
    config, source = load_config(None, [f"out={out}", f"trials={trials}", *sets])
    manifest = run(config, source, show_progress=False)
    assert manifest.status == "complete", manifest.designs
    return out


def message_digest(path: Path) -> tuple[int, str]:
    """The number of messages of a log and the SHA-256 of their topics and bytes, in order."""
    from mcap.reader import make_reader

    h, n = hashlib.sha256(), 0
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            h.update(channel.topic.encode())
            h.update(message.data)
            n += 1
    return n, h.hexdigest()


# --- noise-free: today's run, bit for bit ---------------------------------------------------------

ZEROS = [
    "uncertainty.output_noise=0.0",
    "uncertainty.process_noise=[0.0, 0.0]",
    "uncertainty.x0_std=0",
    "uncertainty.drift=0.0",
    "uncertainty.repeating_disturbance.size=0",
    "update.learning_rate=1.0",
    "update.decay_after=null",
    "update.q_filter.cutoff=null",
]


def test_every_model_at_zero_logs_what_the_defaults_log_and_what_the_code_before_them_logged(tmp_path):
    default = run_dir(tmp_path, "default")
    zeros = run_dir(tmp_path, "zeros", *ZEROS)
    fixture = json.loads((ROOT / "tests" / "data" / "noise_free_digests.json").read_text())
    recorded = next(
        (r["designs"] for r in fixture["recorded"] if same_environment(r["environment"], environment())), None
    )
    for d in DESIGNS:
        got = message_digest(default / f"{d}.mcap")
        assert got == message_digest(zeros / f"{d}.mcap"), d
        assert got[0] == 30  # 6 trials x (trial, model, gain, input, end): no /uncertainty topic
        if recorded is not None:  # the log the code before uncertainty.* wrote, recorded in this environment
            assert list(got) == [recorded[d]["messages"], recorded[d]["sha256"]], d
    assert "uncertainty" not in json.dumps(read_manifest(default).seeds.streams)


def environment() -> dict:
    """What the fixture's digests depend on: numpy, scipy, the BLAS build, the machine, and the CPU
    (its vendor and the kernels OpenBLAS chose for it: the same build gives other last bits on an
    AMD EPYC than on an Intel Xeon)."""
    v = versions()
    return {
        "numpy": v["numpy"],
        "scipy": v["scipy"],
        "blas": blas_fingerprint()["blas"],
        "machine": __import__("platform").machine(),
        "cpu": {"vendor": cpu_vendor(), "openblas_kernel": openblas_kernel()},
    }


def same_environment(recorded: dict, now: dict) -> bool:
    """Whether ``now`` is the environment of a recorded entry (its ``cpu`` may name fewer properties:
    the first entry was recorded before the kernel was)."""
    rest = {k: v for k, v in recorded.items() if k != "cpu"}
    return rest == {k: v for k, v in now.items() if k != "cpu"} and all(
        now["cpu"].get(k) == v for k, v in recorded.get("cpu", {}).items()
    )


def cpu_vendor() -> str | None:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("vendor_id"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def openblas_kernel() -> str | None:
    import importlib

    from threadpoolctl import threadpool_info

    importlib.import_module("numpy")  # its OpenBLAS loaded

    return next((i.get("architecture") for i in threadpool_info() if i.get("internal_api") == "openblas"), None)


# --- noise from the seed ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def noisy(tmp_path_factory):
    return run_dir(tmp_path_factory.mktemp("noisy"), "run", *NOISY)


def test_the_logged_realisation_is_drawn_again_from_the_seed_and_the_output_is_true_plus_noise(noisy):
    manifest = read_manifest(noisy)
    config = manifest.config()
    plant = CaseStudyPlant()
    unc = build_uncertainty(config, plant, Streams(config.seed, config.spawn_key))
    logs = {d: read_log(noisy / f"{d}.mcap") for d in DESIGNS}
    for _d, log in logs.items():
        assert len(log.trials) == 6
        for rec in log.trials:
            k, real, t = rec.trial.trial, rec.uncertainty, rec.trial
            x0, w, v = unc.draw(k, np.zeros(2))
            np.testing.assert_array_equal(real.x0, x0)
            np.testing.assert_array_equal(real.w, w)
            np.testing.assert_array_equal(real.v, v)
            np.testing.assert_array_equal(t.x[0], x0)
            assert real.scale == 1.0 + 0.002 * k
            np.testing.assert_array_equal(t.y, real.y_true + real.v[1:])
            np.testing.assert_array_equal(t.y0, real.y0_true + real.v[0])
            np.testing.assert_array_equal(t.e, t.r - t.y)
            # the disturbance: 0.1 sin(2 pi t / 20) at t = 1..N, on the output
            np.testing.assert_allclose(
                real.d[:, 0], 0.1 * np.sin(2 * np.pi * np.arange(1, 51) / 20), rtol=0, atol=1e-15
            )
            assert np.std(real.v) == pytest.approx(0.01, rel=0.2) and np.std(real.w - 0.0) == pytest.approx(
                0.002, rel=0.2
            )
        # trial k of every design meets the same draws (common random numbers)
        for rec, first in zip(log.trials, logs["poilc"].trials, strict=True):
            np.testing.assert_array_equal(rec.uncertainty.v, first.uncertainty.v)
    # the trials differ: fresh noise on each
    v = [rec.uncertainty.v for rec in logs["ptype"].trials]
    assert not np.array_equal(v[0], v[1])
    assert sorted(manifest.seeds.streams) == [
        "initial_input",
        "poilc.centers",
        "uncertainty.output_noise[k]",
        "uncertainty.process_noise[k]",
        "uncertainty.x0_std[k]",
    ]


def test_the_true_output_replays_from_the_realisation(noisy):
    """Simulating the logged input from the logged initial state with the logged w, d and drift gives the
    logged true output bit for bit: the realisation is everything that made the trial."""
    for rec in read_log(noisy / "ddoilc.mcap").trials:
        real, t = rec.uncertainty, rec.trial
        plant = CaseStudyPlant().drifted(real.scale)
        again = simulate(plant, t.u, real.x0, t.r, t.trial, w=real.w, d=real.d)
        np.testing.assert_array_equal(again.y, real.y_true)
        np.testing.assert_array_equal(again.x, t.x)
        np.testing.assert_array_equal(again.fx, t.fx)


def test_the_noise_of_trial_k_is_child_k_of_its_named_stream(noisy):
    """The documented contract, computed with numpy alone: trial k's output noise is
    ``0.01 * standard_normal((N+1, m))`` of ``SeedSequence(seed, spawn_key=key(name) + (k,))``."""
    from pipeline.seeds import spawn_key

    for rec in read_log(noisy / "ddpilc.mcap").trials:
        k = rec.trial.trial
        for name, field, std, shape in (
            ("uncertainty.output_noise", "v", 0.01, (51, 1)),
            ("uncertainty.process_noise", "w", 0.002, (50, 2)),
        ):
            rng = np.random.default_rng(np.random.SeedSequence(0, spawn_key=spawn_key(name) + (k,)))
            np.testing.assert_array_equal(getattr(rec.uncertainty, field), std * rng.standard_normal(shape))
        rng = np.random.default_rng(np.random.SeedSequence(0, spawn_key=spawn_key("uncertainty.x0_std") + (k,)))
        np.testing.assert_array_equal(rec.uncertainty.x0, 0.05 * rng.standard_normal(2))


def test_one_model_on_never_changes_another_models_draws(tmp_path, noisy):
    alone = run_dir(tmp_path, "alone", "uncertainty.output_noise=0.01")
    for a, b in zip(read_log(alone / "ptype.mcap").trials, read_log(noisy / "ptype.mcap").trials, strict=True):
        np.testing.assert_array_equal(a.uncertainty.v, b.uncertainty.v)
        assert not a.uncertainty.w.any() and a.uncertainty.scale == 1.0


@pytest.mark.slow
def test_rmse_is_of_the_true_output_and_rmse_measured_of_what_the_design_saw(noisy):
    assert run_cli("analyse", str(noisy)).returncode == 0
    metrics = pl.read_parquet(noisy / "metrics.parquet")
    samples = pl.read_parquet(noisy / "samples.parquet")
    for rec in read_log(noisy / "poilc.mcap").trials:
        row = metrics.filter((pl.col("design") == "poilc") & (pl.col("trial") == rec.trial.trial)).row(0, named=True)
        e_true = rec.trial.r - rec.uncertainty.y_true
        assert row["rmse"] == float(np.sqrt(np.mean(e_true.reshape(-1) ** 2)))
        assert row["rmse_measured"] == float(np.sqrt(np.mean(rec.trial.e.reshape(-1) ** 2)))
        assert row["rmse"] != row["rmse_measured"]
        s = samples.filter((pl.col("design") == "poilc") & (pl.col("trial") == rec.trial.trial)).sort("t")
        np.testing.assert_array_equal(s["y"].to_numpy(), rec.uncertainty.y_true[:, 0])
        np.testing.assert_array_equal(s["y_measured"].to_numpy(), rec.trial.y[:, 0])


def test_without_noise_rmse_measured_is_rmse(small_run):
    metrics = pl.read_parquet(small_run / "metrics.parquet") if (small_run / "metrics.parquet").exists() else None
    if metrics is None:
        assert run_cli("analyse", str(small_run)).returncode == 0
        metrics = pl.read_parquet(small_run / "metrics.parquet")
    assert metrics["rmse"].to_list() == metrics["rmse_measured"].to_list()


@pytest.mark.slow
def test_an_extended_noisy_run_draws_what_a_longer_run_drew(tmp_path):
    long = run_dir(tmp_path, "long", *NOISY, trials=5)
    short = run_dir(tmp_path, "short", *NOISY, trials=3)
    ext = run_cli(
        "run",
        "--resume",
        "--out",
        str(short),
        "--log-only",
        "--no-progress",
        "--set",
        "trials=5",
        *[a for s in NOISY for a in ("--set", s)],
    )
    assert ext.returncode == 0, ext.stderr
    for d in DESIGNS:
        assert message_digest(short / f"{d}.mcap") == message_digest(long / f"{d}.mcap"), d


@pytest.mark.slow
def test_replay_and_check_pass_on_a_noisy_run(noisy):
    replay = run_cli("replay", str(noisy))
    assert replay.returncode == 0 and "all 72 stage outputs identical bit for bit" in replay.stdout, (
        replay.stdout + replay.stderr
    )
    check = run_cli("check", str(noisy))
    assert check.returncode == 0, check.stdout + check.stderr


# --- a repeating disturbance is learned away -------------------------------------------------------


@pytest.mark.parametrize("to", ["output", "state"])
def test_a_repeating_disturbance_on_an_exact_linear_plant_is_learned_with_the_exact_model(to):
    """Norm-optimal ILC with the plant's exact lifted ``G`` (``L`` from the exact Riccati solution): the
    error obeys ``e_{k+1} = (I - G L) e_k`` whatever the repeating disturbance, so it vanishes."""
    plant = mimo_linear()
    N = 30
    n, l, m = plant.n, plant.l, plant.m  # noqa: E741
    G = toeplitz(markov_blocks(plant.A, plant.B, plant.C, N))
    L = solve_exact(G, np.eye(N * m), 1e-6 * np.eye(N * l), 0.99).L
    channels, first = (m, 1) if to == "output" else (n, 0)
    d = repeating_disturbance("random", 0.5, 20.0, N, channels, first, lambda: np.random.default_rng(7))
    unc = Uncertainty(
        output_noise=np.zeros(m),
        process_noise=np.zeros(n),
        x0_std=np.zeros(n),
        d_state=d if to == "state" else np.zeros((N, n)),
        d_out=d if to == "output" else np.zeros((N, m)),
        drift=0.0,
        trial_rng=lambda name, k: np.random.default_rng(k),
    )
    r = np.column_stack([np.sin(2 * np.pi * np.arange(1, N + 1) / N), np.cos(2 * np.pi * np.arange(1, N + 1) / N)])
    u = np.zeros((N, l))
    M = np.eye(N * m) - G @ L
    errors = []
    for k in range(30):
        trial, real = unc.run(simulate, plant, u, np.zeros(n), r, k, 1e6)
        errors.append(trial.e.reshape(-1))
        if k:
            np.testing.assert_allclose(errors[-1], M @ errors[-2], atol=1e-10)
        u = u + (L @ trial.e.reshape(-1)).reshape(N, l)
    # trial 0 (u = 0): the error is the reference less the disturbance's own response, by hand
    x, y_d = np.zeros(n), np.zeros((N, m))
    for t in range(N):
        x = plant.A @ x + (d[t] if to == "state" else 0.0)
        y_d[t] = plant.C @ x + (d[t] if to == "output" else 0.0)
    np.testing.assert_allclose(errors[0], (r - y_d).reshape(-1), atol=1e-14)
    assert np.abs(y_d).max() > 0.1
    assert np.linalg.norm(errors[0]) > 1.0  # the disturbance and the reference are there to begin with
    # what the input can reach (the range of G) is learned away; the rest (y(1): relative degree 2) stays as it was
    P = G @ np.linalg.pinv(G)
    assert np.linalg.norm(P @ errors[0]) > 1.0
    assert np.sqrt(np.mean((P @ errors[-1]) ** 2)) < 1e-8
    np.testing.assert_allclose((np.eye(N * m) - P) @ errors[-1], (np.eye(N * m) - P) @ errors[0], atol=1e-10)


# --- drift -------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "plant", [CaseStudyPlant(), VanDerPolPlant(), TwoLinkArmPlant(), mimo_linear()], ids=lambda p: type(p).__name__
)
def test_a_drifted_plant_scales_its_coefficient_and_keeps_its_jacobians_right(plant):
    from stages.simulate import _fd_step_jacobians

    drifted = plant.drifted(1.3)
    assert drifted is not plant
    name = plant.drift_parameter
    np.testing.assert_array_equal(np.asarray(getattr(drifted, name)), np.asarray(getattr(plant, name)) * 1.3)
    x = np.linspace(0.1, 0.4, plant.n)
    u = np.full(plant.l, 0.2)
    assert not np.allclose(drifted.step(x, u), plant.step(x, u))
    fx, fu = drifted.jacobians(x, u)
    fx_fd, fu_fd = _fd_step_jacobians(drifted, x, u)
    np.testing.assert_allclose(fx, fx_fd, atol=1e-7)
    np.testing.assert_allclose(fu, fu_fd, atol=1e-7)
    assert np.array_equal(plant.step(x, u), type(plant).drifted(plant, 1.0).step(x, u))


# --- the update rule ---------------------------------------------------------------------------------


@pytest.mark.parametrize("cutoff,order", [(0.2, 2), (0.5, 4), (0.8, 1)])
def test_the_q_filter_has_the_zero_phase_response_it_claims(cutoff, order):
    from scipy.signal import sosfiltfilt

    from stages.update import butterworth

    N = 1500
    Q = q_filter_matrix(N, cutoff, order)
    t = np.arange(N)
    inner = slice(500, 1000)  # far from the ends, where the padding's transient has died out
    for omega in np.pi * np.array([0.02, 0.5 * cutoff, cutoff, min(0.99, 1.5 * cutoff), 0.95]):
        s = np.cos(omega * t + 0.3)
        out = Q @ s
        # zero phase, gain |H|^2: the output is the same cosine scaled by the claimed response
        np.testing.assert_allclose(out[inner], q_response(omega, cutoff, order) * s[inner], atol=2e-6)
    assert q_response(np.pi * cutoff, cutoff, order) == pytest.approx(0.5)  # -6 dB at the cut-off (|H| = 1/sqrt 2)
    np.testing.assert_allclose(Q @ np.ones(N), 1.0, atol=1e-12)  # a constant passes
    s = np.random.default_rng(0).standard_normal(60)
    np.testing.assert_allclose(
        q_filter_matrix(60, cutoff, order) @ s, sosfiltfilt(butterworth(cutoff, order), s), atol=1e-12
    )


def test_the_learning_rate_decays_harmonically_after_decay_after():
    rule = UpdateRule(learning_rate=0.5, decay_after=10)
    assert [rule.rate(k) for k in (0, 10, 20, 40)] == [0.5, 0.5, 0.25, 0.125]
    assert UpdateRule().rate(1000) == 1.0


def test_the_rule_applies_what_its_effective_gain_says(rng):
    N, l, m = 20, 2, 2  # noqa: E741
    L = rng.standard_normal((N * l, N * m))
    u, e = rng.standard_normal((N, l)), rng.standard_normal((N, m))
    proposed = u + (L @ e.reshape(-1)).reshape(N, l)
    for rule in (
        UpdateRule(learning_rate=0.3),
        UpdateRule(Q=q_filter_matrix(N, 0.4, 2)),
        UpdateRule(learning_rate=2.0, decay_after=3, Q=q_filter_matrix(N, 0.6, 3)),
    ):
        applied = rule.apply(u, proposed, 7)
        np.testing.assert_allclose(
            applied, u + (rule.effective_gain(L, 7, l) @ e.reshape(-1)).reshape(N, l), atol=1e-12
        )
    on_input = UpdateRule(Q=q_filter_matrix(N, 0.4, 2), target="input")
    assert on_input.effective_gain(L, 0, l) is None and not on_input.lifted_form
    np.testing.assert_allclose(on_input.apply(u, proposed, 0), q_filter_matrix(N, 0.4, 2) @ proposed, atol=1e-14)
    assert UpdateRule(decay_after=50).apply(u, proposed, 3) is proposed  # a_k = 1, no filter: the design's own


@pytest.fixture(scope="module")
def filtered(tmp_path_factory):
    return run_dir(
        tmp_path_factory.mktemp("filtered"),
        "run",
        "uncertainty.output_noise=0.01",
        "update.learning_rate=0.8",
        "update.decay_after=2",
        "update.q_filter.cutoff=0.6",
    )


def test_the_analysis_uses_the_learning_matrix_the_update_applied(filtered):
    from pipeline.analysis.tables import lifted_trials

    config = read_manifest(filtered).config()
    from stages.update import update_rule

    rule = update_rule(config.update, config.N)
    for d in ("poilc", "ddoilc"):
        records = read_log(filtered / f"{d}.mcap").trials
        for rec, mats in zip(records, lifted_trials(d, records, rule), strict=True):
            du = (rec.input.u - rec.trial.u).reshape(-1)
            np.testing.assert_allclose(du, mats.L @ rec.trial.e.reshape(-1), atol=1e-12)
            # the theorems' e_k is the true error
            np.testing.assert_array_equal(mats.e, (rec.trial.r - rec.uncertainty.y_true).reshape(-1))


@pytest.mark.slow
def test_a_filtered_run_replays_bit_for_bit(filtered):
    replay = run_cli("replay", str(filtered))
    assert replay.returncode == 0 and "identical bit for bit" in replay.stdout, replay.stdout + replay.stderr


@pytest.mark.slow
def test_a_q_filter_on_the_whole_input_leaves_the_theorem_checks_out_and_says_why(tmp_path):
    out = run_dir(
        tmp_path, "input", "designs=[poilc]", "update.q_filter.cutoff=0.7", "update.q_filter.target=input", trials=3
    )
    assert run_cli("analyse", str(out)).returncode == 0
    assert pl.read_parquet(out / "bounds.parquet").height == 0


# --- bad parameters ---------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize(
    "sets,named",
    [
        (["uncertainty.output_noise=-0.1"], "uncertainty.output_noise"),
        (["uncertainty.process_noise=[0.1]"], "uncertainty.process_noise"),
        (["uncertainty.x0_std=[0.1, 0.1, 0.1]"], "uncertainty.x0_std"),
        (["uncertainty.drift=-0.5"], "uncertainty.drift"),
        (["uncertainty.drift=0.1", "plant.name=tests.support.bad_plants:NoDriftPlant"], "uncertainty.drift"),
        (["uncertainty.repeating_disturbance.to=input"], "uncertainty.repeating_disturbance.to"),
        (["update.q_filter.cutoff=1.0"], "update.q_filter.cutoff"),
        (["update.learning_rate=0"], "update.learning_rate"),
        (["plant.name=external", "plant.n=0", "plant.l=1", "plant.m=1", "uncertainty.output_noise=0.1"], "uncertainty"),
        (
            ["uncertainty.output_noise=[]"],
            "uncertainty.output_noise",
        ),  # a wrong length is wrong with every model off too
        (["uncertainty.output_noise=[0, 0, 0]"], "uncertainty.output_noise"),
        (
            ["plant.name=mimo_linear", "designs=[poilc]", "uncertainty.process_noise=[0, 0, 0, 0, 0]"],
            "uncertainty.process_noise",
        ),
        (["uncertainty.drift=0.01", "plant.name=tests.support.bad_plants:DriftRaises"], "uncertainty.drift"),
        (["uncertainty.drift=0.01", "plant.name=tests.support.bad_plants:DriftedReturnsJunk"], "uncertainty.drift"),
        (["uncertainty.drift=0.01", "plant.name=tests.support.bad_plants:DriftMissingAttribute"], "uncertainty.drift"),
        (["update.q_filter.cutoff=1e-9"], "update.q_filter.cutoff"),
    ],
)
def test_a_bad_uncertainty_or_update_parameter_is_refused_naming_the_key_and_writes_nothing(tmp_path, sets, named):
    out = tmp_path / "run"
    proc = run_cli("run", "--out", str(out), "--log-only", "--no-progress", *[a for s in sets for a in ("--set", s)])
    assert proc.returncode == 2, proc.stderr
    assert named in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not out.exists()


@pytest.mark.slow
def test_check_finds_a_realisation_that_is_not_the_seeds_draw(tmp_path, noisy):
    """`check` draws every trial's uncertainty again from the seed: a log whose noise was altered (the trial
    kept consistent with it, as a forger would), or a noise-free run given a realisation, is a problem."""
    import dataclasses
    import shutil

    from pipeline.store.log import LogWriter

    def forged(src: Path, name: str, change) -> Path:
        out = tmp_path / name
        shutil.copytree(src, out)
        log = read_log(out / "ptype.mcap")
        records = [change(rec) if rec.trial.trial == 2 else rec for rec in log.trials]
        LogWriter.rewrite(out / "ptype.mcap", "ptype", log.metadata, records)
        return out

    def other_noise(rec):
        real = rec.uncertainty
        v = real.v * 1.5
        trial = dataclasses.replace(
            rec.trial, y=real.y_true + v[1:], y0=real.y0_true + v[0], e=rec.trial.r - (real.y_true + v[1:])
        )
        return dataclasses.replace(rec, trial=trial, uncertainty=dataclasses.replace(real, v=v))

    assert run_cli("check", str(noisy)).returncode == 0
    bad = run_cli("check", str(forged(noisy, "forged", other_noise)))
    assert (
        bad.returncode == 1 and "trial 2: the logged uncertainty (v) is not what the run's seed draws" in bad.stdout
    ), bad.stdout
    bad = run_cli(
        "check",
        str(
            forged(
                noisy,
                "rescaled",
                lambda rec: dataclasses.replace(rec, uncertainty=dataclasses.replace(rec.uncertainty, scale=1.5)),
            )
        ),
    )
    assert bad.returncode == 1 and "trial 2: the logged uncertainty (scale) is not what" in bad.stdout, bad.stdout
    bad = run_cli(
        "check",
        str(
            forged(
                noisy,
                "y0",
                lambda rec: dataclasses.replace(rec, trial=dataclasses.replace(rec.trial, y0=rec.uncertainty.y0_true)),
            )
        ),
    )
    assert bad.returncode == 1 and "trial 2: the trial is not its true output plus the logged noise" in bad.stdout, (
        bad.stdout
    )
    donor = read_log(noisy / "ptype.mcap").trials[2].uncertainty
    clean = run_dir(tmp_path, "clean", "designs=[ptype]", trials=4)
    bad = run_cli("check", str(forged(clean, "injected", lambda rec: dataclasses.replace(rec, uncertainty=donor))))
    assert (
        bad.returncode == 1
        and "trial 2 has an uncertainty realisation, but every uncertainty.* model of the run is off" in bad.stdout
    )


@pytest.mark.slow
def test_the_timeline_of_a_noisy_run_shows_the_true_output_beside_the_measured(noisy):
    from tests.helpers import read_rrd, scalar_rows

    assert run_cli("view", str(noisy)).returncode == 0
    chunks, _ = read_rrd(noisy / "run.rrd")
    rec = read_log(noisy / "poilc.mcap").trials[3]
    true, measured = scalar_rows(chunks, "poilc/signals/y_true"), scalar_rows(chunks, "poilc/signals/y")
    assert [true[(3, t)] for t in range(1, 51)] == rec.uncertainty.y_true[:, 0].tolist()
    assert [measured[(3, t)] for t in range(1, 51)] == rec.trial.y[:, 0].tolist()
    assert "poilc/profile/y_true" in chunks


def test_a_drift_that_fails_on_a_later_trial_ends_that_design_naming_the_trial(tmp_path):
    config, source = load_config(
        None,
        [
            f"out={tmp_path / 'run'}",
            "trials=5",
            "designs=[ptype, poilc]",
            "plant.name=tests.support.bad_plants:DriftFailsLate",
            "uncertainty.drift=0.01",
        ],
    )
    with pytest.raises(Exception) as refused:  # the last trial's plant is tried before anything is written
        run(config, source, show_progress=False)
    assert "uncertainty.drift" in str(refused.value) and not (tmp_path / "run").exists()


@pytest.mark.slow
def test_a_run_with_the_q_filter_on_the_whole_input_passes_check(tmp_path):
    out = run_dir(
        tmp_path,
        "input",
        "designs=[ptype, poilc]",
        "update.q_filter.cutoff=0.7",
        "update.q_filter.target=input",
        trials=3,
    )
    assert run_cli("analyse", str(out)).returncode == 0
    metrics = pl.read_parquet(out / "metrics.parquet")
    assert metrics["contraction_model"].null_count() == metrics.height  # no theorem checks: the update is not u + L e
    check = run_cli("check", str(out))
    assert check.returncode == 0, check.stdout


@pytest.mark.slow
def test_a_run_made_before_the_new_sections_is_resumed_and_extended_with_their_defaults(tmp_path):
    """A manifest of the code before ``uncertainty`` and ``update`` existed (the sections absent, the logs
    naming those parameters) ran with what are now their defaults: extending it is no parameter change."""
    from pipeline.store.log import LogWriter
    from pipeline.store.manifest import PARAMS_DIGEST, params_digest

    out = run_dir(tmp_path, "old", "designs=[ptype]", trials=3)
    path = out / "manifest.json"
    manifest = json.loads(path.read_text())
    for section in ("uncertainty", "update"):
        del manifest["params"][section]
    path.write_text(json.dumps(manifest))
    log = read_log(out / "ptype.mcap")
    meta = {k: v for k, v in log.metadata.items() if k not in ("format_version", "design", "crc32")}
    meta[PARAMS_DIGEST] = params_digest(manifest["params"])
    LogWriter.rewrite(out / "ptype.mcap", "ptype", meta, log.trials)
    assert run_cli("check", str(out)).returncode == 0
    ext = run_cli(
        "run",
        "--resume",
        "--out",
        str(out),
        "--log-only",
        "--no-progress",
        "--set",
        "trials=4",
        "--set",
        "designs=[ptype]",
    )
    assert ext.returncode == 0, ext.stderr
    assert len(read_log(out / "ptype.mcap").trials) == 4


@pytest.mark.slow
def test_check_against_compares_the_uncertainty_too(tmp_path, noisy):
    import dataclasses
    import shutil

    from pipeline.store.log import LogWriter

    copy = tmp_path / "copy"
    shutil.copytree(noisy, copy)
    log = read_log(copy / "ptype.mcap")
    records = [
        dataclasses.replace(r, uncertainty=dataclasses.replace(r.uncertainty, y_true=r.uncertainty.y_true + 0.5))
        if r.trial.trial == 2
        else r
        for r in log.trials
    ]
    LogWriter.rewrite(
        copy / "ptype.mcap",
        "ptype",
        {k: v for k, v in log.metadata.items() if k not in ("format_version", "design", "crc32")},
        records,
    )
    found = run_cli("check", str(copy), "--against", str(noisy))
    assert "design 'ptype': trial 2 differs first in its uncertainty" in found.stdout, found.stdout


def test_rmse_of_an_error_whose_squares_overflow_is_finite():
    from pipeline.analysis.tables import rms

    e = np.array([1e200, -1e200, 0.0, 1e200])
    assert rms(e) == pytest.approx(1e200 * np.sqrt(0.75))
    assert rms(np.array([3.0, 4.0])) == float(np.sqrt(12.5))


def test_a_ruled_design_copies_and_pickles():
    import copy
    import pickle

    from stages.update import RuledDesign

    class Inner:
        memory = 2

        def update(self, trial, gain):
            return None

    wrapped = RuledDesign(Inner(), UpdateRule(learning_rate=0.5))
    assert copy.copy(wrapped).memory == 2 and copy.deepcopy(wrapped).rule.learning_rate == 0.5
    assert (
        pickle.loads(pickle.dumps(RuledDesign(UpdateRule(), UpdateRule(learning_rate=0.5)))).rule.learning_rate == 0.5
    )


# --- the grid figure ----------------------------------------------------------------------------------


def test_grid_axis_keeps_the_grid_order_of_categories_and_sorts_numbers():
    from pipeline.outputs.figures import grid_axis

    grid = {"k=null": {"k": None}, "k=10": {"k": 10}, "k=5": {"k": 5}}
    assert grid_axis(grid) == ("k", [("k=null", None), ("k=10", 10), ("k=5", 5)])
    numbers = {"k=10": {"k": 10}, "k=5": {"k": 5}, "k=0.5": {"k": 0.5}}
    assert grid_axis(numbers) == ("k", [("k=0.5", 0.5), ("k=5", 5), ("k=10", 10)])
    assert grid_axis({"a=1,b=2": {"a": 1, "b": 2}, "a=2,b=2": {"a": 2, "b": 2}}) is None  # two keys
    assert grid_axis({"k=1": {"k": 1}}) is None and grid_axis({}) is None and grid_axis(None) is None


def _stats(points: dict[str, list[float | None]], trials=(20, 99)):
    rows = []
    for point, values in points.items():
        for trial in trials:
            for d, v in zip(("poilc", "ptype"), values, strict=True):
                if v is not None:
                    rows.append(
                        {
                            "point": point,
                            "design": d,
                            "trial": trial,
                            "runs": 4,
                            "rmse_median": v,
                            "rmse_q25": v / 2,
                            "rmse_q75": v * 2,
                        }
                    )
    return pl.DataFrame(rows)


def test_the_grid_figure_draws_medians_and_bands_per_design_and_marks_a_point_no_run_reached():
    from pipeline.outputs.figures import fig_grid, grid_axis

    stats = _stats({"s=0": [0.01, 1.0], "s=0.1": [0.02, 1.1], "s=1": [None, None]})
    fig = fig_grid(stats, grid_axis({"s=0": {"s": 0}, "s=0.1": {"s": 0.1}, "s=1": {"s": 1}}))
    assert [ax.get_title() for ax in fig.axes] == ["trial 20", "trial 99 (the last)"]
    ax = fig.axes[1]
    lines = {line.get_label(): line for line in ax.get_lines() if not line.get_label().startswith("_")}
    assert lines["POILC (median, 4 runs)"].get_xdata().tolist() == [0, 0.1]
    assert lines["POILC (median, 4 runs)"].get_ydata().tolist() == [0.01, 0.02]
    assert [t.get_text() for t in ax.texts] == ["no run reached this trial"]
    assert ax.get_xlim()[1] >= 1
    assert (
        fig_grid(
            _stats({"s=0": [0.1, 1.0], "s=1": [0.2, 1.0]}, trials=(20,)), grid_axis({"s=0": {"s": 0}, "s=1": {"s": 1}})
        )
        .axes[0]
        .get_title()
        == "trial 20 (the last)"
    )
    assert (
        len(
            fig_grid(
                _stats({"s=0": [0.1, 1.0], "s=1": [0.2, 1.0]}, trials=(20,)),
                grid_axis({"s=0": {"s": 0}, "s=1": {"s": 1}}),
            ).axes
        )
        == 1
    )
