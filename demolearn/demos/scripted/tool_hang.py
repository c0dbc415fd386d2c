"""Scripted demonstrator for Tool Hang (robosuite ToolHang): frame into the stand, wrench on the hook.

The plan: grasp the frame's grip from above, lift it and turn it upright with its bar pointing
toward the robot, bring its tip over the stand's tube and lower it in; then grasp the wrench's
grip from above, carry it to a pose that keeps the wrist on a good branch, tilt it 45 deg and
thread its ring over the hook post, tilt it to hanging and let go. Every target closes the loop
on the held object's privileged pose (see `tool_hang_plan`). Stalls (a joint at its limit, a jam
at the tube mouth or on the hook) are detected as lack of progress and re-planned by backing off.

The operator profile shapes the plan, never the action-level noise (`OperatorFilter` adds that):
`strategy_spread` varies the grasp points, hover and lift heights, the frame's yaw in the tube,
the threading tilt, the staging point and the release pose; `hesitation_prob` backs off before
the insertion and before the threading and re-approaches; `miss_grasp_prob` closes the fingers
beside a grip, detects the empty grasp and re-grasps; `precision` scales the alignment tolerances.
"""

from __future__ import annotations

import numpy as np

from demolearn.demos.scripted import tool_hang_plan as plan
from demolearn.demos.scripted.base import ScriptedDemonstrator, register_demonstrator
from demolearn.demos.scripted.tool_hang_plan import CLOSE, OPEN, Phase, Waypoint, Z, rot_angle, unit
from demolearn.envs.robosuite_env import Obs


@register_demonstrator
class ToolHangDemonstrator(ScriptedDemonstrator):
    """Insert the frame into the stand, then hang the wrench's ring on the frame's hook."""

    task = "tool_hang"

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        p = self.profile
        self._plan = plan.draw_strategy(p, self.rng)
        self._wp = plan.ring_plan(self._plan)
        self._gain = 1.0 / (1.0 + 0.5 * p.lag_steps)
        self._tol = p.precision
        self._servo = plan.Servo()
        self._t = self._phase_t = self._replans = self._grasps = 0
        self._phase, self._resume = Phase.F_APPROACH, Phase.F_APPROACH
        self._hold: tuple[np.ndarray, np.ndarray] | None = None
        self._best, self._progress_t, self._s = np.inf, 0, 0.0
        self._grasp: tuple[np.ndarray, np.ndarray] = (np.eye(3), np.zeros(3))
        self._seg, self._dir = 0, 1
        self._backoff_to: np.ndarray = np.zeros(3)
        self._hesitated: set[Phase] = set()
        self._miss = self.rng.random() < p.miss_grasp_prob
        self._tool_miss = self.rng.random() < p.miss_grasp_prob
        self._obs: Obs | None = None
        self._frame_done = False
        self.log: list[str] = []

    # ------------------------------------------------------------------ state
    def _geom(self, name: str) -> np.ndarray:
        return np.array(self.env.sim.data.geom_xpos[self.env.sim.model.geom_name2id(name)])

    def _tube(self) -> np.ndarray:
        return np.mean([self._geom(f"stand_wall{i}") for i in range(4)], axis=0)

    def _bar(self) -> tuple[np.ndarray, np.ndarray]:
        hang = self.site_pos("frame_hang_site")
        return hang, unit(self.site_pos("frame_intersection_site") - hang)

    def _opening(self, obs: Obs) -> float:
        qpos = obs["robot0_gripper_qpos"]
        return float(qpos[0] - qpos[1])

    def _holds(self, obs: Obs, grip: str) -> bool:
        """The fingers are closed on something near the named grip geom."""
        return self._opening(obs) > 0.01 and float(np.linalg.norm(self._geom(grip) - self.eef_pos(obs))) < 0.035

    def _smoothed_err(self) -> np.ndarray:
        """The servo's smoothed goal error (an operator judges alignment by the steady picture)."""
        return self._servo.err if self._servo.err is not None else np.full(3, np.inf)

    def _enter(self, phase: Phase) -> None:
        self.log.append(f"{self._t}:{phase.value}")
        self._phase, self._phase_t = phase, -1
        self._servo.reset()
        self._hold, self._s = None, 0.0
        self._best, self._progress_t = np.inf, self._t

    def _progress(self, err: float) -> None:
        if err < self._best - 0.002:
            self._best, self._progress_t = err, self._t

    def _stalled(self, min_err: float = 0.006) -> bool:
        return self._best > min_err and self._t - self._progress_t > plan.STALL_STEPS / self.profile.speed

    def _hesitate(self, phase: Phase, backoff_to: np.ndarray) -> bool:
        """Maybe back off to `backoff_to` (eef) and re-approach `phase`, once per phase."""
        if phase in self._hesitated or self.rng.random() >= self.profile.hesitation_prob:
            return False
        self._hesitated.add(phase)
        self._start_backoff(phase, backoff_to)
        return True

    def _start_backoff(self, resume: Phase, eef_target: np.ndarray) -> None:
        self._resume, self._backoff_to = resume, eef_target
        self._enter(Phase.BACKOFF)

    def _replan(self, resume: Phase, eef_target: np.ndarray) -> None:
        self._replans += 1
        self.log.append(f"replan{self._replans}")
        self._start_backoff(resume, eef_target)

    # ------------------------------------------------------------------ motion
    def _drive(self, obs: Obs, pos: np.ndarray, mat: np.ndarray | None, grip: float, speed: float = 1.0,
               integral: bool = False) -> np.ndarray:
        """Eef toward a world pose; `integral` removes the steady-state error near the goal."""
        eef = self.eef_pos(obs)
        if integral:
            pos = pos + self._servo(pos, eef)
        pos = eef + self._gain * (pos - eef)
        if mat is not None:
            mat = plan.overshoot(mat, self.eef_mat(obs), plan.ROT_GAIN * self._gain)
        return self.arm_action(obs, pos, mat, grip, speed=speed)

    def _carry(self, obs: Obs, point: np.ndarray, obj_mat: np.ndarray, target: np.ndarray,
               target_mat: np.ndarray, speed: float = 1.0, grasp: tuple[np.ndarray, np.ndarray] | None = None,
               damp: bool = True) -> np.ndarray:
        """Drive a held object's `point` to `target` with the object at `target_mat`.

        `grasp` (object orientation and point in the eef frame) freezes the grasp transform: in
        contact the object yields in the fingers, and compensating for that would wind the wrist up.
        """
        eef, eef_mat = self.eef_pos(obs), self.eef_mat(obs)
        rel_mat, rel_point = grasp if grasp is not None else (eef_mat.T @ obj_mat, eef_mat.T @ (point - eef))
        mat = target_mat @ rel_mat.T
        pos = target - mat @ rel_point + self._servo(target, point, damp)
        pos = eef + self._gain * (pos - eef)
        return self.arm_action(obs, pos, plan.overshoot(mat, eef_mat, plan.ROT_GAIN * self._gain), CLOSE, speed=speed)

    def _held_pose(self, obs: Obs) -> tuple[np.ndarray, np.ndarray]:
        if self._hold is None:
            self._hold = (self.eef_pos(obs), self.eef_mat(obs))
        return self._hold

    # ------------------------------------------------------------------ act
    def act(self, obs: Obs) -> np.ndarray:
        self._obs = obs
        self._phase_t += 1
        action = getattr(self, f"_{self._phase.name.lower()}")(obs)
        self._t += 1
        return action

    # ------------------------------------------------------------------ frame
    def _frame_grasp(self) -> tuple[np.ndarray, np.ndarray]:
        """Grasp point on the frame's grip and the eef orientation closing across it."""
        frame = self.body_mat("frame_root")
        point = self._geom("frame_grip_frame") + frame[:, 2] * self._plan.frame_shift
        if self._miss:
            point = point + Z * plan.MISS_HEIGHT
        return point, plan.top_grasp_mat(frame[:, 0]) @ plan.rot(Z, np.pi)

    def _f_approach(self, obs: Obs) -> np.ndarray:
        point, mat = self._frame_grasp()
        target = point + Z * self._plan.hover
        if np.linalg.norm(target - self.eef_pos(obs)) < 0.015 * self._tol and rot_angle(mat, self.eef_mat(obs)) < 0.1:
            self._enter(Phase.F_DESCEND)
        return self._drive(obs, target, mat, OPEN)

    def _f_descend(self, obs: Obs) -> np.ndarray:
        point, mat = self._frame_grasp()
        action = self._drive(obs, point + Z * 0.005, mat, OPEN, speed=0.5, integral=True)
        if np.linalg.norm(self._smoothed_err()) < 0.006:
            self._enter(Phase.F_CLOSE)
        return action

    def _f_close(self, obs: Obs) -> np.ndarray:
        pos, mat = self._held_pose(obs)
        if self._phase_t >= 12:
            self._grasps += 1
            if self._holds(obs, "frame_grip_frame"):
                self._enter(Phase.F_LIFT)
            else:
                self._miss, self._resume = False, Phase.F_APPROACH
                self._enter(Phase.REOPEN)
        return self.arm_action(obs, pos, mat, CLOSE)

    def _f_lift(self, obs: Obs) -> np.ndarray:
        pos, mat = self._held_pose(obs)
        if not self._holds(obs, "frame_grip_frame"):
            self._resume = Phase.F_APPROACH
            self._enter(Phase.REOPEN)
        elif self.eef_pos(obs)[2] > self._plan.lift_z - 0.04:
            self._enter(Phase.F_TURN)
        return self._drive(obs, np.array([pos[0], pos[1], self._plan.lift_z]), mat, CLOSE)

    def _frame_tip_to(self, obs: Obs, target: np.ndarray, speed: float = 1.0, damp: bool = True) -> np.ndarray:
        if not self._holds(obs, "frame_grip_frame"):
            self._resume = Phase.F_APPROACH
            self._enter(Phase.REOPEN)
        return self._carry(obs, self.site_pos("frame_tip_site"), self.body_mat("frame_root"), target,
                           plan.frame_mat(self._plan.frame_yaw), speed, damp=damp)

    def _f_turn(self, obs: Obs) -> np.ndarray:
        target = self._tube() * [1, 1, 0] + Z * 1.03
        tip = self.site_pos("frame_tip_site")
        if (rot_angle(self.body_mat("frame_root"), plan.frame_mat(self._plan.frame_yaw)) < 0.05
                and np.linalg.norm(tip - target) < 0.01):
            self._enter(Phase.F_ALIGN)
        return self._frame_tip_to(obs, target)

    def _f_align(self, obs: Obs) -> np.ndarray:
        target = self._tube() * [1, 1, 0] + Z * plan.TUBE_ENTRY_Z
        action = self._frame_tip_to(obs, target, speed=0.5)
        err = self._smoothed_err()
        if self._phase is Phase.F_ALIGN and np.linalg.norm(err[:2]) < 0.0015 * self._tol and abs(err[2]) < 0.01:
            back = self.eef_pos(obs) + np.array([0.0, -0.03, 0.05])
            if not self._hesitate(Phase.F_ALIGN, back):
                self._enter(Phase.F_INSERT)
        return action

    def _f_insert(self, obs: Obs) -> np.ndarray:
        """Lower the tip into the tube; above the mouth only while it is centred, and re-align on a miss."""
        tip, tube = self.site_pos("frame_tip_site"), self._tube()
        off = float(np.linalg.norm((tip - tube)[:2]))
        mouth = tube[2] + 0.075  # top of the tube walls
        descend = tip[2] < mouth - 0.01 or off < 0.003 * self._tol
        target = tube * [1, 1, 0] + Z * (max(tip[2] - 0.02, plan.TIP_DOWN_Z - 0.012) if descend else tip[2])
        if tip[2] < plan.TIP_DOWN_Z and self.env.env._check_frame_assembled():
            self._enter(Phase.F_RELEASE)
        elif (tip[2] < mouth - 0.005 and off > 0.006) or self._t - self._progress_t > 15 / self.profile.speed:
            self._replan(Phase.F_ALIGN, self.eef_pos(obs) + Z * max(0.04, tip[2] - mouth + 0.05))
        action = self._frame_tip_to(obs, target, speed=0.5, damp=False)
        self._progress(float(tip[2]) - plan.TIP_DOWN_Z)
        return action

    def _f_release(self, obs: Obs) -> np.ndarray:
        pos, mat = self._held_pose(obs)
        if self._phase_t >= 8:
            self._enter(Phase.F_RETREAT)
        return self.arm_action(obs, pos, mat, OPEN)

    def _f_retreat(self, obs: Obs) -> np.ndarray:
        pos, mat = self._held_pose(obs)
        target = pos - 0.09 * mat[:, 2] + Z * 0.04
        if np.linalg.norm(target - self.eef_pos(obs)) < 0.02:
            self._frame_done = True
            self._enter(Phase.T_APPROACH)
        return self._drive(obs, target, mat, OPEN)

    # ------------------------------------------------------------------ tool
    def _tool_grasp(self) -> tuple[np.ndarray, np.ndarray]:
        tool = self.body_mat("tool_root")
        point = self._geom("tool_grip_g0") + tool[:, 0] * self._plan.tool_shift
        if self._tool_miss:
            point = point + Z * plan.MISS_HEIGHT
        return point, plan.top_grasp_mat(-tool[:, 1])

    def _t_approach(self, obs: Obs) -> np.ndarray:
        point, mat = self._tool_grasp()
        eef = self.eef_pos(obs)
        if rot_angle(mat, self.eef_mat(obs)) > 0.25 and self._phase_t < 60:  # turn the wrist down first
            return self._drive(obs, self._held_pose(obs)[0], mat, OPEN)
        target = point + Z * self._plan.hover
        if np.linalg.norm(target - eef) < 0.015 * self._tol and rot_angle(mat, self.eef_mat(obs)) < 0.1:
            self._enter(Phase.T_DESCEND)
        return self._drive(obs, target, mat, OPEN)

    def _t_descend(self, obs: Obs) -> np.ndarray:
        point, mat = self._tool_grasp()
        action = self._drive(obs, point, mat, OPEN, speed=0.5, integral=True)
        if np.linalg.norm(self._smoothed_err()) < 0.006:
            self._enter(Phase.T_CLOSE)
        return action

    def _t_close(self, obs: Obs) -> np.ndarray:
        pos, mat = self._held_pose(obs)
        if self._phase_t >= 12:
            self._grasps += 1
            if self._holds(obs, "tool_grip_g0"):
                self._enter(Phase.T_LIFT)
            else:
                self._tool_miss, self._resume = False, Phase.T_APPROACH
                self._enter(Phase.REOPEN)
        return self.arm_action(obs, pos, mat, CLOSE)

    def _t_lift(self, obs: Obs) -> np.ndarray:
        pos, mat = self._held_pose(obs)
        if not self._holds(obs, "tool_grip_g0"):
            self._resume = Phase.T_APPROACH
            self._enter(Phase.REOPEN)
        elif self.eef_pos(obs)[2] > 0.9:
            self._enter(Phase.T_CARRY)
        return self._drive(obs, np.array([pos[0], pos[1], 0.95]), mat, CLOSE)

    def _t_carry(self, obs: Obs) -> np.ndarray:
        mat = plan.top_grasp_mat(np.array([0.0, -1.0, 0.0]))
        if np.linalg.norm(plan.HOME_POS - self.eef_pos(obs)) < 0.05 and rot_angle(mat, self.eef_mat(obs)) < 0.3:
            self._enter(Phase.T_STAGE)
        return self._drive(obs, plan.HOME_POS, mat, CLOSE)

    def _ring_to(self, obs: Obs, wp: Waypoint, speed: float = 1.0, frozen: bool = False
                 ) -> tuple[np.ndarray, np.ndarray, float]:
        """Drive the ring centre to a waypoint; also the position error (vector) and angle error."""
        hang, bar = self._bar()
        target, mat = plan.ring_point(wp, hang, bar), plan.tool_mat(wp, bar)
        ring, tool = self.site_pos("tool_hole1_center"), self.body_mat("tool_root")
        if not frozen:
            eef, eef_mat = self.eef_pos(obs), self.eef_mat(obs)
            self._grasp = (eef_mat.T @ tool, eef_mat.T @ (ring - eef))
        action = self._carry(obs, ring, tool, target, mat, speed, self._grasp if frozen else None)
        return action, ring - target, rot_angle(mat, tool)

    def _t_stage(self, obs: Obs) -> np.ndarray:
        if not self._holds(obs, "tool_grip_g0"):
            self._resume = Phase.T_APPROACH
            self._enter(Phase.REOPEN)
        action, err, rerr = self._ring_to(obs, self._wp["stage"])
        if np.linalg.norm(err) < 0.02 * self._tol and rerr < 0.1:
            self._enter(Phase.T_PRE)
        return action

    def _t_pre(self, obs: Obs) -> np.ndarray:
        """Settle the ring on the threading line (lateral error costs a jam on the post)."""
        wp = self._wp["stage"].lerp(self._wp["pre"], min(1.0, self._phase_t / 10))
        action, _, rerr = self._ring_to(obs, wp, speed=0.6)
        if self._phase_t >= 10 and np.linalg.norm(self._smoothed_err()) < 0.0025 * self._tol and rerr < 0.04:
            back = self.eef_pos(obs) + np.array([-0.03, 0.02, 0.04])
            if not self._hesitate(Phase.T_PRE, back):
                self._seg, self._dir = 0, 1
                self._enter(Phase.T_HOOK)
        return action

    def _t_hook(self, obs: Obs) -> np.ndarray:
        """Walk the hook segments; on a stall walk them back to the threading start and retry."""
        start, end, steps, scale = plan.HOOK_SEGMENTS[self._seg]
        a, b = self._wp[start], self._wp[end]
        action, err, rerr = self._ring_to(obs, a.lerp(b, self._s), speed=0.5, frozen=True)
        hang, bar = self._bar()
        d = unit(plan.ring_point(b, hang, bar) - plan.ring_point(a, hang, bar)) * self._dir
        lag, tol = -float(err @ d), 0.003 * self._tol * scale
        cross = float(np.linalg.norm(err + lag * d))
        left = len(plan.HOOK_SEGMENTS) - self._seg - self._s if self._dir > 0 else self._seg + self._s
        self._progress(float(np.linalg.norm(err)) + 0.05 * left)
        if cross < tol and lag < 2 * tol and rerr < 0.25:
            self._s = float(np.clip(self._s + self._dir / steps, 0.0, 1.0))
        if self._dir > 0 and self._s >= 1.0 and np.linalg.norm(err) < 1.5 * tol and rerr < 0.2:
            self._seg, self._s = self._seg + 1, 0.0
            self.log.append(f"{self._t}:seg{self._seg}")
            if self._seg == len(plan.HOOK_SEGMENTS):
                self._enter(Phase.T_RELEASE)
        elif self._dir < 0 and self._s <= 0.0 and np.linalg.norm(err) < 2 * tol:
            if self._seg == 0:
                self._dir = 1
            else:
                self._seg, self._s = self._seg - 1, 1.0
        if self._phase is Phase.T_HOOK and self._stalled(0.008):
            if self._seg == len(plan.HOOK_SEGMENTS) - 1 and self._dir > 0 and self._on_bar():
                self.log.append(f"{self._t}:early-release")
                self._enter(Phase.T_RELEASE)
                return action
            if self._dir < 0:  # stuck backing out too: let go of the plan
                self._replans = plan.MAX_REPLANS + 1
            self._replans += 1
            self.log.append(f"replan{self._replans}@{start}-{end}:{self._s:.2f}")
            self._dir, self._best, self._progress_t = -1, np.inf, self._t
            self._servo.reset()
        return action

    def _on_bar(self) -> bool:
        """The ring already encircles the bar inward of the hook post (it will hang if let go)."""
        hang, bar = self._bar()
        rel = self.site_pos("tool_hole1_center") - hang
        along = float(rel @ bar)
        axis_cos = abs(float(self.body_mat("tool_root")[:, 2] @ bar))
        return along > 0.012 and float(np.linalg.norm(rel - along * bar)) < 0.008 and axis_cos > 0.7

    def _t_release(self, obs: Obs) -> np.ndarray:
        pos, mat = self._held_pose(obs)
        if self._phase_t >= 8:
            self._enter(Phase.T_RETREAT)
        return self.arm_action(obs, pos, mat, OPEN)

    def _t_retreat(self, obs: Obs) -> np.ndarray:
        pos, mat = self._held_pose(obs)
        target = pos - 0.10 * mat[:, 2]
        if np.linalg.norm(target - self.eef_pos(obs)) < 0.02:
            self._enter(Phase.DONE)
        return self._drive(obs, target, mat, OPEN)

    # ------------------------------------------------------------------ recovery
    def _reopen(self, obs: Obs) -> np.ndarray:
        pos, mat = self._held_pose(obs)
        if self._phase_t >= 12:
            self._enter(self._resume)
        return self._drive(obs, pos + Z * 0.06, mat, OPEN)

    def _backoff(self, obs: Obs) -> np.ndarray:
        mat = self._held_pose(obs)[1]
        grip = CLOSE if self._resume not in (Phase.F_APPROACH, Phase.T_APPROACH) else OPEN
        if np.linalg.norm(self._backoff_to - self.eef_pos(obs)) < 0.01 or self._phase_t > 40:
            self._enter(self._resume)
        return self._drive(obs, self._backoff_to, mat, grip, speed=0.6)

    def _done(self, obs: Obs) -> np.ndarray:
        return self.arm_action(obs, self.eef_pos(obs), None, OPEN)

    def gave_up(self) -> bool:
        """Too many stalls or grasps, or the frame or the wrench is where no re-grasp can reach it."""
        if self._replans > plan.MAX_REPLANS or self._grasps > plan.MAX_GRASPS:
            return True
        if self._obs is None:
            return False
        held = self._opening(self._obs) > 0.01
        frame_flat = abs(self.body_mat("frame_root")[2, 1]) > 0.9
        tool_flat = abs(self.body_mat("tool_root")[2, 2]) > 0.9
        if not self._frame_done:
            inserting = self._phase in (Phase.F_INSERT, Phase.F_RELEASE, Phase.F_RETREAT)
            return not (held or frame_flat or inserting or self.env.env._check_frame_assembled())
        if not self.env.env._check_frame_assembled():
            return True  # knocked out of the tube: the plan does not re-insert it
        if self._phase is Phase.DONE:
            return self._phase_t > 40 and not self.env.is_success()
        return not (held or tool_flat or self._phase in (Phase.T_RELEASE, Phase.T_RETREAT))
