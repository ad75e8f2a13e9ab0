"""Stage replay: bit-for-bit reproduction from the logged inputs, and detection of an altered log."""

from __future__ import annotations

import dataclasses
import shutil

import numpy as np
import pytest

from pipeline.audit.replay import compare, replay, stage
from pipeline.cli import main
from pipeline.store.log import LogWriter, read_log


def test_replay_of_a_fresh_run_is_identical(small_run, capsys):
    assert main(["replay", str(small_run)]) == 0
    out = capsys.readouterr().out
    assert "replay: all 48 stage outputs identical bit for bit" in out  # 4 designs x 4 trials x 3 stages
    assert all(
        f"{d}: 4 trials x 3 stages: identical bit for bit" in out for d in ("poilc", "ptype", "ddoilc", "ddpilc")
    )


@pytest.mark.parametrize("name", ["identify", "design", "update"])
@pytest.mark.parametrize("design", ["poilc", "ddoilc", "ddpilc", "ptype"])
def test_each_stage_replays_bit_for_bit(small_run, name, design):
    result = stage(small_run, name, design, 2)
    assert result.equal and all(f.equal for f in result.fields), result.describe()


def test_stage_with_another_solver_reports_the_distance(small_run, capsys):
    assert (
        main(
            ["stage", "design", str(small_run), "--design", "poilc", "--trial", "1", "--set", "poilc.solver=iteration"]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "poilc trial 1 design: differs in" in out and "solver ('iteration' vs logged 'exact')" in out
    result = stage(small_run, "design", "poilc", 1, ["poilc.solver=iteration"])
    fields = {f.field: f for f in result.fields}
    assert not fields["L"].equal and 0 < fields["L"].max_rel < 1e-6  # the two solvers agree to the tolerance
    assert fields["d"].equal and fields["markov"].equal  # the same model gives the same lifted G, d


def altered_copy(small_run, tmp_path, trial: int):
    """A copy of the run whose POILC gain of ``trial`` has one entry of L changed by one ulp."""
    run = tmp_path / "altered"
    shutil.copytree(small_run, run)
    log = read_log(run / "poilc.mcap")
    meta = {k: v for k, v in log.metadata.items() if k not in ("format_version", "design")}
    with LogWriter(run / "poilc.mcap", "poilc", meta) as writer:
        for rec in log.trials:
            gain = rec.gain
            if rec.trial.trial == trial:
                L = np.array(gain.L)
                L[3, 1] = np.nextafter(L[3, 1], np.inf)
                gain = dataclasses.replace(gain, L=L)
            for topic, art in (("/trial", rec.trial), ("/model", rec.model), ("/gain", gain), ("/input", rec.input)):
                writer.write(topic, art)
            writer.end_trial()
    return run


def test_replay_detects_an_altered_artifact(small_run, tmp_path, capsys):
    run = altered_copy(small_run, tmp_path, trial=2)
    assert main(["replay", str(run)]) == 1
    out = capsys.readouterr().out
    # one ulp in one entry of one matrix: the altered gain is not what the design stage gives
    assert "poilc: 4 trials x 3 stages: 1 differ" in out
    assert "poilc trial 2 design: differs in L (max |diff|" in out
    assert "replay: MISMATCH in 1 of 48 stage outputs" in out
    assert "ptype: 4 trials x 3 stages: identical bit for bit" in out
    assert main(["stage", "design", str(run), "--design", "poilc", "--trial", "2"]) == 1
    assert main(["stage", "design", str(run), "--design", "poilc", "--trial", "1"]) == 0


def test_replay_bad_requests_exit_2(small_run, capsys):
    assert main(["stage", "design", str(small_run), "--design", "poilc", "--trial", "9"]) == 2
    assert "has trials 0..3, not trial 9" in capsys.readouterr().err
    assert main(["stage", "design", str(small_run), "--design", "nope", "--trial", "0"]) == 2
    assert "no design 'nope' in this run" in capsys.readouterr().err
    assert (
        main(["stage", "design", str(small_run), "--design", "poilc", "--trial", "0", "--set", "poilc.solvr=exact"])
        == 2
    )
    assert "unknown parameter 'poilc.solvr'" in capsys.readouterr().err
    assert main(["replay", str(small_run / "missing")]) == 2


def test_compare_reports_shape_and_scalar_differences(small_run):
    rec = read_log(small_run / "poilc.mcap").trials[0]
    other = dataclasses.replace(rec.gain, L=np.zeros((2, 2)), solver="iteration", residual=rec.gain.residual * 2)
    diffs = {f.field: f for f in compare(other, rec.gain)}
    assert not diffs["L"].equal and "shape" in diffs["L"].note
    assert not diffs["solver"].equal and not diffs["residual"].equal
    assert diffs["P"].equal and diffs["P"].max_abs == 0.0


def test_replay_function_lists_every_stage(small_run):
    results = replay(small_run, ["ddpilc"])
    assert [(r.trial, r.stage) for r in results] == [(k, s) for k in range(4) for s in ("identify", "design", "update")]


def test_stage_with_overrides_on_a_compact_log(tmp_path, capsys):
    """--set changes only the replayed stage: the logged P, L are recomputed with the run's own parameters."""
    from pipeline.execution.trials import run
    from tests.helpers import small_config

    out = tmp_path / "compact"
    config, source = small_config(out, "designs=[poilc]", "poilc.gain_storage=digest")
    run(config, source, show_progress=False)
    assert main(["stage", "update", str(out), "--design", "poilc", "--trial", "1", "--set", "poilc.gamma=0.9"]) == 0
    assert main(["stage", "design", str(out), "--design", "poilc", "--trial", "1", "--set", "poilc.gamma=0.9"]) == 0
    out_text = capsys.readouterr().out
    assert "≠ P: max |diff|" in out_text and "≠ L: max |diff|" in out_text
