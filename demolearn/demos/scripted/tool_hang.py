"""Scripted demonstrator for Tool Hang (robosuite ToolHang): frame into the stand, tool on the hook.

The plan: grasp the frame's grip from above, turn it upright with its bar toward the robot and
lower its tip into the stand's tube; grasp the wrench's grip from above, carry it to a pose that
keeps the wrist on a good branch, tilt it 45 deg, bring its ring down over the hook post and down
the post, turn it upright around the bar and let go. Targets close the loop on the held object's
privileged pose (`tool_hang_plan`); stalls (joint limits, jams at the tube mouth or on the hook)
show as lack of progress and are re-planned by backing off and trying again; a frame that
slips out of the fingers in the tube is grasped again where it stands.

The profile shapes the plan (`OperatorFilter` adds the action-level noise, lag and pauses):
`strategy_spread` varies grasp points, hover and lift heights, the frame's yaw in the tube, the
threading tilt, the staging point and the hung ring's yaw; `hesitation_prob` backs off before the
insertion and the threading; `miss_grasp_prob` closes the fingers above a grip (a misjudged depth)
and re-grasps; `precision` scales the alignment tolerances; lag lowers the servo gains.
"""

from __future__ import annotations

from functools import partial

import numpy as np

from demolearn.demos.scripted import tool_hang_plan as plan
from demolearn.demos.scripted.base import ScriptedDemonstrator, register_demonstrator
from demolearn.demos.scripted.phases import PhaseFn, Phases
from demolearn.demos.scripted.tool_hang_plan import CLOSE, OPEN, Waypoint, Z, rot_angle
from demolearn.envs.robosuite_env import Obs

FRAME_GRIP, TOOL_GRIP = "frame_grip_frame", "tool_grip_g0"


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
        self._ring_tol = p.precision * max(1.0, (1.0 + 10.0 * p.action_noise) / 1.2)  # shaky hand
        self._servo = plan.Servo()
        self._t = self._replans = self._grasps = 0
        self._resume = "frame_approach"
        self._hold: tuple[np.ndarray, np.ndarray] | None = None
        self._best, self._progress_t, self._backoff_to = np.inf, 0, np.zeros(3)
        self._grasp: tuple[np.ndarray, np.ndarray] = (np.eye(3), np.zeros(3))
        self._frame_rel = self._grasp  # grasp transforms: of the object held / of the frame's grip
        self._walk = plan.HookWalk()
        self._hesitated: set[str] = set()
        self._miss = {g: bool(self.rng.random() < p.miss_grasp_prob) for g in (FRAME_GRIP, TOOL_GRIP)}
        self._obs: Obs | None = None
        self._frame_done = self._reached = False
        self.log: list[str] = []  # phase changes and re-plans with their step (diagnostics)
        # a phase's step count is the steps before this one (the first phase's: this one too)
        self.phases = Phases(self._plan_phases(), on_enter=self._entered, entered_at=-1)

    def _plan_phases(self) -> list[tuple[str, PhaseFn]]:
        """The plan: the frame, then the tool; then the recoveries and the end."""
        f, t = FRAME_GRIP, TOOL_GRIP
        return [
            ("frame_approach", partial(self._hover, grip=f, nxt="frame_descend")),  # over its grip
            ("frame_descend", partial(self._descend, grip=f, nxt="frame_close")),
            ("frame_close", partial(self._close, grip=f, nxt="frame_lift", retry="frame_approach")),
            (
                "frame_lift",
                partial(self._lift, grip=f, z=self._plan.lift_z, nxt="frame_turn", retry="frame_approach"),
            ),  # off the table
            ("frame_turn", self._frame_turn),  # upright, its tip over the tube
            ("frame_align", self._frame_align),  # tip just above the tube mouth, centred
            ("frame_insert", self._frame_insert),  # lower it to the bottom of the tube
            ("frame_regrasp", self._frame_regrasp),  # it slipped out of the fingers in the tube
            (
                "frame_reclose",
                partial(self._close, grip=f, nxt="frame_insert", retry="frame_regrasp"),
            ),  # grasp it there, go on lowering
            ("frame_release", partial(self._release, back=0.09, up=0.04, nxt="tool_approach")),
            ("tool_approach", self._tool_approach),  # above the wrench's grip
            ("tool_descend", partial(self._descend, grip=t, nxt="tool_close")),
            ("tool_close", partial(self._close, grip=t, nxt="tool_lift", retry="tool_approach")),
            (
                "tool_lift",
                partial(self._lift, grip=t, z=plan.HOME_POS[2], nxt="tool_carry", retry="tool_approach"),
            ),  # off the table
            ("tool_carry", self._tool_carry),  # to the carry pose (wrist branch for the hook)
            ("tool_stage", self._tool_stage),  # ring tilted, beside the hook
            ("tool_pre", self._tool_pre),  # ring on the hook post's axis, above it
            ("tool_hook", self._tool_hook),  # over the post, down it, then upright around the bar
            ("tool_release", partial(self._release, back=0.10, up=0.0, nxt="done")),
            ("reopen", self._reopen),  # empty or lost grasp: open, rise, re-approach
            ("backoff", self._backoff),  # hesitation or re-plan: back off, then resume a phase
            ("done", lambda obs: self.arm_action(obs, self.eef_pos(obs), None, OPEN)),
        ]

    def _frame_assembled(self) -> bool:
        """The frame stands at the bottom of the tube (robosuite's own check)."""
        return bool(self.task_env._check_frame_assembled())

    def _tube(self) -> np.ndarray:
        return np.mean([self.geom_pos(f"stand_wall{i}") for i in range(4)], axis=0)

    def _bar(self) -> tuple[np.ndarray, np.ndarray]:
        hang = self.site_pos("frame_hang_site")
        return hang, plan.unit(self.site_pos("frame_intersection_site") - hang)

    def _holds(self, obs: Obs, grip: str) -> bool:
        """The fingers are closed on something near the named grip geom."""
        near = float(np.linalg.norm(self.geom_pos(grip) - self.eef_pos(obs))) < 0.035
        return near and plan.opening(obs) > 0.01

    def _entered(self, phase: str) -> None:
        self.log.append(f"{self._t}:{phase}")
        self._servo.reset()
        self._hold, self._reached = None, False
        self._best, self._progress_t = np.inf, self._t

    def _progress(self, err: float) -> None:
        if err < self._best - 0.002:
            self._best, self._progress_t = err, self._t

    def _stalled(self, min_err: float) -> bool:
        late = self._t - self._progress_t > plan.STALL_STEPS / self.profile.speed
        return self._best > min_err and late

    def _hesitate(self, phase: str, backoff_to: np.ndarray) -> bool:
        """Maybe back off to `backoff_to` (eef) and re-approach `phase`, once per phase."""
        if phase in self._hesitated or self.rng.random() >= self.profile.hesitation_prob:
            return False
        self._hesitated.add(phase)
        self._resume, self._backoff_to = phase, backoff_to
        self.phases.enter("backoff")
        return True

    def _replan(self, resume: str, eef_target: np.ndarray) -> None:
        self._replans += 1
        self.log.append(f"replan{self._replans}")
        self._resume, self._backoff_to = resume, eef_target
        self.phases.enter("backoff")

    # ------------------------------------------------------------------ motion and grasping
    def _drive(
        self, obs: Obs, pos: np.ndarray, mat: np.ndarray | None, grip: float, speed: float = 1.0, integral: bool = False
    ) -> np.ndarray:
        """Eef toward a world pose; `integral` removes the steady-state error near the goal."""
        eef = self.eef_pos(obs)
        if integral:
            pos = pos + self._servo(pos, eef)
        pos = eef + self._gain * (pos - eef)
        if mat is not None:
            mat = plan.overshoot(mat, self.eef_mat(obs), plan.ROT_GAIN * self._gain)
        return self.arm_action(obs, pos, mat, grip, speed=speed)

    def _carry(
        self,
        obs: Obs,
        point: np.ndarray,
        obj_mat: np.ndarray,
        target: np.ndarray,
        target_mat: np.ndarray,
        speed: float = 1.0,
        frozen: bool = False,
        damp: bool = True,
    ) -> np.ndarray:
        """Drive a held object's `point` to `target` with the object at `target_mat`.

        `frozen` keeps the grasp transform measured last: in contact the object yields in the
        fingers, and compensating for that would wind the wrist up.
        """
        eef, eef_mat = self.eef_pos(obs), self.eef_mat(obs)
        if not frozen:
            self._grasp = (eef_mat.T @ obj_mat, eef_mat.T @ (point - eef))
        rel_mat, rel_point = self._grasp
        mat = target_mat @ rel_mat.T
        pos = target - mat @ rel_point + self._servo(target, point, damp)
        pos = eef + self._gain * (pos - eef)
        mat = plan.overshoot(mat, eef_mat, plan.ROT_GAIN * self._gain)
        return self.arm_action(obs, pos, mat, CLOSE, speed=speed)

    def _held_pose(self, obs: Obs) -> tuple[np.ndarray, np.ndarray]:
        if self._hold is None:
            self._hold = (self.eef_pos(obs), self.eef_mat(obs))
        return self._hold

    def act(self, obs: Obs) -> np.ndarray:
        self._obs = obs
        self.phases.tick()
        stuck = self.phases.t > plan.PHASE_LIMIT / self.profile.speed
        if stuck and self.phases.name not in plan.SELF_TIMED:  # somewhere: up, and retry
            self._replan(self.phases.name, self.eef_pos(obs) + Z * 0.05)
        action = self.phases.run(obs)
        self._t += 1
        return action

    def _grasp_pose(self, grip: str) -> tuple[np.ndarray, np.ndarray]:
        """Grasp point on a grip and the top-down eef orientation closing across it."""
        if grip == FRAME_GRIP:
            frame = self.body_mat("frame_root")
            point = self.geom_pos(grip) + frame[:, 2] * self._plan.frame_shift + Z * 0.005
            mat = plan.top_grasp_mat(frame[:, 0]) @ plan.rot(Z, np.pi)
        else:
            tool = self.body_mat("tool_root")
            point = self.geom_pos(grip) + tool[:, 0] * self._plan.tool_shift
            mat = plan.top_grasp_mat(-tool[:, 1])
        return point + Z * (plan.MISS_HEIGHT if self._miss[grip] else 0.0), mat

    def _hover(self, obs: Obs, grip: str, nxt: str) -> np.ndarray:
        point, mat = self._grasp_pose(grip)
        target = point + Z * self._plan.hover
        near = np.linalg.norm(target - self.eef_pos(obs)) < 0.015 * self._tol
        if near and rot_angle(mat, self.eef_mat(obs)) < 0.1:
            self.phases.enter(nxt)
        return self._drive(obs, target, mat, OPEN)

    def _descend(self, obs: Obs, grip: str, nxt: str) -> np.ndarray:
        point, mat = self._grasp_pose(grip)
        action = self._drive(obs, point, mat, OPEN, speed=0.5, integral=True)
        if np.linalg.norm(self._servo.err) < 0.006:
            self.phases.enter(nxt)
        return action

    def _close(self, obs: Obs, grip: str, nxt: str, retry: str) -> np.ndarray:
        """Close on a grip; once the fingers settle, go on if they hold it, else re-grasp."""
        pos, mat = self._held_pose(obs)
        if self.phases.t >= 12:
            self._grasps += 1
            self._miss[grip] = False
            if self._holds(obs, grip):
                if grip == FRAME_GRIP:  # remembered for a re-grasp in the tube
                    rot = self.eef_mat(obs).T
                    self._frame_rel = (
                        rot @ self.body_mat("frame_root"),
                        rot @ (self.geom_pos(grip) - self.eef_pos(obs)),
                    )
                self.phases.enter(nxt)
            else:
                self._resume = retry
                self.phases.enter("reopen")
        return self.arm_action(obs, pos, mat, CLOSE)

    def _kept(self, obs: Obs, grip: str, retry: str) -> bool:
        """Whether the held object is still in the fingers; if not, go and re-grasp it."""
        if self._holds(obs, grip):
            return True
        self._resume = retry
        self.phases.enter("reopen")
        return False

    def _lift(self, obs: Obs, grip: str, z: float, nxt: str, retry: str) -> np.ndarray:
        pos, mat = self._held_pose(obs)
        if self._kept(obs, grip, retry) and self.eef_pos(obs)[2] > z - 0.05:
            self.phases.enter(nxt)
        return self._drive(obs, np.array([pos[0], pos[1], z]), mat, CLOSE)

    def _release(self, obs: Obs, back: float, up: float, nxt: str) -> np.ndarray:
        """Open the fingers, then back straight off the released object (along -eef z) and up."""
        pos, mat = self._held_pose(obs)
        target = pos if self.phases.t < 8 else pos - back * mat[:, 2] + Z * up
        if self.phases.t >= 8 and np.linalg.norm(target - self.eef_pos(obs)) < 0.02:
            self.phases.enter(nxt)
        return self._drive(obs, target, mat, OPEN)

    # ------------------------------------------------------------------ frame
    def _frame_retry(self) -> str:
        """Where to re-grasp a lost frame: standing in the tube, or lying on the table."""
        tip, tube = self.site_pos("frame_tip_site"), self._tube()
        upright = self.body_mat("frame_root")[2, 2] > 0.95 and tip[2] < tube[2] + 0.075
        in_tube = upright and float(np.linalg.norm((tip - tube)[:2])) < 0.008
        return "frame_regrasp" if in_tube else "frame_approach"

    def _frame_regrasp(self, obs: Obs) -> np.ndarray:
        """The frame stands in the tube but left the fingers: grasp it again as before."""
        if self._frame_assembled():  # it slid down on its own
            self.phases.enter("frame_release")
            return self.arm_action(obs, self.eef_pos(obs), None, OPEN)
        rel_mat, rel_point = self._frame_rel
        mat = self.body_mat("frame_root") @ rel_mat.T
        grasp = self.geom_pos(FRAME_GRIP) - mat @ rel_point
        target = grasp if self._reached else grasp - 0.08 * mat[:, 2]
        err = float(np.linalg.norm(target - self.eef_pos(obs)))
        if err < (0.006 if self._reached else 0.01 * self._tol):
            reached, self._reached = self._reached, True
            if reached:
                self.phases.enter("frame_reclose")
        return self._drive(obs, target, mat, OPEN, speed=0.5, integral=self._reached)

    def _tip_to(self, obs: Obs, target: np.ndarray, speed: float = 1.0, damp: bool = True) -> np.ndarray:
        self._kept(obs, FRAME_GRIP, self._frame_retry())
        tip, frame = self.site_pos("frame_tip_site"), self.body_mat("frame_root")
        return self._carry(obs, tip, frame, target, plan.frame_mat(self._plan.frame_yaw), speed, damp=damp)

    def _frame_turn(self, obs: Obs) -> np.ndarray:
        target = self._tube() * [1, 1, 0] + Z * 1.03
        frame = self.body_mat("frame_root")
        upright = rot_angle(frame, plan.frame_mat(self._plan.frame_yaw)) < 0.05
        if upright and np.linalg.norm(self.site_pos("frame_tip_site") - target) < 0.01:
            self.phases.enter("frame_align")
        return self._tip_to(obs, target)

    def _frame_align(self, obs: Obs) -> np.ndarray:
        action = self._tip_to(obs, self._tube() * [1, 1, 0] + Z * plan.TUBE_ENTRY_Z, speed=0.5)
        err = self._servo.err
        centred = np.linalg.norm(err[:2]) < 0.0015 * self._tol and abs(err[2]) < 0.01
        back = self.eef_pos(obs) + np.array([0.0, -0.03, 0.05])
        if self.phases.name == "frame_align" and centred and not self._hesitate("frame_align", back):
            self.phases.enter("frame_insert")
        return action

    def _frame_insert(self, obs: Obs) -> np.ndarray:
        """Lower the tip into the tube, fast through the mouth while centred; re-align on a miss."""
        tip, tube = self.site_pos("frame_tip_site"), self._tube()
        off = float(np.linalg.norm((tip - tube)[:2]))
        mouth = tube[2] + 0.075  # top of the tube walls
        inside = tip[2] < mouth - 0.008
        step = 0.02 if inside else (0.03 if off < 0.003 * self._tol else 0.0)
        target = tube * [1, 1, 0] + Z * max(tip[2] - step, plan.TIP_DOWN_Z - 0.012)
        action = self._tip_to(obs, target, speed=0.5 if inside else 1.0, damp=False)
        self._progress(float(tip[2]) - plan.TIP_DOWN_Z)
        if self.phases.name != "frame_insert":  # the frame left the fingers
            return action
        if tip[2] < plan.TIP_DOWN_Z and self._frame_assembled():
            self.phases.enter("frame_release")
        elif tip[2] < mouth - 0.004 and off > 0.006:  # beside the tube: lift it back to the mouth
            self._replans += 1
            self.phases.enter("frame_align")
        elif self._t - self._progress_t > 15 / self.profile.speed:  # jammed
            self._replan("frame_align", self.eef_pos(obs) + Z * 0.04)
        elif not inside:  # waiting for a centred moment is not a jam
            self._progress_t = self._t
        return action

    # ------------------------------------------------------------------ tool
    def _tool_approach(self, obs: Obs) -> np.ndarray:
        self._frame_done = True
        mat = self._grasp_pose(TOOL_GRIP)[1]
        if rot_angle(mat, self.eef_mat(obs)) > 0.25 and self.phases.t < 60:  # wrist down first
            return self._drive(obs, self._held_pose(obs)[0], mat, OPEN)
        return self._hover(obs, TOOL_GRIP, "tool_descend")

    def _tool_carry(self, obs: Obs) -> np.ndarray:
        mat = plan.top_grasp_mat(np.array([0.0, -1.0, 0.0]))
        near = np.linalg.norm(plan.HOME_POS - self.eef_pos(obs)) < 0.05
        if near and rot_angle(mat, self.eef_mat(obs)) < 0.3:
            self.phases.enter("tool_stage")
        return self._drive(obs, plan.HOME_POS, mat, CLOSE)

    def _ring_to(
        self, obs: Obs, wp: Waypoint, speed: float = 1.0, frozen: bool = False
    ) -> tuple[np.ndarray, np.ndarray, float]:
        """Drive the ring centre to a waypoint; also its position error (vector) and angle error."""
        hang, bar = self._bar()
        target, mat = plan.ring_point(wp, hang, bar), plan.tool_mat(wp, bar)
        ring, tool = self.site_pos("tool_hole1_center"), self.body_mat("tool_root")
        action = self._carry(obs, ring, tool, target, mat, speed, frozen)
        return action, ring - target, rot_angle(mat, tool)

    def _tool_stage(self, obs: Obs) -> np.ndarray:
        self._kept(obs, TOOL_GRIP, "tool_approach")
        action, err, rerr = self._ring_to(obs, self._wp["stage"])
        if self.phases.name == "tool_stage" and np.linalg.norm(err) < 0.02 * self._tol and rerr < 0.1:
            self.phases.enter("tool_pre")
        return action

    def _tool_pre(self, obs: Obs) -> np.ndarray:
        """Settle the ring on the threading line (lateral error costs a jam on the post)."""
        wp = self._wp["stage"].lerp(self._wp["pre"], min(1.0, self.phases.t / 10))
        action, _, rerr = self._ring_to(obs, wp, speed=0.6)
        settled = np.linalg.norm(self._servo.err) < 0.0025 * self._ring_tol and rerr < 0.04
        back = self.eef_pos(obs) + np.array([-0.03, 0.02, 0.04])
        if self.phases.t >= 10 and settled and not self._hesitate("tool_pre", back):
            self._walk = plan.HookWalk()
            self.phases.enter("tool_hook")
        return action

    def _tool_hook(self, obs: Obs) -> np.ndarray:
        """Walk the hook segments; on a stall walk them back to the threading start and retry."""
        walk = self._walk
        a, b, steps, scale = walk.segment(self._wp)
        action, err, rerr = self._ring_to(obs, a.lerp(b, walk.s), speed=0.5, frozen=True)
        hang, bar = self._bar()
        d = plan.unit(plan.ring_point(b, hang, bar) - plan.ring_point(a, hang, bar)) * walk.dir
        lag, tol = -float(err @ d), 0.003 * self._ring_tol * scale
        dist = float(np.linalg.norm(err))
        self._progress(dist + 0.05 * walk.remaining())
        tracking = float(np.linalg.norm(err + lag * d)) < tol and lag < 2 * tol and rerr < 0.25
        if walk.advance(tracking, steps, dist < 1.5 * tol and rerr < 0.2, dist < 2 * tol):
            self.log.append(f"{self._t}:seg{walk.seg}")
            if walk.done:
                self.phases.enter("tool_release")
        if self.phases.name == "tool_hook" and self._stalled(0.008):
            ring, axis = self.site_pos("tool_hole1_center"), self.body_mat("tool_root")[:, 2]
            if walk.last and walk.dir > 0 and plan.ring_on_bar(ring, axis, hang, bar):
                self.log.append(f"{self._t}:early-release")
                self.phases.enter("tool_release")
                return action
            self._replans += 1
            self.log.append(f"replan{self._replans}@seg{walk.seg}:{walk.s:.2f}")
            walk.dir, self._best, self._progress_t = -walk.dir, np.inf, self._t  # back out or retry
            self._servo.reset()
        return action

    def _reopen(self, obs: Obs) -> np.ndarray:
        pos, mat = self._held_pose(obs)
        if self.phases.t >= 12:
            self.phases.enter(self._resume)
        return self._drive(obs, pos + Z * 0.06, mat, OPEN)

    def _backoff(self, obs: Obs) -> np.ndarray:
        mat = self._held_pose(obs)[1]
        grip = CLOSE if self._resume in plan.HOLDING else OPEN
        if np.linalg.norm(self._backoff_to - self.eef_pos(obs)) < 0.01 or self.phases.t > 40:
            self.phases.enter(self._resume)
        return self._drive(obs, self._backoff_to, mat, grip, speed=0.6)

    def gave_up(self) -> bool:
        """Too many stalls or grasps, or the frame or the wrench is where no re-grasp reaches it."""
        if self._replans > plan.MAX_REPLANS or self._grasps > plan.MAX_GRASPS:
            return True
        held = self._obs is not None and plan.opening(self._obs) > 0.01
        assembled = self._frame_assembled()
        if not self._frame_done:
            frame_flat = abs(self.body_mat("frame_root")[2, 1]) > 0.9
            return not (held or frame_flat or assembled or self._frame_retry() == "frame_regrasp")
        if not assembled:
            return True  # knocked out of the tube: the plan does not re-insert it
        if self.phases.name == "done":
            return self.phases.t > 40 and not self.env.is_success()
        tool_flat = abs(self.body_mat("tool_root")[2, 2]) > 0.9
        return not (held or tool_flat or self.phases.name == "tool_release")
