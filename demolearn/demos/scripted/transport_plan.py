"""Motion primitives of the scripted Transport demonstrator: geometry, steps and arm scripts.

Each arm's plan is a queued `phases.Phases` whose phases are `Step`s; its `ArmScript` turns the
current step into the arm's action. A step names a world target pose (re-evaluated every
control step, so it tracks moving objects), a gripper command and a completion test. The script
detects stalls (no progress toward the target, typically an arm held at a joint limit by the
delta OSC controller) and hands them to a recovery callback that re-plans, e.g. by retreating
to a safe height and retrying with the other wrist branch.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from robosuite.utils import transform_utils as T

from demolearn.demos.scripted.phases import Phases
from demolearn.envs.robosuite_env import Obs

if TYPE_CHECKING:
    from demolearn.demos.scripted.base import ScriptedDemonstrator

DOWN = np.array([0.0, 0.0, -1.0])
Pose = tuple[np.ndarray, np.ndarray | None]
PoseFn = Callable[[Obs], Pose]


# ----------------------------------------------------------------------------------- geometry
def horizontal(v: np.ndarray) -> np.ndarray:
    """Unit vector of the horizontal part of `v` (world +x when `v` is vertical)."""
    h = np.array([v[0], v[1], 0.0], dtype=np.float64)
    n = float(np.linalg.norm(h))
    return h / n if n > 1e-9 else np.array([1.0, 0.0, 0.0])


def down_mat(closing: np.ndarray) -> np.ndarray:
    """Eef orientation pointing straight down whose fingers close along `closing`.

    In the frame of robosuite's `robotN_eef_quat` the fingers close along the eef y-axis and
    the approach direction is the eef z-axis.
    """
    c = horizontal(closing)
    return np.stack([np.cross(c, DOWN), c, DOWN], axis=1)


def oriented(closing: np.ndarray, approach: np.ndarray) -> np.ndarray:
    """Eef orientation closing along `closing` with the fingers pointing along `approach`."""
    c = np.asarray(closing, dtype=np.float64)
    c = c / np.linalg.norm(c)
    d = np.asarray(approach, dtype=np.float64)
    d = d - np.dot(d, c) * c
    d = d / np.linalg.norm(d)
    return np.stack([np.cross(c, d), c, d], axis=1)


def nearest_sign(axis: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """`axis` or `-axis`, whichever points along `ref` (a closing axis is symmetric)."""
    return axis if float(np.dot(axis, ref)) >= 0.0 else -axis


def rot_error(target: np.ndarray, current: np.ndarray) -> float:
    """Angle (rad) of the rotation taking `current` to `target`."""
    return float(np.linalg.norm(T.quat2axisangle(T.mat2quat(target @ current.T))))


# ----------------------------------------------------------------------------------- steps
@dataclass
class Step:
    """One phase of an arm's plan (declarative: its target, gripper and when it ends)."""

    name: str
    pose: PoseFn
    """World target (eef position, orientation or None to leave the wrist free)."""
    gripper: float
    """-1 open, +1 close."""
    tol: float | None = 0.01
    """Position tolerance that completes the step; None: the step is purely timed/conditional."""
    rot_tol: float | None = None
    """Orientation tolerance (rad) also required for completion."""
    min_steps: int = 0
    """Control steps the step lasts at least (e.g. closing the gripper)."""
    max_steps: int = 300
    """Beyond this the step counts as stalled (or simply ends when `timeout_ok`)."""
    speed: float = 1.0
    """Fraction of the arm's cruise speed."""
    until: Callable[[Obs], bool] | None = None
    """Extra completion condition (e.g. the other arm has grasped the hammer)."""
    abort: Callable[[Obs], bool] | None = None
    """Ends the step at once when true (e.g. the object slipped out of the fingers)."""
    on_abort: Callable[[Obs], None] | None = None
    """Runs instead of `on_done` when `abort` fired (typically re-plans); None: `on_done`."""
    on_enter: Callable[[Obs], None] | None = None
    """Runs when the step is entered (e.g. to anchor a hold at the pose the arm has then)."""
    on_done: Callable[[Obs], None] | None = None
    """Runs when the step completes; it may re-plan (push steps in front of the queue)."""
    timeout_ok: bool = False
    """Reaching `max_steps` or stalling just ends the step (waits, small corrections)."""
    gain: float | None = None
    """Proportional gain override (1.0 for gentle final descents onto objects)."""


StallHandler = Callable[["ArmScript", Obs, Step], None]


class ArmScript:
    """Runs one arm's plan, a queued `Phases` of `Step`s, and returns that arm's 7-dim action each control step."""

    stall_window: int = 40
    """Steps without 4 mm of progress (15 near a joint limit) that count as a stall."""
    gain: float = 1.6
    """Proportional gain on the last few centimetres (an operator pushing into the target)."""
    integral_gain: float = 0.08
    """Integral gain within 3 cm of a target: removes the controller's steady-state offset."""
    integral_max: float = 0.02

    def __init__(
        self, demo: ScriptedDemonstrator, arm: int, cruise: float, on_stall: StallHandler, lag: int = 0
    ) -> None:
        self.demo = demo
        self.damping = 1.0 / (1 + lag)
        """An operator who sees the robot `lag` steps late must correct more gently."""
        self.arm = arm
        self.cruise = cruise
        """Speed passed to `arm_action` for `Step.speed == 1` (already includes the operator)."""
        self.on_stall = on_stall
        self.phases: Phases[Step] = Phases(on_enter=self._entered)
        """The arm's plan: the current step, the control steps spent in it, the steps to come."""
        self.stalls = 0
        self._best = math.inf
        self._best_t = 0
        self._hold: Pose | None = None
        self._integral = np.zeros(3)
        self._gripper = -1.0
        self._limits = demo.joint_limits(arm)

    # ------------------------------------------------------------------ plan
    def plan(self, steps: Iterable[Step]) -> None:
        """Append steps to the plan."""
        self.phases.then((step.name, step) for step in steps)

    def interrupt(self, steps: Iterable[Step], retry_current: bool = False) -> None:
        """Run `steps` next (then the current step again when `retry_current`)."""
        self.phases.interrupt(((step.name, step) for step in steps), retry_current)

    @property
    def name(self) -> str:
        return self.phases.name

    # ------------------------------------------------------------------ control
    def _entered(self, name: str) -> None:
        """A new step: its progress toward the target starts again."""
        self._best, self._best_t = math.inf, 0
        self._integral = np.zeros(3)

    def _error(self, obs: Obs, pose: Pose) -> tuple[float, float]:
        pos, mat = pose
        dist = float(np.linalg.norm(np.asarray(pos) - self.demo.eef_pos(obs, self.arm)))
        rot = 0.0 if mat is None else rot_error(mat, self.demo.eef_mat(obs, self.arm))
        return dist, rot

    def _complete(self, step: Step, obs: Obs, pose: Pose) -> bool:
        if self.phases.t < step.min_steps:
            return False
        if step.tol is not None or step.rot_tol is not None:
            dist, rot = self._error(obs, pose)
            if step.tol is not None and dist > step.tol:
                return False
            if step.rot_tol is not None and rot > step.rot_tol:
                return False
        return step.until is None or step.until(obs)

    def near_joint_limit(self, obs: Obs, margin: float = 0.04) -> bool:
        q = np.asarray(obs[f"robot{self.arm}_joint_pos"])
        return bool(np.any(q < self._limits[:, 0] + margin) or np.any(q > self._limits[:, 1] - margin))

    def act(self, obs: Obs) -> np.ndarray:
        """The arm's action; advances through completed steps first."""
        plan = self.phases
        pose: Pose | None = None
        for _ in range(6):
            if plan.phase is None:
                if not plan.advance():
                    break
                assert plan.phase is not None
                if plan.phase.on_enter is not None:
                    plan.phase.on_enter(obs)
            step = plan.phase
            if step.abort is not None and step.abort(obs):
                plan.end()
                pose = None
                handler = step.on_abort or step.on_done
                if handler is not None:
                    handler(obs)
                continue
            pose = step.pose(obs)
            if not self._complete(step, obs, pose):
                break
            plan.end()
            pose = None
            if step.on_done is not None:
                step.on_done(obs)
        if plan.phase is None or pose is None:
            if self._hold is None:
                self._hold = (self.demo.eef_pos(obs, self.arm), self.demo.eef_mat(obs, self.arm))
            return self.demo.arm_action(obs, self._hold[0], self._hold[1], self._gripper, self.arm)
        step = plan.phase
        self._hold = None
        self._gripper = step.gripper
        plan.tick()
        self._watch(obs, step, pose)
        eef = self.demo.eef_pos(obs, self.arm)
        err = np.asarray(pose[0]) - eef
        if step.tol is not None and float(np.linalg.norm(err)) < 0.03:
            self._integral += self.integral_gain * self.damping * err
            norm = float(np.linalg.norm(self._integral))
            if norm > self.integral_max:
                self._integral *= self.integral_max / norm
        gain = (self.gain if step.gain is None else step.gain) * self.damping
        target = eef + gain * err + self._integral
        return self.demo.arm_action(obs, target, pose[1], step.gripper, self.arm, speed=self.cruise * step.speed)

    def _watch(self, obs: Obs, step: Step, pose: Pose) -> None:
        """Stall detection: no progress for a while, or the step ran out of time."""
        stalled = self.phases.t > step.max_steps
        if step.tol is not None:
            dist, rot = self._error(obs, pose)
            err = dist + 0.05 * rot
            if err < self._best - 0.004:
                self._best, self._best_t = err, self.phases.t
            window = 15 if self.near_joint_limit(obs) else self.stall_window
            stalled = stalled or self.phases.t - self._best_t > window
        if not stalled:
            return
        if step.timeout_ok:
            self.phases.end()
            if step.on_done is not None:
                step.on_done(obs)
            return
        self.stalls += 1
        self.on_stall(self, obs, step)

    def hold_here(self, obs: Obs) -> Pose:
        """The current eef pose (for waits)."""
        return self.demo.eef_pos(obs, self.arm), self.demo.eef_mat(obs, self.arm)
