"""Step builders of the scripted Transport demonstrator, one per sub-task.

`TransportSteps` turns the episode's `Strategy` into each arm's `Step`s, made of the arm
skills of `transport_skills` (which re-plan misses, slips and stalls):

* lid (arm 0): lift it by its handle, set it on the free half of the table;
* hammer (arm 0): take the handle from the start bin, present the hammer level at the hand-over
  point, let go once the partner holds it, retract;
* trash (arm 1): drop the cube into the trash bin, again until it stays in;
* receive (arm 1): wait near the hand-over point, grasp the presented handle on its own side,
  pull it clear of the giver and lower the hammer into the target bin.

The two operators coordinate through `Cues`: one arm signals an event (lid lifted, hammer
presented...) and the other notices it after a reaction time.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from demolearn.demos.profiles import OperatorProfile
from demolearn.demos.scripted.transport_geometry import (
    CARRY_Z,
    GRASP_PITCH,
    RECEIVE_PITCH,
    TABLE_Z,
    Scene,
    closing_for,
    grasp_offset,
    hammer_axis,
    handle_grasp,
    level_hold,
    lid_grasp,
    over_bin,
    receive_mat,
    trash_grasp,
)
from demolearn.demos.scripted.transport_plan import Pose, PoseFn, Step
from demolearn.demos.scripted.transport_skills import MAX_RETRIES, ArmSkills
from demolearn.envs.robosuite_env import Obs

REACTION_STEPS = (3, 19)
"""Range of the steps an operator takes to react to the partner's cue (e.g. hammer presented)."""


@dataclass(frozen=True)
class Strategy:
    """Per-episode choices, drawn once from the two operators' `strategy_spread`."""

    order: str
    """Sub-task order: "parallel", "lid_first" (arm 1 waits for the lid) or "trash_first"."""
    approach_h: tuple[float, float]
    """Per arm, height of the pre-grasp pose above the grasp (along the approach direction)."""
    via: tuple[bool, bool]
    """Per arm, whether its first approach to each object detours from one side."""
    lid_offset: float
    """Grasp point along the lid's handle (m from its middle)."""
    lid_place: np.ndarray
    """Where (x, y) arm 0 sets the lid down."""
    grip_jitter: tuple[float, float]
    """Per arm, shift of the grasp on the hammer handle away from its centre (m)."""
    handover: np.ndarray
    """Eef point at which arm 0 presents the hammer."""
    trash_alt_face: bool
    """Arm 1 grasps the trash cube across the faces further from its neutral closing axis."""


def spread_uniform(
    rng: np.random.Generator,
    profiles: tuple[OperatorProfile, OperatorProfile],
    low: float,
    high: float,
    arm: int | None = None,
) -> float:
    """A uniform draw scaled by the strategy spread of `arm` (None: of both operators' mean).

    0 for a fixed strategy (a spread of 0).
    """
    spread = (
        profiles[arm].strategy_spread
        if arm is not None
        else 0.5 * (profiles[0].strategy_spread + profiles[1].strategy_spread)
    )
    return float(rng.uniform(low, high)) * spread


class Cues:
    """Coordination events between the two operators and the control step of each."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.events: dict[str, int] = {}
        """Control step at which each event (lid removed, hammer presented...) happened."""
        self.t = 0
        """Control steps so far (the demonstrator advances it)."""

    def signal(self, event: str) -> None:
        self.events.setdefault(event, self.t)

    def noticed(self, event: str) -> Callable[[], bool]:
        """Condition: `event` happened and the partner has had time to react to it.

        Two operators coordinate by watching each other; each cue is noticed after a reaction
        time drawn per cue (task-level timing, unlike the action-level lag of the filter).
        """
        delay = int(self.rng.integers(*REACTION_STEPS))
        return lambda: event in self.events and self.t - self.events[event] >= delay


class TransportSteps:
    """The sub-tasks' step lists, built from `skills` for the episode's `strategy`."""

    def __init__(self, bins: Any, skills: ArmSkills, cues: Cues, strategy: Strategy, scene: Scene) -> None:
        self.bins = bins
        """The scene's bins (robosuite's `TransportGroup`; heavy but free bodies, so their
        positions are read when a sub-task's steps are built)."""
        self.skills = skills
        self.cues = cues
        self.strategy = strategy
        self.scene = scene
        self.eef_pos, self.eef_mat = skills.eef_pos, skills.eef_mat

    # ------------------------------------------------------------------ arm 0: lid and hammer
    def lid_steps(self) -> list[Step]:
        """Lift the lid off by its handle, set it down on the free half of the table."""
        skills = self.skills
        a, place, neutral = 0, self.strategy.lid_place, self.scene.neutral[0]
        offset = self.strategy.lid_offset

        def lid_up(o: Obs) -> bool:
            return float(o["lid_handle_pos"][2]) > 0.995

        def lid_lifted(o: Obs) -> None:
            self.cues.signal("lid_lifted")

        steps = skills.pick(a, "lid", lambda o: lid_grasp(o, offset, neutral), CARRY_Z, lid_up, on_held=lid_lifted)
        lid_mat = closing_for(neutral, np.array([1.0, 0.0, 0.0]))
        carry = [
            skills.transit(a, "lid_transit", 1.0, lid_mat),
            Step("lid_carry", lambda o: (np.r_[place, CARRY_Z], lid_mat), 1, tol=0.02, rot_tol=0.2),
            Step(
                "lid_lower",
                lambda o: (np.r_[place, TABLE_Z + 0.05], lid_mat),
                1,
                tol=0.012,
                speed=0.7,
                max_steps=80,
                timeout_ok=True,
            ),
        ]
        steps += skills.holding(a, "lid", carry, self.lid_steps)

        def lid_off(o: Obs) -> None:
            self.cues.signal("lid_removed")

        steps.append(skills.fixed(a, -1.0, "lid_release", 6, on_done=lid_off))
        steps.append(
            Step("lid_retreat", lambda o: (np.r_[place, 1.0], lid_mat), -1, tol=0.03, max_steps=60, timeout_ok=True)
        )
        steps.append(skills.transit(a, "lid_transit_back", -1.0, lid_mat))
        return steps

    def hammer_steps(self) -> list[Step]:
        """Take the hammer from the start bin, present it level, let go once it is taken."""
        skills = self.skills
        a, hand, neutral = 0, self.strategy.handover, self.scene.neutral[0]
        jitter = self.strategy.grip_jitter[a]

        def hammer_grasp(o: Obs) -> Pose:
            return handle_grasp(o, grasp_offset(o, a, jitter), neutral, GRASP_PITCH)

        def hammer_up(o: Obs) -> bool:
            return float(o["payload_pos"][2]) > 0.94

        steps = skills.pick(a, "hammer", hammer_grasp, 1.02, hammer_up, min_z=1.0)
        toward = np.array([0.0, 1.0, 0.0])

        def present(o: Obs) -> Pose:
            return hand, level_hold(o, self.eef_mat(o, a), self.eef_pos(o, a), toward)

        def presented(o: Obs) -> None:
            self.cues.signal("presented")

        hold = [
            Step("hammer_present", present, 1, tol=0.012, rot_tol=0.08),
            Step(
                "hammer_settle",
                present,
                1,
                tol=0.015,
                min_steps=4,
                max_steps=25,
                until=lambda o: abs(float(hammer_axis(o)[2])) < 0.08,
                timeout_ok=True,
                on_done=presented,
            ),
            skills.wait(a, "hammer_wait_receiver", self.cues.noticed("received"), 1, pose=present),
        ]
        steps += skills.holding(a, "hammer", hold, self.hammer_steps)

        def released(o: Obs) -> None:
            self.cues.signal("released")

        steps.append(skills.fixed(a, -1.0, "hammer_release", 8))
        # straight up first: the hammer's face and claw stick out wider than the open fingers
        steps.append(skills.fixed(a, -1.0, "hammer_retract_up", 0, lift=0.07, on_done=released))
        steps.append(
            Step(
                "hammer_retract",
                lambda o: (hand + [0.0, -0.18, 0.09], None),
                -1,
                tol=0.03,
                max_steps=80,
                timeout_ok=True,
            )
        )
        return steps

    # ------------------------------------------------------------------ arm 1: trash, receive, place
    def trash_steps(self) -> list[Step]:
        """Drop the trash cube into the trash bin (again, if it bounces out)."""
        skills = self.skills
        a, neutral, alt_face = 1, self.scene.neutral[1], self.strategy.trash_alt_face

        def trash_up(o: Obs) -> bool:
            return float(o["trash_pos"][2]) > 0.95

        def lifted(o: Obs) -> None:
            self.cues.signal("trash_lifted")

        steps = skills.pick(
            a, "trash", lambda o: trash_grasp(o, neutral, alt_face), CARRY_Z, trash_up, on_held=lifted, min_z=1.0
        )
        # over the bin's half nearer the partner: further from the base, the arm is freer
        shift = spread_uniform(skills.rng, skills.profiles, -0.05, 0.05, a)
        drop = np.r_[np.asarray(self.bins.trash_bin_pos)[:2] + [shift, -0.04], CARRY_Z]
        # turn the wrist back to neutral on the way: a free wrist drifts toward joint 7's limit
        neutral_mat = closing_for(neutral, neutral)
        carry = [
            skills.transit(a, "trash_transit", 1.0, neutral_mat),
            Step("trash_carry", lambda o: (drop, neutral_mat), 1, tol=0.02),
            Step(
                "trash_lower",
                lambda o: (drop - [0, 0, 0.12], neutral_mat),
                1,
                tol=0.015,
                speed=0.5,
                max_steps=60,
                timeout_ok=True,
            ),
        ]
        steps += skills.holding(a, "trash", carry, self.trash_steps)
        steps.append(skills.fixed(a, -1.0, "trash_release", 6))

        def check(o: Obs) -> None:
            if bool(o["trash_in_trash_bin"]):
                self.cues.signal("trash_done")
                return
            skills.attempts["trash"] = skills.attempts.get("trash", 0) + 1
            if skills.attempts["trash"] > MAX_RETRIES:
                skills.failed = True
            else:  # the cube bounced out: pick it up again from where it lies
                skills.scripts[a].interrupt(self.trash_steps())

        steps.append(
            Step(
                "trash_check",
                lambda o: (drop, neutral_mat),
                -1,
                tol=None,
                min_steps=6,
                until=lambda o: bool(o["trash_in_trash_bin"]),
                max_steps=25,
                timeout_ok=True,
                on_done=check,
            )
        )
        return steps

    def receive_steps(self) -> list[Step]:
        """Wait near the hand-over point, take the hammer, lower it into the target bin."""
        skills = self.skills
        a, neutral, head_half = 1, self.scene.neutral[1], self.scene.head_half
        jitter = self.strategy.grip_jitter[a]
        recv_mat = receive_mat(neutral)
        wait_pos = self.strategy.handover + [0.0, 0.35, 0.12]
        steps = [
            Step(
                "to_handover", lambda o: (wait_pos, recv_mat), -1, tol=0.03, rot_tol=0.2, max_steps=200, timeout_ok=True
            ),
            skills.wait(a, "wait_present", self.cues.noticed("presented"), -1, pose=lambda o: (wait_pos, recv_mat)),
        ]

        def recv_grasp(o: Obs) -> Pose:
            return handle_grasp(o, grasp_offset(o, a, jitter), neutral, RECEIVE_PITCH)

        def received(o: Obs) -> None:
            self.cues.signal("received")

        # no lift: the giver still holds the hammer
        steps += skills.pick(a, "receive", recv_grasp, None, lambda o: True, on_held=received)
        steps.append(skills.wait(a, "wait_release", self.cues.noticed("released"), 1))
        withdraw: dict[str, Pose] = {}

        def pull(o: Obs) -> None:  # slide the hammer out along its axis, away from the giver
            withdraw["p"] = (self.eef_pos(o, a) + [0.0, 0.1, 0.02], self.eef_mat(o, a))

        withdrawing = Step(
            "hammer_withdraw", lambda o: withdraw["p"], 1, tol=0.02, on_enter=pull, max_steps=60, timeout_ok=True
        )
        keep: dict[str, np.ndarray] = {}

        def enter(o: Obs) -> None:
            keep["m"] = self.eef_mat(o, a)

        bin_xy = np.asarray(self.bins.target_bin_pos)[:2]

        def above_bin(z: float | None) -> PoseFn:
            return lambda o: (over_bin(o, self.eef_pos(o, a), bin_xy, head_half, z), keep["m"])

        carry = [
            withdrawing,
            Step("hammer_carry", above_bin(CARRY_Z), 1, tol=0.015, on_enter=enter),
            Step("hammer_lower", above_bin(None), 1, tol=0.015, speed=0.6, max_steps=40, timeout_ok=True),
        ]
        steps += skills.holding(a, "hammer", carry, skills.give_up)
        steps.append(skills.fixed(a, -1.0, "hammer_drop", 10))
        steps.append(skills.fixed(a, -1.0, "final_retreat", 0, lift=0.1))
        return steps
