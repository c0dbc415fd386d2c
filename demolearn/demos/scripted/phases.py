"""Lift's, Can's, Square's and Tool Hang's plans: an ordered list of named phases, one runner.

A demonstrator writes its plan as a list of `(name, method)` pairs in the order the task's
description gives them (approach, descend, close, lift, ...). Each method is one phase: it
returns the control step's action and, once the phase's done-condition holds, names the phase
that follows with `Phases.enter` (a miss, a slip or a hesitation names an earlier one). The
runner holds the plan, the current phase and the steps spent in it; `run` calls the current
phase. Transport's two arms each walk a queue of declarative `transport_plan.Step`s instead
(see there), as their plans are re-built while they run.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np

from demolearn.envs.robosuite_env import Obs

PhaseFn = Callable[[Obs], np.ndarray]
"""One phase: the action for the current simulator state (and, when done, `enter` the next)."""


class Phases:
    """A plan's named phases, the current one and the control steps spent in it.

    `t` counts the calls of `tick` in the current phase, from `entered_at` right after `enter`
    (a demonstrator ticks before it runs the phase: with 0, a phase's first step is its step 1).
    The plan's first phase is current from the start, without an `enter`, with `t` at 0.
    """

    def __init__(
        self, plan: Iterable[tuple[str, PhaseFn]], on_enter: Callable[[str], None] | None = None, entered_at: int = 0
    ) -> None:
        self.plan: dict[str, PhaseFn] = dict(plan)
        self.name = next(iter(self.plan))
        """The current phase."""
        self.t = 0
        self._on_enter = on_enter
        self._entered_at = entered_at

    def enter(self, name: str) -> None:
        """Make `name` the current phase (its step count starts again); runs `on_enter`."""
        if name not in self.plan:
            raise KeyError(f"no phase '{name}' in the plan ({', '.join(self.plan)})")
        self.name, self.t = name, self._entered_at
        if self._on_enter is not None:
            self._on_enter(name)

    def tick(self) -> None:
        """Count one more control step in the current phase."""
        self.t += 1

    def run(self, obs: Obs) -> np.ndarray:
        """The current phase's action (which may enter another phase)."""
        return self.plan[self.name](obs)
