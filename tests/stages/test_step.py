"""``Design.window`` and ``step``: the data-window rule and the stage sequence, each written once.

The trial loop, the recording of a measured trial and the replay all go through them; these
tests pin what they do on designs that record what they were given, and on the real designs
against the stages called one after the other.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from stages.artifacts import NextInput, Trial
from stages.laws.base import STAGES, Design, step
from stages.update import UpdateRule, with_update_rule


def trial(k: int, N: int = 3) -> Trial:
    u = np.full((N, 1), float(k))
    x = np.zeros((N + 1, 1))
    y = np.full((N, 1), 0.5 * k)
    r = np.ones((N, 1))
    return Trial(
        trial=k,
        u=u,
        x=x,
        y0=np.zeros(1),
        y=y,
        r=r,
        e=r - y,
        fx=np.zeros((N, 1, 1)),
        fu=np.zeros((N, 1, 1)),
        hx=np.zeros((N, 1, 1)),
        jacobian_method="analytic",
    )


class Recording(Design):
    """A design that records the calls of its stages (its model and gain are the trials it saw)."""

    name = "recording"

    def __init__(self, memory: int | None, fail: str | None = None, error: type[Exception] = RuntimeError):
        self._memory, self.fail, self.error, self.calls = memory, fail, error, []

    @property
    def memory(self) -> int | None:
        return self._memory

    def _maybe_fail(self, stage: str) -> None:
        self.calls.append(stage)
        if stage == self.fail:
            raise self.error(f"{stage} failed")

    def identify(self, history, previous):
        self._maybe_fail("identify")
        self.seen = [t.trial for t in history]
        self.previous = previous
        return trial(100 + history[-1].trial)

    def design(self, model):
        self._maybe_fail("design")
        return trial(200 + model.trial - 100)

    def update(self, trial_, gain):
        self._maybe_fail("update")
        return NextInput(trial=trial_.trial, u=trial_.u + gain.trial)


@pytest.mark.parametrize(
    ("memory", "count", "kept"),
    [(1, 5, [4]), (2, 5, [3, 4]), (3, 2, [0, 1]), (None, 4, [0, 1, 2, 3]), (1, 0, []), (5, 5, [0, 1, 2, 3, 4])],
)
def test_the_window_keeps_the_last_memory_trials(memory, count, kept):
    design = Recording(memory)
    assert design.window(list(range(count))) == kept
    assert design.window(tuple(range(count))) == kept  # any sequence, a list out


@given(st.integers(1, 20), st.integers(0, 40))
def test_the_window_is_the_suffix_of_length_min_memory_count(memory, count):
    items = [object() for _ in range(count)]
    window = Recording(memory).window(items)
    assert len(window) == min(memory, count)
    assert all(a is b for a, b in zip(window, items[count - len(window) :], strict=True))
    assert Recording(memory).window(window) == window  # windowing twice changes nothing


@pytest.mark.parametrize("memory", [0, -1])
def test_a_memory_below_one_is_refused_by_the_window(memory):
    with pytest.raises(ValueError, match=rf"design 'recording': memory {memory}, not a positive number"):
        Recording(memory).window([1, 2])


@pytest.mark.parametrize(("memory", "seen"), [(1, [5]), (2, [4, 5]), (None, [0, 1, 2, 3, 4, 5])])
def test_step_runs_identify_design_update_in_order_on_the_window(memory, seen):
    design = Recording(memory)
    reported = []
    previous = trial(99)
    result = step(design, [trial(k) for k in range(5)], previous, trial(5), lambda s, a: reported.append((s, a)))
    assert design.calls == list(STAGES) == ["identify", "design", "update"]
    assert design.seen == seen and design.previous is previous
    assert [s for s, _ in reported] == list(STAGES)
    assert [a for _, a in reported] == [result.model, result.gain, result.input]
    assert result.model.trial == 105 and result.gain.trial == 205
    np.testing.assert_array_equal(result.input.u, trial(5).u + 205)
    assert result.input.trial == 5


def test_step_reports_each_artifact_before_the_next_stage_starts():
    design = Recording(1)
    order = []
    original = design._maybe_fail
    design._maybe_fail = lambda stage: (order.append(f"run {stage}"), original(stage))[1]
    step(design, [], None, trial(0), lambda s, _: order.append(f"report {s}"))
    assert order == ["run identify", "report identify", "run design", "report design", "run update", "report update"]


@pytest.mark.parametrize("failing", STAGES)
def test_a_stage_error_propagates_unchanged_after_the_stages_before_it_were_reported(failing):
    design = Recording(1, fail=failing, error=np.linalg.LinAlgError)
    reported = []
    with pytest.raises(np.linalg.LinAlgError, match=f"^{failing} failed$"):
        step(design, [trial(0)], None, trial(1), lambda s, _: reported.append(s))
    assert reported == list(STAGES[: STAGES.index(failing)])
    # the failing stage is the first not reported: what the trial loop and the recording name
    assert STAGES[len(reported)] == failing


def test_step_without_a_callback_returns_the_same_artifacts():
    a = step(Recording(2), [trial(0), trial(1)], None, trial(2))
    b = step(Recording(2), [trial(0), trial(1)], None, trial(2), lambda s, _: None)
    assert a == b


def test_a_ruled_design_windows_by_its_designs_memory_and_rules_the_update():
    inner = Recording(2)
    ruled = with_update_rule(inner, UpdateRule(learning_rate=0.5))
    assert ruled.window([1, 2, 3]) == [2, 3]
    result = step(ruled, [trial(0), trial(1)], None, trial(2))
    assert inner.seen == [1, 2]
    np.testing.assert_array_equal(result.input.u, trial(2).u + 0.5 * 202)


@pytest.mark.parametrize("name", ["poilc", "ptype", "ddoilc", "ddpilc"])
def test_step_on_each_real_design_equals_its_stages_called_one_after_the_other(name):
    from pipeline.config import load_config
    from pipeline.execution.case import prepare
    from stages.simulate import simulate

    config, _ = load_config(None, [f"designs=[{name}]", "N=40", "poilc.lifting.basis=state"])
    case = prepare(config)
    design = case.designs[name]
    u, model, history, trials = case.u0, None, [], []
    for k in range(4):  # DDOILC and DDPILC identify on the last two trials
        t = simulate(case.plant, u, case.x0, case.r, k)
        stepped = step(design, history, model, t)
        window = [*history, t][-design.memory :] if design.memory else [*history, t]
        by_hand_model = design.identify(window, model)
        by_hand_gain = design.design(by_hand_model)
        by_hand_input = design.update(t, by_hand_gain)
        assert stepped.model == by_hand_model and stepped.gain == by_hand_gain and stepped.input == by_hand_input
        model, u = stepped.model, stepped.input.u
        history = design.window([*history, t])
        trials.append(t)
    assert len(history) == min(len(trials), design.memory or len(trials))
