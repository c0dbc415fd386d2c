"""The scripted demonstrators' plans: a sequence of named phases, one runner.

Every scripted plan is a sequence of named phases (approach, descend, close, lift, ...). The
runner, `Phases`, holds the current phase, the control steps spent in it (`t`) and what happens
on entering a phase (`on_enter`); a phase ends by entering the one that follows. The plan says
what follows in one of two ways:

* named (Lift, Can, Square, Tool Hang): the plan is a list of `(name, method)` pairs in the
  order the task's description gives them. Each method is one phase: it returns the control
  step's action (`run` calls the current one) and, once the phase's done-condition holds, names
  the phase that follows with `enter` (a miss, a slip or a hesitation names an earlier one).
* queued (each of Transport's two arms, whose phases are declarative `transport_plan.Step`s):
  the plan is a queue, extended (`then`) and interrupted (`interrupt`: a re-grasp, a stall
  recovery) while it runs. A phase that is done `end`s, and `advance` enters the next one.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable
from typing import Generic, TypeVar

import numpy as np

from demolearn.envs.robosuite_env import Obs

PhaseFn = Callable[[Obs], np.ndarray]
"""One phase of a named plan: the action for the current simulator state (and, when done, `enter` the next)."""
P = TypeVar("P")
"""What a phase is: a `PhaseFn` in a named plan, a `transport_plan.Step` in Transport's queued ones."""
IDLE = "idle"
"""The name of a queued plan with no current phase (before `advance`, and after `end`)."""


class Phases(Generic[P]):
    """A plan's named phases, the current one and the control steps spent in it.

    `t` counts the calls of `tick` in the current phase, from `entered_at` right after entering it
    (a demonstrator ticks before it runs the phase: with 0, a phase's first step is its step 1).
    A named plan's first phase is current from the start, without an `enter`, with `t` at 0; a
    queued plan (no named phases) is idle until `advance`.
    """

    def __init__(
        self,
        plan: Iterable[tuple[str, P]] = (),
        on_enter: Callable[[str], None] | None = None,
        entered_at: int = 0,
    ) -> None:
        self.plan: dict[str, P] = dict(plan)
        """The named phases `enter` picks from (empty for a queued plan)."""
        self.queue: deque[tuple[str, P]] = deque()
        """The queued phases to come, in order, as `(name, phase)`."""
        self.name = next(iter(self.plan), IDLE)
        """The current phase's name."""
        self.phase: P | None = self.plan.get(self.name)
        """The current phase (None while a queued plan is idle)."""
        self.t = 0
        self._on_enter = on_enter
        self._entered_at = entered_at

    def _begin(self, name: str, phase: P) -> None:
        self.name, self.phase, self.t = name, phase, self._entered_at
        if self._on_enter is not None:
            self._on_enter(name)

    def enter(self, name: str) -> None:
        """Make the named phase `name` current (its step count starts again); runs `on_enter`."""
        if name not in self.plan:
            raise KeyError(f"no phase '{name}' in the plan ({', '.join(self.plan)})")
        self._begin(name, self.plan[name])

    def tick(self) -> None:
        """Count one more control step in the current phase."""
        self.t += 1

    def run(self: Phases[PhaseFn], obs: Obs) -> np.ndarray:
        """The current phase's action (which may enter another phase)."""
        assert self.phase is not None
        return self.phase(obs)

    # ------------------------------------------------------------------ queued plans
    def then(self, phases: Iterable[tuple[str, P]]) -> None:
        """Queue `phases` after those already queued."""
        self.queue.extend(phases)

    def interrupt(self, phases: Iterable[tuple[str, P]], retry_current: bool = False) -> None:
        """End the current phase and run `phases` next (then the current phase again when `retry_current`)."""
        front = list(phases)
        if retry_current and self.phase is not None:
            front.append((self.name, self.phase))
        self.end()
        self.queue.extendleft(reversed(front))

    def drop(self, doomed: Callable[[str, P], bool]) -> None:
        """Unqueue the phases at the front of the queue while `doomed(name, phase)` holds."""
        while self.queue and doomed(*self.queue[0]):
            self.queue.popleft()

    def end(self) -> None:
        """End the current phase: the plan is idle until `advance` enters the next one."""
        self.name, self.phase = IDLE, None

    def advance(self) -> bool:
        """Enter the next queued phase (runs `on_enter`); False, still idle, when none is queued."""
        if not self.queue:
            return False
        self._begin(*self.queue.popleft())
        return True
