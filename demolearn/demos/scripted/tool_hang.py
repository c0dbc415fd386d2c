"""Scripted Tool Hang demonstrator (privileged state)."""

from __future__ import annotations

import numpy as np

from demolearn.demos.profiles import OperatorProfile
from demolearn.demos.scripted.base import ScriptedDemonstrator, register_demonstrator
from demolearn.demos.scripted.tool_hang_plan import (
    Servo, Z, eef_target_for, ring_waypoint, rot, rot_angle, tool_mat, top_grasp_mat, unit,
)
from demolearn.envs.robosuite_env import Obs, RobosuiteEnv

OPEN, CLOSE = -1.0, 1.0


@register_demonstrator
class ToolHangDemonstrator(ScriptedDemonstrator):
    """Insert the frame into the stand, then hang the wrench's ring on the frame's hook."""

    task = "tool_hang"
    WP: dict[str, tuple[float, float, float, float, float]] = {
        # (along bar from hang site, up from bar axis, side, theta, psi) of the ring centre
        "stage": (-0.03, 0.05, 0.08, np.pi / 4, np.pi / 2),
        "pre": (-0.03, 0.035, 0.0, np.pi / 4, np.pi / 2),
        "corner": (0.0044, 0.0044, 0.0, np.pi / 4, np.pi / 2),
        "hung": (0.018, -0.004, 0.0, np.pi / 2, np.pi / 2),
        "release": (0.018, -0.005, 0.0, np.pi / 2, np.pi / 4),
    }

    def __init__(self, env: RobosuiteEnv, profile: OperatorProfile, rng: np.random.Generator,
                 variant: str = "success") -> None:
        super().__init__(env, profile, rng, variant)
        self.stage = "frame_above"
        self.t = 0
        self.t_stage = 0
        self.servo = Servo()
        self.frame_branch = 0
        self.bar_yaw = 0.0
        self.log: list[str] = []
        self._hold: np.ndarray | None = None
        self._hold_mat: np.ndarray | None = None
        self._s = 0.0
        self._fresh = False

    # ------------------------------------------------------------------ state
    def geom_pos(self, name: str) -> np.ndarray:
        return np.array(self.env.sim.data.geom_xpos[self.env.sim.model.geom_name2id(name)])

    def tube_centre(self) -> np.ndarray:
        return np.mean([self.geom_pos(f"stand_wall{i}") for i in range(4)], axis=0)

    def goto(self, stage: str) -> None:
        self.log.append(f"{self.t}:{stage}")
        self.stage = stage
        self.t_stage = -1
        self._fresh = True

    # ------------------------------------------------------------------ act
    def act(self, obs: Obs) -> np.ndarray:
        if self._fresh:
            self.servo.reset()
            self._hold, self._s, self._fresh = None, 0.0, False
        action = getattr(self, f"_{self.stage}")(obs)
        self.t += 1
        self.t_stage += 1
        return action

    def _move(self, obs: Obs, pos: np.ndarray, mat: np.ndarray, grip: float, speed: float = 1.0,
              integral: bool = False) -> np.ndarray:
        target = self.servo.target(pos, self.eef_pos(obs)) if integral else pos
        return self.arm_action(obs, target, mat, grip, speed=speed)

    def _obj_move(self, obs: Obs, point: np.ndarray, obj_mat: np.ndarray, target: np.ndarray,
                  target_mat: np.ndarray, grip: float, speed: float = 1.0) -> np.ndarray:
        pos, mat = eef_target_for(self.eef_pos(obs), self.eef_mat(obs), point, obj_mat, target, target_mat)
        pos = pos + self.servo.target(target, point) - target
        return self.arm_action(obs, pos, mat, grip, speed=speed)

    # ------------------------------------------------------------------ frame
    def frame_grasp_mat(self) -> np.ndarray:
        mat = top_grasp_mat(self.body_mat("frame_root")[:, 0])
        return mat @ rot(Z, np.pi) if self.frame_branch else mat

    def _frame_above(self, obs: Obs) -> np.ndarray:
        target = self.geom_pos("frame_grip_frame") + np.array([0, 0, 0.08])
        mat = self.frame_grasp_mat()
        if np.linalg.norm(target - self.eef_pos(obs)) < 0.015 and rot_angle(mat, self.eef_mat(obs)) < 0.1:
            self.goto("frame_descend")
        return self._move(obs, target, mat, OPEN)

    def _frame_descend(self, obs: Obs) -> np.ndarray:
        target = self.geom_pos("frame_grip_frame") + np.array([0, 0, 0.005])
        if np.linalg.norm(target - self.eef_pos(obs)) < 0.006:
            self.goto("frame_close")
        return self._move(obs, target, self.frame_grasp_mat(), OPEN, speed=0.5, integral=True)

    def _frame_close(self, obs: Obs) -> np.ndarray:
        if self._hold is None:
            self._hold, self._hold_mat = self.eef_pos(obs), self.eef_mat(obs)
        if self.t_stage >= 12:
            self.goto("frame_lift")
        return self.arm_action(obs, self._hold, self._hold_mat, CLOSE)

    def _frame_lift(self, obs: Obs) -> np.ndarray:
        if self._hold is None:
            self._hold, self._hold_mat = self.eef_pos(obs), self.eef_mat(obs)
        target = np.array([self._hold[0], self._hold[1], 1.2])
        if self.eef_pos(obs)[2] > 1.15:
            self.goto("frame_turn")
        return self.arm_action(obs, target, self._hold_mat, CLOSE)

    def frame_target_mat(self) -> np.ndarray:
        b = rot(Z, self.bar_yaw)[:, 0]
        return np.column_stack([b, np.cross(Z, b), Z])

    def _frame_tip_move(self, obs: Obs, target: np.ndarray, speed: float = 1.0) -> np.ndarray:
        return self._obj_move(obs, self.site_pos("frame_tip_site"), self.body_mat("frame_root"), target,
                              self.frame_target_mat(), CLOSE, speed)

    def _frame_turn(self, obs: Obs) -> np.ndarray:
        target = self.tube_centre() * [1, 1, 0] + np.array([0, 0, 1.03])
        tip = self.site_pos("frame_tip_site")
        if (rot_angle(self.body_mat("frame_root"), self.frame_target_mat()) < 0.05
                and np.linalg.norm(tip - target) < 0.01):
            self.goto("frame_align")
        return self._frame_tip_move(obs, target)

    def _frame_align(self, obs: Obs) -> np.ndarray:
        target = self.tube_centre() * [1, 1, 0] + np.array([0, 0, 0.975])
        tip = self.site_pos("frame_tip_site")
        if np.linalg.norm((tip - target)[:2]) < 0.0015 and abs(tip[2] - target[2]) < 0.01:
            self.goto("frame_lower")
        return self._frame_tip_move(obs, target, speed=0.5)

    def _frame_lower(self, obs: Obs) -> np.ndarray:
        tip = self.site_pos("frame_tip_site")
        target = self.tube_centre() * [1, 1, 0] + np.array([0, 0, max(tip[2] - 0.01, 0.812)])
        if tip[2] < 0.824 and self.env.env._check_frame_assembled():
            self.goto("frame_release")
        return self._frame_tip_move(obs, target, speed=0.5)

    def _frame_release(self, obs: Obs) -> np.ndarray:
        if self._hold is None:
            self._hold, self._hold_mat = self.eef_pos(obs), self.eef_mat(obs)
        if self.t_stage >= 10:
            self.goto("frame_retreat")
        return self.arm_action(obs, self._hold, self._hold_mat, OPEN)

    def _frame_retreat(self, obs: Obs) -> np.ndarray:
        if self._hold is None:
            self._hold, self._hold_mat = self.eef_pos(obs), self.eef_mat(obs)
        target = self._hold - 0.10 * self._hold_mat[:, 2] + np.array([0, 0, 0.05])
        if np.linalg.norm(target - self.eef_pos(obs)) < 0.02:
            self.goto("tool_reorient")
        return self.arm_action(obs, target, self._hold_mat, OPEN)

    def _tool_reorient(self, obs: Obs) -> np.ndarray:
        if self._hold is None:
            self._hold = self.eef_pos(obs)
        mat = self.tool_grasp_mat()
        if rot_angle(mat, self.eef_mat(obs)) < 0.15:
            self.goto("tool_above")
        return self.arm_action(obs, self._hold, mat, OPEN)

    # ------------------------------------------------------------------ tool
    def tool_grasp_mat(self) -> np.ndarray:
        return top_grasp_mat(-self.body_mat("tool_root")[:, 1])

    def _tool_above(self, obs: Obs) -> np.ndarray:
        target = self.geom_pos("tool_grip_g0") + np.array([0, 0, 0.10])
        mat = self.tool_grasp_mat()
        if np.linalg.norm(target - self.eef_pos(obs)) < 0.015 and rot_angle(mat, self.eef_mat(obs)) < 0.1:
            self.goto("tool_descend")
        return self._move(obs, target, mat, OPEN)

    def _tool_descend(self, obs: Obs) -> np.ndarray:
        target = self.geom_pos("tool_grip_g0")
        if np.linalg.norm(target - self.eef_pos(obs)) < 0.006:
            self.goto("tool_close")
        return self._move(obs, target, self.tool_grasp_mat(), OPEN, speed=0.5, integral=True)

    def _tool_close(self, obs: Obs) -> np.ndarray:
        if self._hold is None:
            self._hold, self._hold_mat = self.eef_pos(obs), self.eef_mat(obs)
        if self.t_stage >= 12:
            self.goto("tool_lift")
        return self.arm_action(obs, self._hold, self._hold_mat, CLOSE)

    def _tool_lift(self, obs: Obs) -> np.ndarray:
        if self._hold is None:
            self._hold, self._hold_mat = self.eef_pos(obs), self.eef_mat(obs)
        target = np.array([self._hold[0], self._hold[1], 1.15])
        if self.eef_pos(obs)[2] > 1.10:
            self.goto("tool_home")
        return self.arm_action(obs, target, self._hold_mat, CLOSE)

    def _tool_home(self, obs: Obs) -> np.ndarray:
        target, mat = np.array([-0.05, -0.05, 1.15]), top_grasp_mat(np.array([0.0, -1.0, 0.0]))
        if np.linalg.norm(target - self.eef_pos(obs)) < 0.03 and rot_angle(mat, self.eef_mat(obs)) < 0.15:
            self.goto("tool_stage")
        return self.arm_action(obs, target, mat, CLOSE)

    def bar(self) -> tuple[np.ndarray, np.ndarray]:
        hang = self.site_pos("frame_hang_site")
        return hang, unit(self.site_pos("frame_intersection_site") - hang)

    def _ring_move(self, obs: Obs, along: float, up: float, side: float, theta: float, psi: float,
                   speed: float = 1.0) -> tuple[np.ndarray, float, float]:
        hang, b = self.bar()
        target = ring_waypoint(hang, b, along, up, side)
        mat = tool_mat(theta, psi, b)
        ring = self.site_pos("tool_hole1_center")
        action = self._obj_move(obs, ring, self.body_mat("tool_root"), target, mat, CLOSE, speed)
        return action, float(np.linalg.norm(ring - target)), rot_angle(mat, self.body_mat("tool_root"))

    def _path(self, obs: Obs, a: tuple[float, ...], b: tuple[float, ...], rate: float, nxt: str,
              speed: float = 0.3, tol: float = 0.005) -> np.ndarray:
        """Follow the straight (along, up, theta, psi) path a -> b; advance while tracking is good."""
        s = self._s
        pt = [x + s * (y - x) for x, y in zip(a, b)]
        action, err, rerr = self._ring_move(obs, *pt, speed=speed)
        if err < tol and rerr < 0.08:
            self._s = min(1.0, s + rate)
        if self._s >= 1.0 and err < 0.6 * tol and rerr < 0.05:
            self.goto(nxt)
        if self.t_stage % 10 == 0:
            self.log.append(f"[{self.stage} s={s:.2f} e={err:.3f} r={rerr:.2f}]")
        return action

    def _tool_stage(self, obs: Obs) -> np.ndarray:
        action, err, rerr = self._ring_move(obs, *self.WP["stage"])
        if err < 0.015 and rerr < 0.08:
            self.goto("tool_pre")
        return action

    def _tool_pre(self, obs: Obs) -> np.ndarray:
        return self._path(obs, self.WP["stage"], self.WP["pre"], 0.1, "tool_thread", speed=0.6)

    def _tool_thread(self, obs: Obs) -> np.ndarray:
        return self._path(obs, self.WP["pre"], self.WP["corner"], 0.05, "tool_tilt")

    def _tool_tilt(self, obs: Obs) -> np.ndarray:
        return self._path(obs, self.WP["corner"], self.WP["hung"], 0.04, "tool_swing")

    def _tool_swing(self, obs: Obs) -> np.ndarray:
        return self._path(obs, self.WP["hung"], self.WP["release"], 0.04, "tool_release")

    def _tool_release(self, obs: Obs) -> np.ndarray:
        if self._hold is None:
            self._hold, self._hold_mat = self.eef_pos(obs), self.eef_mat(obs)
        if self.t_stage >= 10:
            self.goto("tool_retreat")
        return self.arm_action(obs, self._hold, self._hold_mat, OPEN)

    def _tool_retreat(self, obs: Obs) -> np.ndarray:
        if self._hold is None:
            self._hold, self._hold_mat = self.eef_pos(obs), self.eef_mat(obs)
        target = self._hold - 0.10 * self._hold_mat[:, 2]
        if np.linalg.norm(target - self.eef_pos(obs)) < 0.02:
            self.goto("done")
        return self.arm_action(obs, target, self._hold_mat, OPEN)

    def _done(self, obs: Obs) -> np.ndarray:
        return self.arm_action(obs, self.eef_pos(obs), None, OPEN)
