"""Scripted two-arm Transport demonstrator (robosuite `TwoArmTransport`, opposed Pandas).

Scene (env_configuration "opposed"): robot0 stands at y = -0.81 facing +y, in front of the
start bin (x = +0.2) that holds the hammer under a lid; robot1 stands at y = +0.81 facing -y,
in front of the target bin (x = -0.2, holding the trash cube) and the trash bin (x = +0.2).
Neither arm can reach the other table, so the demonstration is the paper's handover:

* arm 0 lifts the lid off by its handle, sets it on the free half of its table, grasps the
  hammer handle on the part nearest to itself and presents the hammer between the tables,
  handle along the y axis;
* arm 1 meanwhile drops the trash cube into the trash bin, then grasps the presented handle on
  its own side; arm 0 lets go and retracts; arm 1 lowers the hammer into the target bin.

The operator profile (arm 0) and an optional `partner` profile (arm 1, for the paired MH
operators) shape speeds, approach heights, grasp points, the hand-over point, the order of the
sub-tasks (parallel, lid first or trash first), hesitations and missed grasps.

Each arm's plan is a queued `phases.Phases` (the runner of every scripted plan) whose phases
are declarative `transport_plan.Step`s, run by the arm's `transport_plan.ArmScript`; the plans
are extended and interrupted while they run. They are built from three modules:
`transport_geometry` (scene constants, grasp poses, the level hold), `transport_skills` (pick,
carry, wait and stall recovery, with re-planning) and `transport_steps` (the step lists of the
four sub-tasks). This module draws the episode's strategy from the two profiles, orders the
sub-tasks and runs the two arms' scripts.
"""

from __future__ import annotations

from functools import partial
from typing import ClassVar

import numpy as np

from demolearn.demos.profiles import OperatorProfile
from demolearn.demos.scripted.base import ScriptedDemonstrator, register_demonstrator
from demolearn.demos.scripted.transport_geometry import Scene, on_floor
from demolearn.demos.scripted.transport_plan import Step
from demolearn.demos.scripted.transport_skills import ArmSkills
from demolearn.demos.scripted.transport_steps import Cues, Strategy, TransportSteps, spread_uniform
from demolearn.envs.robosuite_env import Obs, RobosuiteEnv

TEMPO_STD = 0.12
"""Spread of an operator's overall tempo from one demonstration to the next."""


@register_demonstrator
class TransportDemonstrator(ScriptedDemonstrator):
    """Lid off, hammer out (arm 0); trash out (arm 1); handover; hammer into the target bin."""

    task = "transport"
    partner: ClassVar[OperatorProfile | None] = None
    """Profile of the arm-1 operator when the class is used without the `partner` keyword."""
    pace: ClassVar[float] = 1.0
    """Cruise speed (fraction of the controller's 0.05 m/step) of a speed-1.0 operator."""

    def __init__(
        self,
        env: RobosuiteEnv,
        profile: OperatorProfile,
        rng: np.random.Generator,
        variant: str = "success",
        partner: OperatorProfile | None = None,
    ) -> None:
        super().__init__(env, profile, rng, variant)
        self.partner_profile = partner or type(self).partner or profile
        self.profiles = (profile, self.partner_profile)
        neutral = (-self.base_mat(0)[:, 1], -self.base_mat(1)[:, 1])
        self.scene = Scene(
            head_half=float(self.geom_size("payload_head")[1]), neutral=neutral, home=(self._home(0), self._home(1))
        )
        cruise = [self._cruise(arm) for arm in range(2)]
        self.strategy = self._choose_strategy()
        self.cues = Cues(rng)
        self.skills = ArmSkills(
            self, self.profiles, rng, self.scene, cruise, self.strategy.approach_h, self.strategy.via
        )
        self.steps = TransportSteps(self.task_env.transport, self.skills, self.cues, self.strategy, self.scene)
        self._planned = False

    def _home(self, arm: int) -> np.ndarray:
        """0.45 m in front of the arm's base, at z 1.0."""
        base = self.base_pos(arm)
        return np.r_[(base + 0.45 * self.base_mat(arm)[:, 0])[:2], 1.0]

    # ------------------------------------------------------------------ strategy
    def _cruise(self, arm: int) -> float:
        """Cruise speed passed to `arm_action` (which multiplies in arm 0's profile speed)."""
        tempo = float(np.clip(self.rng.normal(1.0, TEMPO_STD), 0.7, 1.3))
        return self.pace * tempo * self.profiles[arm].speed / self.profile.speed

    def _choose_strategy(self) -> Strategy:
        """The episode's strategy (every draw is scaled by the operators' strategy spread)."""
        u = partial(spread_uniform, self.rng, self.profiles)
        spread = 0.5 * (self.profiles[0].strategy_spread + self.profiles[1].strategy_spread)
        order = "parallel"
        if self.rng.random() < 0.5 * spread:
            order = str(self.rng.choice(["lid_first", "trash_first"]))
        approach_h = (0.08 + u(-0.02, 0.05, 0), 0.08 + u(-0.02, 0.05, 1))
        via = (
            self.rng.random() < 0.5 * self.profiles[0].strategy_spread,
            self.rng.random() < 0.5 * self.profiles[1].strategy_spread,
        )
        lid_offset = u(-0.025, 0.025, 0)
        lid_place = np.array([-0.2 + u(-0.06, 0.06, 0), -0.45 + u(-0.04, 0.04, 0)])
        grip_jitter = (u(-0.008, 0.008, 0), u(-0.008, 0.008, 1))
        handover = np.array([0.02 + u(-0.08, 0.08), -0.10 + u(-0.02, 0.02), 1.05 + u(-0.05, 0.05)])
        trash_alt_face = self.rng.random() < 0.3 * self.profiles[1].strategy_spread
        return Strategy(order, approach_h, via, lid_offset, lid_place, grip_jitter, handover, trash_alt_face)

    # ------------------------------------------------------------------ the two arms' plans
    def _plan_arm0(self) -> list[Step]:
        """Lid, then hammer up to the hand-over (after the partner's trash lift if trash first)."""
        steps: list[Step] = []
        if self.strategy.order == "trash_first":  # let the partner get going on the trash first
            steps.append(self.skills.wait(0, "wait_trash", self.cues.noticed("trash_lifted"), -1))
        return steps + self.steps.lid_steps() + self.steps.hammer_steps()

    def _plan_arm1(self) -> list[Step]:
        """Trash, then receive the hammer (after the partner's lid lift if lid first)."""
        steps: list[Step] = []
        if self.strategy.order == "lid_first":  # let the partner get going on the lid first
            steps.append(self.skills.wait(1, "wait_lid", self.cues.noticed("lid_lifted"), -1))
        return steps + self.steps.trash_steps() + self.steps.receive_steps()

    # ------------------------------------------------------------------ demonstrator API
    def act(self, obs: Obs) -> np.ndarray:
        scripts = self.skills.scripts
        if not self._planned:
            scripts[0].plan(self._plan_arm0())
            scripts[1].plan(self._plan_arm1())
            self._planned = True
        if on_floor(obs):  # an object fell between the tables: unrecoverable
            self.skills.failed = True
        action = np.concatenate([scripts[0].act(obs), scripts[1].act(obs)])
        self.cues.t += 1
        return action

    def gave_up(self) -> bool:
        return self.skills.failed

    def phase(self) -> tuple[str, str]:
        """Names of the steps the two arms are executing (for debugging and logs)."""
        return self.skills.scripts[0].name, self.skills.scripts[1].name
