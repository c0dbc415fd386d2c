"""Scripted Lift demonstrator, and the pick machinery it shares with Can.

`PickDemonstrator`'s plan (`phases.Phases`) runs over privileged object poses: approach a
pre-grasp pose above the object, descend, close, verify the grasp (finger gap and object height),
then the task's carry phases. A miss (deliberate, from the profile's
`miss_grasp_prob`, or accidental) is detected and followed by a re-open and a re-grasp. The
profile's `grasp_offset` shifts each attempt's aim point by a zero-mean Gaussian error, and its
`release_prob` makes an attempt let go of the object early (within `carry_window` steps of
lifting it), then re-grasp: the plan errors of the MG checkpoints (`demos.mg`).
Hesitations back off from a reached waypoint and approach it again. The profile's
`strategy_spread` varies approach height and direction, grasp point and grasp yaw branch.
"""

from __future__ import annotations

import math
from collections import deque
from typing import ClassVar

import numpy as np
from robosuite.utils import transform_utils as T

from demolearn.demos.profiles import OperatorProfile
from demolearn.demos.scripted.base import ScriptedDemonstrator, register_demonstrator, wrap
from demolearn.demos.scripted.phases import PhaseFn, Phases
from demolearn.envs.robosuite_env import Obs, RobosuiteEnv

GRIP_OPEN = -1.0
GRIP_CLOSE = 1.0
GRIP_SITE = "gripper0_right_grip_site"
SETTLE_WINDOW = 4
"""Steps over which the gripper's net motion decides whether it has settled."""
LAG_CAUTION = 0.3
"""Final-alignment gain is 1 / (1 + LAG_CAUTION * lag_steps): laggy operators go gently."""


def rot_z(angle: float) -> np.ndarray:
    """Rotation matrix about the world z-axis."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class PickDemonstrator(ScriptedDemonstrator):
    """Shared approach / descend / grasp / verify machinery of single-object pick tasks.

    The plan (`self.phases`) is the pick's phases with the task's `carry_phases` after the
    grasp check. Subclasses give the object pose (`object_pos`, `grasp_yaw`), its grasp
    geometry (class constants) and the carry phases, the first of them entered once the grasp
    is verified.
    """

    hesitation_points: ClassVar[tuple[str, ...]] = ("approach", "descend")
    """Waypoints at which a hesitation (back off, come again) can happen."""

    grasp_z_offset: float = 0.0
    """Height of the grasp point above the object's reference point (metres)."""
    half_width: float = 0.021
    """Half-width of the object across the fingers (for miss offsets and grasp detection)."""
    clear_height: float = 0.03
    """Height above the grasp point kept until the gripper is over the object (clears its top)."""
    xy_gate: float = 0.01
    """Centring error (times the profile's precision) below which the final descent starts."""
    top_height: float = 0.021
    """Height of the object's top above the grasp point."""
    approach_height: float = 0.07
    """Nominal height of the pre-grasp pose above the grasp point."""
    retry_height: float = 0.03
    """Height of the pre-grasp pose of a re-grasp."""
    cruise_speed: float = 0.7
    """Fraction of the profile's speed used between waypoints (the demonstrator's pace)."""
    descend_speed: float = 0.55
    """Fraction of the profile's speed used for the final descent."""
    close_steps: int = 10
    """Steps the gripper is held closed before the grasp is checked."""
    time_budget: int = 300
    """Steps (at profile speed 1) after which the demonstrator gives up."""
    max_attempts: int = 5
    """Grasp attempts before giving up."""
    carry_window: int = 5
    """An early release (profile `release_prob`) happens within this many steps of the grasp check."""

    def __init__(
        self, env: RobosuiteEnv, profile: OperatorProfile, rng: np.random.Generator, variant: str = "success"
    ) -> None:
        super().__init__(env, profile, rng, variant)
        self.t = 0
        carry = self.carry_phases()
        self.first_carry_phase = carry[0][0]
        """Phase entered once the grasp is verified."""
        self.phases = Phases(
            [
                ("approach", self._approach),
                ("descend", self._descend),
                ("close", self._close),
                ("check", self._check),
                *carry,
                ("release", self._release),
                ("backoff", self._backoff),
            ],
            on_enter=self._entered,
        )
        self._bumps = 0
        self.attempts = 0
        self.resume_phase = "approach"
        self.backoff_target: np.ndarray | None = None
        self.down_mat: np.ndarray | None = None
        self.closing_yaw0 = 0.0
        self.yaw_offset = 0.0
        self.grasp_mat: np.ndarray | None = None
        self.lift_ref: tuple[float, float] = (0.0, 0.0)
        self._eef_history: deque[np.ndarray] = deque(maxlen=SETTLE_WINDOW + 1)
        self.eef_speed = 1.0
        self.holding = False
        self._new_attempt()

    # ------------------------------------------------------------------ subclass hooks
    def object_pos(self) -> np.ndarray:
        """World position of the object's reference point."""
        raise NotImplementedError

    def grasp_yaw(self) -> tuple[float, float]:
        """World yaw for the closing axis and its symmetry period (2 pi: any yaw will do)."""
        return 0.0, 2 * math.pi

    def carry_phases(self) -> list[tuple[str, PhaseFn]]:
        """The task's phases after a verified grasp, in order (the first is entered then)."""
        raise NotImplementedError

    # ------------------------------------------------------------------ planning
    def _spread(self) -> float:
        return self.profile.strategy_spread

    def _new_attempt(self) -> None:
        """Draw this grasp attempt's strategy: approach offset/height, grasp offset, miss.

        The first attempt approaches from a spread-dependent direction and height; a re-grasp
        starts just above the object and keeps the grasp yaw.
        """
        s, rng = self._spread(), self.rng
        retry = self.attempts > 0
        angle = rng.uniform(0, 2 * math.pi)
        reach = 0.0 if retry else rng.uniform(0, 0.06) * s
        self.approach_offset = np.array([math.cos(angle), math.sin(angle), 0.0]) * reach
        self.approach_offset[2] = (
            self.retry_height
            if retry
            else self.approach_height + rng.uniform(-0.01, 0.03) + rng.uniform(-0.02, 0.05) * s
        )
        self.grasp_shift = rng.uniform(-0.008, 0.008) * s  # along the fingers' width (harmless)
        self.grasp_dz = rng.uniform(-0.004, 0.006) * s
        self.miss = bool(rng.random() < self.profile.miss_grasp_prob) and self.attempts < 2
        self.miss_kind = int(rng.integers(2))  # 0: beside the object, 1: above it
        # at most one hesitation per attempt, at a waypoint drawn now
        self.hesitate_at = (
            str(rng.choice(list(self.hesitation_points))) if rng.random() < self.profile.hesitation_prob else ""
        )
        # MG plan errors; drawn only when the profile has them, so other profiles' streams are unchanged
        self.aim_error = np.zeros(3)
        if self.profile.grasp_offset > 0:
            self.aim_error[:2] = rng.normal(0.0, self.profile.grasp_offset, 2)
        self.release_after = 0
        if self.profile.release_prob > 0 and rng.random() < self.profile.release_prob:
            self.release_after = int(rng.integers(1, self.carry_window + 1))
        self.carried = 0
        self.attempts += 1
        self.grasp_mat = None  # re-aimed at the object's current yaw by `act`

    def _choose_grasp_mat(self, obs: Obs) -> np.ndarray:
        """Downward gripper orientation whose closing axis matches the object's grasp yaw.

        The symmetric branch closest to the gripper's current yaw is used; on the first
        attempt, with probability ~ spread/2, a neighbouring branch (multimodal grasps). The
        total twist stays within joint 7's comfortable range.
        """
        if self.down_mat is None:
            cur = self.eef_mat(obs)
            z_down = np.array([0.0, 0.0, -1.0])
            x = cur[:, 0] - z_down * float(cur[:, 0] @ z_down)
            x /= np.linalg.norm(x)
            self.down_mat = np.column_stack([x, np.cross(z_down, x), z_down])
            closing = self.down_mat @ (cur.T @ self.site_mat(GRIP_SITE)[:, 0])
            self.closing_yaw0 = math.atan2(closing[1], closing[0])
        first = self.attempts <= 1
        yaw, period = self.grasp_yaw()
        if period >= 2 * math.pi - 1e-6:  # yaw-free object: any twist, varied by strategy
            if first:
                self.yaw_offset = float(self.rng.uniform(-0.6, 0.6)) * self._spread()
        else:
            offset = self.yaw_offset + wrap(yaw - self.closing_yaw0 - self.yaw_offset, period)
            if first and self.rng.random() < 0.5 * self._spread():
                alt = offset + period * (1 if self.rng.random() < 0.5 else -1)
                offset = alt if abs(alt) < 1.7 else offset
            if abs(offset) > 2.0:
                offset -= math.copysign(period, offset)
            self.yaw_offset = offset
        return rot_z(self.yaw_offset) @ self.down_mat

    def _closing_axis(self) -> np.ndarray:
        axis = self.site_mat(GRIP_SITE)[:, 0].copy()
        axis[2] = 0.0
        return axis / max(float(np.linalg.norm(axis)), 1e-9)

    def grasp_point(self) -> np.ndarray:
        """Where the grip site closes this attempt (off-target when a miss was drawn)."""
        width_dir = np.cross([0.0, 0.0, 1.0], self._closing_axis())
        point = self.object_pos() + np.array([0.0, 0.0, self.grasp_z_offset + self.grasp_dz])
        point = point + width_dir * self.grasp_shift + self.aim_error
        if self.miss and self.miss_kind == 0:
            point = point + width_dir * (self.half_width + 0.035)
        elif self.miss:
            point = point + np.array([0.0, 0.0, self.half_width + 0.03])
        return point

    # ------------------------------------------------------------------ step machinery
    def _entered(self, phase: str) -> None:
        self._bumps = 0

    def _tol(self, base: float) -> float:
        return base * self.profile.precision

    def goto(
        self,
        obs: Obs,
        target: np.ndarray,
        grip: float,
        speed: float = 1.0,
        mat: np.ndarray | None = None,
        fine: bool = False,
    ) -> tuple[np.ndarray, float]:
        """Action toward `target` (grasp orientation unless `mat`), and the remaining distance.

        `fine` (final alignment) lowers the gain for an operator with reaction lag, who would
        otherwise overshoot and oscillate around the target.
        """
        eef = self.eef_pos(obs)
        err = np.asarray(target, dtype=np.float64) - eef
        caution = 1.0 / (1.0 + LAG_CAUTION * self.profile.lag_steps)
        command = eef + (caution if fine else 1.0) * err
        goal = mat if mat is not None else self.grasp_mat
        if goal is not None and caution < 1.0:  # turn part of the way (rotation lags too)
            cur = self.eef_mat(obs)
            rotvec = T.quat2axisangle(T.mat2quat(np.asarray(goal) @ cur.T))
            goal = T.quat2mat(T.axisangle2quat(caution * rotvec)) @ cur
        action = self.arm_action(obs, command, goal, grip, speed=speed)
        return action, float(np.linalg.norm(err))

    def reached(self, phase: str, obs: Obs, dist: float, tol: float) -> bool:
        """True when a waypoint is reached; sometimes (hesitation) back off and come again."""
        if dist > self._tol(tol):
            return False
        if phase == self.hesitate_at:
            self.hesitate_at = ""
            lateral = self.rng.normal(0, 1, 2)
            lateral *= self.rng.uniform(0.0, 0.02) / max(float(np.linalg.norm(lateral)), 1e-9)
            self.backoff_target = self.eef_pos(obs) + np.r_[lateral, self.rng.uniform(0.02, 0.04)]
            self.resume_phase = phase
            self.phases.enter("backoff")
            return False
        return True

    def finger_gap(self, obs: Obs) -> float:
        q = obs["robot0_gripper_qpos"]
        return float(q[0] - q[1])

    def act(self, obs: Obs) -> np.ndarray:
        self.t += 1
        self.phases.tick()
        if self.grasp_mat is None:
            self.grasp_mat = self._choose_grasp_mat(obs)
        eef = self.eef_pos(obs)
        self._eef_history.append(eef)
        if len(self._eef_history) > SETTLE_WINDOW:  # net motion per step (noise averages out)
            self.eef_speed = float(np.linalg.norm(eef - self._eef_history[0])) / SETTLE_WINDOW
        if self.phases.name == "check" or self.holding:
            self.carried += 1
            if self.carried == self.release_after:  # early release: let go, then grasp again
                self.holding = False
                self.phases.enter("release")
        return self.phases.run(obs)

    def _backoff(self, obs: Obs) -> np.ndarray:
        assert self.backoff_target is not None
        grip = GRIP_CLOSE if self.holding else GRIP_OPEN
        action, dist = self.goto(obs, self.backoff_target, grip, speed=0.6)
        if dist < 0.01 or self.phases.t > 8:
            self.phases.enter(self.resume_phase)
        return action

    def _approach(self, obs: Obs) -> np.ndarray:
        target = self.grasp_point() + self.approach_offset
        action, dist = self.goto(obs, target, GRIP_OPEN, speed=self.cruise_speed)
        assert self.grasp_mat is not None
        turn = T.mat2quat(self.grasp_mat @ self.eef_mat(obs).T)
        rot_err = float(np.linalg.norm(T.quat2axisangle(turn)))
        if self.reached("approach", obs, dist, 0.03) and rot_err < self._tol(0.15):
            self.phases.enter("descend")
        return action

    def _descend(self, obs: Obs) -> np.ndarray:
        """Descend to the grasp point: slanted from the approach offset, vertical at the end.

        The gripper stays `clear_height` above the grasp point until it is centred over it
        (with some hysteresis once low). If an open finger bumps into something on the way
        down (the object's top, a wall), it rises and centres again.
        """
        target = self.grasp_point()
        eef = self.eef_pos(obs)
        seen = np.mean(self._eef_history, axis=0)  # judged by eye: shaky hands average out
        xy_err = float(np.linalg.norm((target - seen)[:2]))
        low = eef[2] < target[2] + self.clear_height
        gate = self._tol(self.xy_gate) * (1.5 if low else 1.0)
        if xy_err > gate:
            target = target.copy()
            target[2] = max(target[2], min(eef[2], target[2] + self.clear_height))
        action, dist = self.goto(obs, target, GRIP_OPEN, speed=self.descend_speed, fine=True)
        bumped = eef[2] > self.grasp_point()[2] + self.top_height - 0.005 and self.gripper_touches()
        self._bumps = self._bumps + 1 if bumped else 0
        if self._bumps >= 3:
            self.approach_offset = np.array([0.0, 0.0, self.clear_height + 0.01])
            self.phases.enter("approach")
            return action
        seen_dist = float(np.linalg.norm(self.grasp_point() - seen))
        impatient = self.phases.t > 40 and seen_dist < self._tol(0.015)  # close enough: grab
        if self.profile.settle_before_grasp:  # at rest, judged over the last steps (history-dependent)
            ready = self.eef_speed < self._tol(0.0012) and self.reached("descend", obs, min(dist, seen_dist), 0.008)
        else:  # at the grasp point now: the current observation decides
            ready = self.reached("descend", obs, float(np.linalg.norm(self.grasp_point() - eef)), 0.008)
        if ready or impatient:
            self.phases.enter("close")
        return action

    def _close(self, obs: Obs) -> np.ndarray:
        action, _ = self.goto(obs, self.grasp_point(), GRIP_CLOSE, speed=0.3)
        if self.phases.t >= self.close_steps:
            width_dir = np.cross([0.0, 0.0, 1.0], self._closing_axis())
            off_centre = abs(float((self.object_pos() - self.site_pos(GRIP_SITE)) @ width_dir))
            if self.finger_gap(obs) < 0.3 * self.half_width or off_centre > 0.6 * self.half_width:
                self.phases.enter("release")  # closed on nothing, or on the object's edge
            else:
                self.lift_ref = (float(self.eef_pos(obs)[2]), float(self.object_pos()[2]))
                self.phases.enter("check")
        return action

    def _check(self, obs: Obs) -> np.ndarray:
        """Raise the object a little and confirm it follows the gripper."""
        target = np.r_[self.eef_pos(obs)[:2], self.lift_ref[0] + 0.06]
        action, _ = self.goto(obs, target, GRIP_CLOSE, speed=0.8)
        raised = float(self.eef_pos(obs)[2]) - self.lift_ref[0]
        followed = float(self.object_pos()[2]) - self.lift_ref[1]
        slipped = raised > 0.03 and followed < 0.5 * raised
        if self.finger_gap(obs) < 0.3 * self.half_width or slipped:
            self.phases.enter("release")
        elif raised > 0.02 and followed > 0.6 * raised:
            self.holding = True
            self.phases.enter(self.first_carry_phase)
        return action

    def _release(self, obs: Obs) -> np.ndarray:
        """Re-open after a miss (or a drop), rise, and draw a new attempt."""
        self.holding = False
        target = self.eef_pos(obs) + np.array([0.0, 0.0, 0.02])
        action, _ = self.goto(obs, target, GRIP_OPEN, speed=0.6)
        if self.phases.t >= 4:
            self._new_attempt()
            self.phases.enter("approach")
        return action

    # ------------------------------------------------------------------ episode end
    def gave_up(self) -> bool:
        """Out of time or attempts, or the object has left the table."""
        budget = self.time_budget / max(self.profile.speed, 0.05)
        return self.t > budget or self.attempts > self.max_attempts or self.object_lost()

    def object_lost(self) -> bool:
        """The object fell off the table (override for task geometry)."""
        return bool(self.object_pos()[2] < self.task_env.table_offset[2] - 0.05)


@register_demonstrator
class LiftDemonstrator(PickDemonstrator):
    """Lift: grasp the cube with the closing axis across two faces and raise it."""

    task = "lift"
    half_width = 0.021
    grasp_z_offset = 0.0

    def object_pos(self) -> np.ndarray:
        return self.body_pos(self.task_env.cube.root_body)

    def grasp_yaw(self) -> tuple[float, float]:
        """Close across two faces: the cube's yaw, modulo a quarter turn."""
        mat = self.body_mat(self.task_env.cube.root_body)
        return math.atan2(mat[1, 0], mat[0, 0]), math.pi / 2

    def carry_phases(self) -> list[tuple[str, PhaseFn]]:
        return [("carry", self._carry)]

    def _carry(self, obs: Obs) -> np.ndarray:
        """Raise the held cube until the task reports success."""
        target = np.r_[self.eef_pos(obs)[:2], self.lift_ref[0] + 0.15]
        action, _ = self.goto(obs, target, GRIP_CLOSE)
        return action
