"""The scripted plans' runner: named phases in order, the current one and its step count."""

from __future__ import annotations

import numpy as np
import pytest

from demolearn.demos.scripted.phases import Phases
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
