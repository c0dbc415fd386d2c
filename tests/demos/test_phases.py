"""The scripted plans' runner: named phases, the current one and its step count; named and queued plans."""

from __future__ import annotations

import numpy as np
import pytest

from demolearn.demos.scripted.phases import IDLE, Phases
from demolearn.envs.robosuite_env import Obs


class _Plan:
    """Three phases: `a` runs two steps, then `b` runs until told to go back to `a`."""

    def __init__(self, entered_at: int = 0) -> None:
        self.entered: list[str] = []
        self.phases = Phases(
            [("a", self._a), ("b", self._b), ("c", self._c)], on_enter=self.entered.append, entered_at=entered_at
        )
        self.back = False

    def _a(self, obs: Obs) -> np.ndarray:
        if self.phases.t >= 2:
            self.phases.enter("b")
        return np.zeros(1)

    def _b(self, obs: Obs) -> np.ndarray:
        if self.back:
            self.phases.enter("a")
        return np.ones(1)

    def _c(self, obs: Obs) -> np.ndarray:
        return np.full(1, 2.0)

    def act(self, obs: Obs) -> np.ndarray:
        self.phases.tick()
        return self.phases.run(obs)


def test_phases_start_at_the_first_and_follow_the_transitions() -> None:
    plan = _Plan()
    assert plan.phases.name == "a" and plan.phases.t == 0 and not plan.entered
    actions = [float(plan.act({})[0]) for _ in range(4)]
    assert actions == [0.0, 0.0, 1.0, 1.0]  # `a` enters `b` on its 2nd step; `b` runs next step
    assert plan.entered == ["b"] and plan.phases.t == 2
    plan.back = True
    plan.act({})
    assert plan.phases.name == "a" and plan.phases.t == 0 and plan.entered == ["b", "a"]


def test_entered_at_sets_the_count_a_phase_starts_from() -> None:
    plan = _Plan(entered_at=-1)
    plan.phases.enter("b")
    assert plan.phases.t == -1
    plan.phases.tick()
    assert plan.phases.t == 0


def test_an_unknown_phase_is_refused_with_the_plan_named() -> None:
    with pytest.raises(KeyError, match="no phase 'd'.*a, b, c"):
        _Plan().phases.enter("d")


def test_a_queued_plan_is_idle_until_advanced_and_enters_its_phases_in_order() -> None:
    entered: list[str] = []
    plan: Phases[int] = Phases(on_enter=entered.append)
    assert plan.name == IDLE and plan.phase is None and not plan.advance()
    plan.then([("a", 1), ("b", 2)])
    plan.then([("c", 3)])  # extends the plan at run time
    assert plan.advance() and (plan.name, plan.phase, plan.t) == ("a", 1, 0)
    plan.tick()
    plan.tick()
    assert plan.t == 2
    plan.end()
    assert plan.name == IDLE and plan.phase is None
    assert plan.advance() and (plan.name, plan.t) == ("b", 0)
    assert entered == ["a", "b"] and [name for name, _ in plan.queue] == ["c"]


def test_an_interrupt_runs_its_phases_next_then_optionally_the_interrupted_one_afresh() -> None:
    entered: list[str] = []
    plan: Phases[int] = Phases(on_enter=entered.append)
    plan.then([("a", 1), ("b", 2)])
    plan.advance()
    plan.tick()
    plan.interrupt([("x", 10), ("y", 11)], retry_current=True)
    assert plan.phase is None and [name for name, _ in plan.queue] == ["x", "y", "a", "b"]
    order = []
    while plan.advance():
        order.append((plan.name, plan.t))
        plan.end()
    assert order == [("x", 0), ("y", 0), ("a", 0), ("b", 0)]
    assert entered == ["a", "x", "y", "a", "b"]


def test_an_interrupt_without_retry_drops_the_current_phase_and_drop_unqueues_a_prefix() -> None:
    plan: Phases[int] = Phases()
    plan.then([("a", 1), ("b_1", 2), ("b_2", 3), ("c", 4), ("b_3", 5)])
    plan.advance()
    plan.interrupt([("x", 10)])
    plan.drop(lambda name, _: name.startswith("b_"))  # nothing dropped: `x` is at the front
    assert [name for name, _ in plan.queue] == ["x", "b_1", "b_2", "c", "b_3"]
    plan.advance()
    plan.end()
    plan.drop(lambda name, _: name.startswith("b_"))  # only the front run of matches
    assert [name for name, _ in plan.queue] == ["c", "b_3"]
