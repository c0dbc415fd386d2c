"""Scripted PickPlaceCan demonstrator: pick the can from the left bin, place it in its target bin.

The grasp machinery (approach, descend, close, verify, re-grasp after a miss, hesitations) is
`PickDemonstrator`'s. After a verified grasp the can is raised to a carry height, moved over
its target region of the right bin (`env.target_bin_placements[object_id]`), lowered, released,
and the gripper retreats so that the success check (can in region, gripper away) fires.

The `toss` variant (Can-Paired) grasps the same way, then swings the can past the outer edge
of the left bin and lets go with momentum so it falls off the workspace.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np

from demolearn.demos.profiles import OperatorProfile
from demolearn.demos.scripted.base import register_demonstrator
from demolearn.demos.scripted.lift import GRIP_CLOSE, GRIP_OPEN, GRIP_SITE, PickDemonstrator
from demolearn.demos.scripted.phases import PhaseFn
from demolearn.envs.robosuite_env import Obs, RobosuiteEnv

CAN_BODY = "Can_main"
CARRY_Z = 1.0
"""Nominal grip-site height while carrying (the can's bottom clears the bin walls)."""
RELEASE_CAN_Z = 0.94
"""Can-centre height at which the can is let go over the target region."""
OUT_Z = 0.65
"""A can below this height has fallen off the workspace (bins' floor is at 0.8)."""
WALL_NEAR = 0.07
"""A can centre closer than this to a bin wall is grasped with the fingers along the wall."""
PLACE_INSET = np.array([0.037, 0.047])
"""Place point's offset from the target region's inner corner (clear of the dividers)."""


@register_demonstrator
class CanDemonstrator(PickDemonstrator):
    """PickPlaceCan: grasp the can from above, carry it over the right bin's target region."""

    task = "can"
    variants = ("success", "toss")
    half_width = 0.025
    grasp_z_offset = 0.005
    clear_height = 0.05
    top_height = 0.035
    xy_gate = 0.008
    approach_height = 0.08
    cruise_speed = 1.0
    descend_speed = 0.8
    close_steps = 7
    time_budget = 450
    carry_window = 60
    hesitation_points: ClassVar[tuple[str, ...]] = ("approach", "descend", "transport", "lower")

    def __init__(
        self, env: RobosuiteEnv, profile: OperatorProfile, rng: np.random.Generator, variant: str = "success"
    ) -> None:
        super().__init__(env, profile, rng, variant)
        task_env: Any = self.task_env  # robosuite PickPlaceCan
        s = self._spread()
        # place point in the target quarter-bin, near its corner closest to the robot: the
        # region's centre is at the edge of the arm's reach (joint 4 limit)
        centre = np.array(task_env.target_bin_placements[task_env.object_id][:2])
        bin2 = np.asarray(task_env.bin2_pos[:2])
        quarter = np.asarray(task_env.bin_size[:2]) / 4
        corner = centre - np.sign(centre - bin2) * quarter
        inset = PLACE_INSET + self.rng.uniform(-0.012, 0.012, 2) * s
        self.place_xy = corner + np.sign(centre - corner) * inset
        self.carry_z = CARRY_Z + self.rng.uniform(0.0, 0.02) + self.rng.uniform(-0.01, 0.04) * s
        bin1 = np.asarray(task_env.bin1_pos)
        half = np.asarray(task_env.bin_size[:2]) / 2
        self.bin_boxes = [(bin1[:2] - half, bin1[:2] + half), (bin2 - half, bin2 + half)]
        # toss: swing past the left bin's outer (-y) edge, somewhere along its length
        self.toss_xy = np.array([bin1[0] + self.rng.uniform(-0.2, -0.1), bin1[1] - half[1] - 0.1])

    def object_pos(self) -> np.ndarray:
        return self.body_pos(CAN_BODY)

    def grasp_yaw(self) -> tuple[float, float]:
        """Upright can: any yaw, but close parallel to a bin wall it stands near; a can lying
        down is closed across its axis."""
        axis = self.body_mat(CAN_BODY)[:, 2]
        if abs(axis[2]) < 0.8:
            return math.atan2(axis[1], axis[0]) + math.pi / 2, math.pi
        pos = self.object_pos()
        for box in range(2):
            if self._in_box(pos, box):
                low, high = self.bin_boxes[box]
                walls = np.minimum(pos[:2] - low, high - pos[:2])
                if box:  # the right bin's dividers cross at its centre
                    walls = np.minimum(walls, np.abs(pos[:2] - (low + high) / 2))
                if walls.min() < WALL_NEAR:  # close along the wall (world x for a y-wall)
                    return (0.0 if walls[1] < walls[0] else math.pi / 2), math.pi
        return 0.0, 2 * math.pi

    def _grip_to_can(self) -> float:
        return float(np.linalg.norm(self.site_pos(GRIP_SITE) - self.object_pos()))

    def _dropped(self) -> bool:
        return self._grip_to_can() > 0.06

    # ------------------------------------------------------------------ carrying
    def carry_phases(self) -> list[tuple[str, PhaseFn]]:
        """Carry the can over its target region, lower it, let go and rise (or toss it)."""
        return [
            ("transport", self._transport),
            ("lower", self._lower),
            ("open", self._open),
            ("retreat", self._retreat),
            ("toss_release", self._toss_release),
        ]

    def _transport(self, obs: Obs) -> np.ndarray:
        """Raise to carry height, then move over the place (or toss) point."""
        if self._dropped():
            self.phases.enter("release")
            return self.goto(obs, self.eef_pos(obs), GRIP_OPEN)[0]
        eef = self.eef_pos(obs)
        goal_xy = self.toss_xy if self.variant == "toss" else self.place_xy
        target = np.r_[goal_xy, self.carry_z]
        if eef[2] < self.carry_z - 0.05:  # clear the bin walls before moving sideways
            target[:2] = eef[:2] + 0.15 * (goal_xy - eef[:2])
        if self.variant == "toss":
            action, _ = self.goto(obs, target, GRIP_CLOSE, speed=1.5)
            if eef[1] < self.bin_boxes[0][0][1] + 0.03:  # over the edge: let go while swinging
                self.phases.enter("toss_release")
            return action
        action, _ = self.goto(obs, target, GRIP_CLOSE, speed=self.cruise_speed)
        xy_err = float(np.linalg.norm(goal_xy - eef[:2]))
        if self.reached("transport", obs, xy_err, 0.03):
            self.phases.enter("lower")
        return action

    def _lower(self, obs: Obs) -> np.ndarray:
        """Lower the can into the target region until it is low enough to let go."""
        if self._dropped():
            self.phases.enter("retreat" if self._in_target() else "release")
            return self.goto(obs, self.eef_pos(obs), GRIP_OPEN)[0]
        can = self.object_pos()
        target = np.r_[self.place_xy, self.eef_pos(obs)[2] - (can[2] - RELEASE_CAN_Z) - 0.01]
        action, _ = self.goto(obs, target, GRIP_CLOSE, speed=self.descend_speed)
        over = float(np.linalg.norm(can[:2] - self.place_xy)) < min(self._tol(0.015), 0.025)
        low = can[2] - RELEASE_CAN_Z < self._tol(0.01)
        if self.reached("lower", obs, 0.0 if over and low else 1.0, 0.01):
            self.phases.enter("open")
        return action

    def _open(self, obs: Obs) -> np.ndarray:
        """Open the gripper in place."""
        action, _ = self.goto(obs, self.eef_pos(obs), GRIP_OPEN)
        if self.phases.t >= 4:
            self.holding = False
            self.phases.enter("retreat")
        return action

    def _retreat(self, obs: Obs) -> np.ndarray:
        """Rise away from the released can (success needs the gripper clear of it)."""
        target = np.r_[self.eef_pos(obs)[:2], self.carry_z]
        action, _ = self.goto(obs, target, GRIP_OPEN, speed=self.cruise_speed)
        if self.phases.t > 25 and not self._in_target():  # it bounced out: pick it up again
            self._new_attempt()
            self.phases.enter("approach")
        return action

    def _toss_release(self, obs: Obs) -> np.ndarray:
        """Keep swinging outward with the gripper open so the can flies off the edge."""
        target = np.r_[self.toss_xy + np.array([0.0, -0.1]), self.carry_z + 0.03]
        self.holding = False
        return self.goto(obs, target, GRIP_OPEN, speed=1.5)[0]

    # ------------------------------------------------------------------ geometry / ending
    def _in_box(self, pos: np.ndarray, box: int, margin: float = 0.0) -> bool:
        low, high = self.bin_boxes[box]
        return bool(np.all(pos[:2] > low - margin) and np.all(pos[:2] < high + margin))

    def _in_target(self) -> bool:
        return not self.task_env.not_in_bin(self.object_pos(), self.task_env.object_id)

    def out_of_workspace(self) -> bool:
        """The can is off both bins and falling, or already below the bins' floor."""
        pos = self.object_pos()
        off_bins = not (self._in_box(pos, 0, 0.03) or self._in_box(pos, 1, 0.03))
        return bool(pos[2] < OUT_Z or (off_bins and pos[2] < 0.7))

    def finished(self) -> bool:
        return self.variant == "toss" and self.out_of_workspace()

    def object_lost(self) -> bool:
        return self.variant == "success" and bool(self.object_pos()[2] < OUT_Z + 0.1)
