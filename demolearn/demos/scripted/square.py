"""Scripted demonstrator for Square (robosuite NutAssemblySquare): put the square nut on peg1.

Hover over a grasp point on the handle, descend, close; lift the nut clear of the peg top while
turning it so that the handle points back toward the robot (peg1 is near the edge of reach);
lower it around the peg. Targets close the loop on the nut's pose, an integral term removes
OSC's ~1 cm steady-state error, the wrist yaw is tracked unwrapped so that joint 7 (+-2.9 rad)
is planned around, and a stall re-plans. The profile shapes the plan (`OperatorFilter` adds
noise, lag, pauses): `strategy_spread` varies grasp point, heights, a via point, insertion
heading and yaw branch; `hesitation_prob` backs off from the hover or the over-peg pose;
`miss_grasp_prob` grasps past the handle tip or above it, sees empty fingers, re-grasps;
`precision` widens tolerances and makes first aims miss: sloppy operators need corrections.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from demolearn.demos.profiles import OperatorProfile
from demolearn.demos.scripted.base import ScriptedDemonstrator, register_demonstrator, wrap
from demolearn.demos.scripted.phases import Phases
from demolearn.envs.robosuite_env import Obs, RobosuiteEnv

PACE = 0.55
"""Cruise speed (far from a goal) as a fraction of the largest step; calibrated to PH 151 +- 20."""
GRASP_X = 0.064
"""Grasp point on the nut's local x (handle site 0.054, wall ends at 0.044, handle tip 0.079)."""
GRASP_DZ, MISS_X = 0.005, 0.100
"""Grip-site height above the nut centre at a grasp (pads on the handle, fingertips off the
table); a grasp point this far out on the handle's axis closes beyond its tip: a miss."""
NUT_HALF_HEIGHT, PEG_HALF_HEIGHT = 0.01, 0.10
J7_PLAN, J7_HARD = 2.6, 2.7
"""Joint 7 (limit +-2.9 rad): range a plan keeps to, and range the wrist is never turned past."""
HEADING_WINDOW = 1.1
"""Handle headings within this of the peg-to-robot direction keep peg1 inside the arm's reach."""
KI, I_MAX, KD = 0.1, 0.02, 2.0
"""Integral gain and bound, and velocity feedback (steps), near a goal."""
YAW_STEP = 0.35
"""Largest wrist-yaw lead (rad): more saturates the joint torques and stalls the translation."""
STALL_STEPS = 30
"""Steps (at full speed) without 2 mm of progress toward a far waypoint that count as a stall."""
PATIENCE_STEPS = 80
"""Steps over which a phase's tolerances relax to twice their size."""
JAM_STEPS = 25
"""Steps (at full speed) a nut may sit on the peg top before it is lifted and re-aligned."""
MAX_REPLANS, MAX_GRASPS, MAX_TILTED = 4, 6, 40


@dataclass(frozen=True)
class _Strategy:
    """Per-episode choices, drawn once from the profile's spread."""

    grasp_x: float
    """Grasp point along the handle (nut local x)."""
    hover: float
    """Height of the approach hover above the grasp point."""
    clearance: float
    """Height of the nut's bottom above the peg top while carrying."""
    heading_offset: float
    """Handle heading at insertion relative to the peg-to-robot direction (rad)."""
    via: np.ndarray
    """xy offset of an approach via point (zeros: straight approach)."""


def _bearing(to: np.ndarray, frm: np.ndarray) -> float:
    return float(np.arctan2(to[1] - frm[1], to[0] - frm[0]))


def _down(yaw: float) -> np.ndarray:
    """World rotation of the eef pointing down with its y (finger-closing) axis at `yaw`."""
    y, z = np.array([np.cos(yaw), np.sin(yaw), 0.0]), np.array([0.0, 0.0, -1.0])
    return np.column_stack([np.cross(y, z), y, z])


@register_demonstrator
class SquareDemonstrator(ScriptedDemonstrator):
    """Grasp the square nut by its handle and place it on the square peg."""

    task = "square"

    def __init__(
        self, env: RobosuiteEnv, profile: OperatorProfile, rng: np.random.Generator, variant: str = "success"
    ) -> None:
        super().__init__(env, profile, rng, variant)
        spread = profile.strategy_spread
        u = lambda lo, hi: float(self.rng.uniform(lo, hi)) * spread
        via = np.zeros(2)
        if self.rng.random() < 0.5 * spread:
            via = self.rng.uniform(-0.08, 0.08, size=2)
        self._plan = _Strategy(
            grasp_x=GRASP_X + u(-0.005, 0.008),
            hover=0.05 + u(0.0, 0.06),
            clearance=0.012 + u(0.0, 0.05),
            heading_offset=u(-0.6, 0.6),
            via=via,
        )
        self._table_z, self._peg = float(self.task_env.table_offset[2]), self.body_pos("peg1")
        self._peg_top = float(self._peg[2]) + PEG_HALF_HEIGHT
        self._base = self.base_pos(0)
        self._heading = _bearing(self._base, self._peg)  # peg -> robot base
        self._gain = 1.0 / (1.0 + 0.3 * profile.lag_steps)  # gentler when the operator reacts late
        self._budget = int(240 + 360 / max(profile.speed, 0.2))
        self._t = self._replans = self._misses = self._grasps = 0
        self._tilted_steps = self._ok_steps = self._progress_t = 0
        self.phases = Phases(
            [
                ("approach", self._approach),  # hover over the grasp point, wrist at the grasp yaw
                ("descend", self._descend),  # lower the open fingers around the handle
                ("close", self._close),  # close, then check that the fingers hold something
                ("lift", self._lift),  # raise the nut off the table
                ("transport", self._transport),  # nut over peg1 at carry height, handle to the robot
                ("insert", self._insert),  # lower the nut around the peg
                ("release", self._release),  # open and rise
                ("reopen", self._reopen),  # missed or dropped: open, rise, re-plan the grasp
                ("backoff", self._backoff),  # hesitation or re-plan: back off, then resume a phase
            ],
            on_enter=self._entered,
        )
        self._resume = "approach"
        self._need_plan, self._hesitated, self._via_left = True, False, bool(np.any(via))
        self._yaw = self._nut_yaw = self._grasp_yaw = self._insert_nut_yaw = 0.0
        self._raw_yaws: tuple[float, float] | None = None
        self._prev_pos: np.ndarray | None = None
        self._integral, self._kept_integral, self._vel = np.zeros(3), np.zeros(3), np.zeros(3)
        self._aim, self._backoff_to = np.zeros(3), np.zeros(3)
        self._grasp_x, self._grasp_dz = GRASP_X, GRASP_DZ
        self._best, self._hold_dist, self._nut_z, self._low = np.inf, 0.0, 0.0, (0.0, 0)

    def _nut(self) -> tuple[np.ndarray, np.ndarray]:
        return self.body_pos("SquareNut_main"), self.body_mat("SquareNut_main")

    def _track(self, obs: Obs) -> None:
        """Unwrapped eef and nut yaw, eef velocity, and how long the nut has lain tilted."""
        eef, (nut, n) = self.eef_mat(obs), self._nut()
        raw = (float(np.arctan2(eef[1, 1], eef[0, 1])), float(np.arctan2(n[1, 0], n[0, 0])))
        if self._raw_yaws is None:
            self._yaw, self._nut_yaw = raw
        else:
            self._yaw += wrap(raw[0] - self._raw_yaws[0])
            self._nut_yaw += wrap(raw[1] - self._raw_yaws[1])
        self._raw_yaws = raw
        pos = self.eef_pos(obs)
        self._vel, self._prev_pos = pos - (pos if self._prev_pos is None else self._prev_pos), pos
        lying = n[2, 2] < 0.8 and nut[2] < self._peg_top - 0.02  # on its side, or propped up
        self._tilted_steps = self._tilted_steps + 1 if lying else 0

    def _entered(self, phase: str) -> None:
        self._ok_steps, self._integral = 0, np.zeros(3)
        self._best, self._progress_t = np.inf, self._t

    def _tol(self, base: float, cap: float) -> float:
        """A tolerance widened by `precision` (to `cap`) and by impatience (x2 as a phase drags)."""
        impatience = 1.0 + min(1.0, self.phases.t / PATIENCE_STEPS)
        return min(base * self.profile.precision, cap) * impatience

    def _stalled(self) -> bool:
        """No progress toward a far waypoint for longer than a slow operator's pause."""
        return self._best > 0.015 and self._t - self._progress_t > STALL_STEPS / self.profile.speed

    def _opening(self, obs: Obs) -> float:
        return float(obs["robot0_gripper_qpos"][0] - obs["robot0_gripper_qpos"][1])

    def _held(self, obs: Obs) -> bool:
        """The nut still hangs from the fingers (it may pivot about the grasp, but not slip off)."""
        dist = float(np.linalg.norm(self.eef_pos(obs) - self._nut()[0]))
        return abs(dist - self._hold_dist) < 0.02 and self._opening(obs) > 0.008

    def _goto(
        self, obs: Obs, target: np.ndarray, yaw: float, grip: float, *, speed: float = 1.0, integrate: bool = False
    ) -> np.ndarray:
        """Drive the eef toward `target` (world) with the wrist at unwrapped `yaw`."""
        err = target - self.eef_pos(obs)
        dist = float(np.linalg.norm(err))
        fresh = self.phases.t > 0  # not the old phase's last command after a transition
        remaining = dist + 0.05 * abs(yaw - self._yaw)  # turning the wrist is progress too
        if fresh and remaining < self._best - 0.002:
            self._best, self._progress_t = remaining, self._t
        if fresh and integrate and dist < 0.02 and float(np.linalg.norm(self._vel)) < 0.002:
            self._integral = np.clip(self._integral + KI * err, -I_MAX, I_MAX)
        damping = KD * self._vel if dist < 0.05 else 0.0  # brake early: a held nut overshoots
        command = self.eef_pos(obs) + self._gain * err + self._integral - damping
        mat = _down(self._yaw + float(np.clip(yaw - self._yaw, -YAW_STEP, YAW_STEP)))
        pace = PACE if dist > 0.04 else 1.0  # unhurried cruise, full authority near the goal
        return self.arm_action(obs, command, mat, grip, speed=pace * speed)

    def _move_nut(self, obs: Obs, nut_goal: np.ndarray, *, integrate: bool = False) -> np.ndarray:
        """Drive the held nut's centre toward `nut_goal`, turning it to its insertion heading."""
        target = self.eef_pos(obs) + nut_goal - self._nut()[0]
        return self._goto(obs, target, self._yaw + self._carry_turn(obs), 1.0, integrate=integrate)

    def _carry_turn(self, obs: Obs) -> float:
        """Wrist yaw still to turn for the nut's insertion heading, cut short of joint 7's limit."""
        j7 = float(obs["robot0_joint_pos"][6])  # eef yaw up -> joint 7 down
        return float(np.clip(self._insert_nut_yaw - self._nut_yaw, j7 - J7_HARD, j7 + J7_HARD))

    def _over_handle(self, obs: Obs, target: np.ndarray, z_tol: float, slack: float = 1.0) -> bool:
        """The eef is at `target` within the grasp tolerance (pads between nut wall and tip)."""
        err = self._nut()[1].T @ (target - self.eef_pos(obs))
        along = self._tol(0.006, 0.008) * slack
        return bool(abs(err[0]) < along and abs(err[1]) < 1.5 * along and abs(err[2]) < z_tol)

    def _grasp_point(self) -> np.ndarray:
        pos, mat = self._nut()
        return pos + mat[:, 0] * self._grasp_x + np.array([0.0, 0.0, self._grasp_dz])

    def _back_off(self, resume: str, obs: Obs) -> None:
        """Hesitate: retreat up and aside, then return to `resume`."""
        offset = np.append(self.rng.uniform(-0.03, 0.03, size=2), self.rng.uniform(0.03, 0.07))
        self._backoff_to, self._resume = self.eef_pos(obs) + offset, resume
        self.phases.enter("backoff")

    def _aim_error(self) -> np.ndarray:
        """A sloppy operator's first aim misses by a few mm and needs a correction move."""
        std = 0.008 * max(0.0, self.profile.precision - 1.0)
        return np.append(np.clip(self.rng.normal(0.0, std, size=2), -0.02, 0.02), 0.0)

    def _plan_grasp(self, obs: Obs) -> None:
        """Pick the grasp point, the wrist-yaw branch and the insertion heading for this try."""
        nut = self._nut()[0]
        self._grasps += 1
        miss = self.rng.random() < self.profile.miss_grasp_prob and self._misses < 2
        self._misses += int(miss)
        self._grasp_x, self._grasp_dz = self._plan.grasp_x, GRASP_DZ
        if miss and self.rng.random() < 0.5:
            self._grasp_x = MISS_X
        elif miss:
            self._grasp_dz = GRASP_DZ + 0.03  # closes above the handle
        self._aim, self._hesitated = self._aim_error(), False
        # j7 ~ j1 - yaw + c: the arm's turn about its base (j1) on the way shifts joint 7 too
        j7 = float(obs["robot0_joint_pos"][6])
        reach = _bearing(nut, self._base) - _bearing(self.eef_pos(obs), self._base)
        carry = _bearing(self._peg, self._base) - _bearing(nut, self._base)
        # insertion heading: in the window around the peg-to-robot direction, near the present one
        window = HEADING_WINDOW
        nearest = float(np.clip(wrap(self._nut_yaw - self._heading), -window, window))
        offset = float(np.clip(nearest + self._plan.heading_offset, -window, window))
        d1 = wrap(self._nut_yaw + np.pi / 2 - self._yaw)
        options = []
        for heading in (self._heading + offset, self._heading):  # the window centre as a fallback
            c1 = wrap(heading - self._nut_yaw)
            for grasp_turn in (d1 - np.pi, d1, d1 + np.pi):  # the fingers are symmetric
                for carry_turn in (c1 - 2 * np.pi, c1, c1 + 2 * np.pi):
                    j7_grasp = j7 - grasp_turn + reach
                    worst = max(abs(j7_grasp), abs(j7_grasp - carry_turn + carry))
                    cost = abs(grasp_turn) + abs(carry_turn) + 10.0 * max(0.0, worst - J7_PLAN)
                    options.append((cost, grasp_turn, carry_turn))
        options.sort(key=lambda o: o[0])
        valid = [o for o in options if o[0] < min(10.0, options[0][0] + 1.5)] or options[:1]
        pick = valid[0]
        if len(valid) > 1 and self.rng.random() < 0.5 * self.profile.strategy_spread:
            pick = valid[int(self.rng.integers(1, len(valid)))]
        self._grasp_yaw, self._insert_nut_yaw = self._yaw + pick[1], self._nut_yaw + pick[2]

    def act(self, obs: Obs) -> np.ndarray:
        self._t += 1
        self.phases.tick()
        self._track(obs)
        if self._need_plan:
            self._need_plan = False
            self._plan_grasp(obs)
        return self.phases.run(obs)

    def _replan(self, obs: Obs, resume: str) -> None:
        """No progress (a joint limit, a collision): back off and plan this stage afresh."""
        self._replans += 1
        self._need_plan = resume == "approach"
        self._back_off(resume, obs)

    def _approach(self, obs: Obs) -> np.ndarray:
        target = self._grasp_point() + self._aim + np.array([0.0, 0.0, self._plan.hover])
        if self._via_left:  # a detour first: approach paths vary
            target = target + np.append(self._plan.via, 0.04)
            self._via_left = bool(np.linalg.norm(target - self.eef_pos(obs)) >= 0.03)
            return self._goto(obs, target, self._grasp_yaw, -1.0)
        # a waypoint, not the grasp: DESCEND does the fine alignment
        turned = abs(self._grasp_yaw - self._yaw) < 0.25
        if self._over_handle(obs, target, 0.02, slack=2.0) and turned:
            if np.any(self._aim):
                self._aim = np.zeros(3)  # correction move onto the real target
            elif not self._hesitated and self.rng.random() < self.profile.hesitation_prob:
                self._hesitated = True
                self._back_off("approach", obs)
            else:
                self.phases.enter("descend")
        elif self._stalled():
            self._replan(obs, "approach")
        return self._goto(obs, target, self._grasp_yaw, -1.0)

    def _descend(self, obs: Obs) -> np.ndarray:
        target = self._grasp_point()
        self._kept_integral = self._integral.copy()  # carried into CLOSE
        if self._over_handle(obs, target, 0.006):
            self.phases.enter("close")
        elif self._stalled():
            self.phases.enter("reopen")
        elif not self._over_handle(obs, target, 1.0, slack=1.5):
            target = target + np.array([0.0, 0.0, 0.03])  # drifted off: correct above the handle
        speed = 0.6 if self.eef_pos(obs)[2] - target[2] < 0.03 else 1.0  # slow in the last 3 cm
        return self._goto(obs, target, self._grasp_yaw, -1.0, speed=speed, integrate=True)

    def _close(self, obs: Obs) -> np.ndarray:
        if self.phases.t == 1:
            self._integral = self._kept_integral
        # keep servoing on the grasp point while the fingers close (the operator's hand drifts)
        target = self._grasp_point() if self._opening(obs) > 0.045 else self.eef_pos(obs)
        action = self._goto(obs, target, self._grasp_yaw, 1.0, speed=0.6, integrate=True)
        # done once the fingers have moved and stopped (a pause may delay the button press)
        settled = np.all(np.abs(obs["robot0_gripper_qvel"]) < 0.01) and self._opening(obs) < 0.07
        if self.phases.t > 8 + self.profile.lag_steps and (settled or self.phases.t > 60):
            if self._opening(obs) < 0.008:  # closed on nothing
                self.phases.enter("reopen")
            else:
                self._hold_dist = float(np.linalg.norm(self.eef_pos(obs) - self._nut()[0]))
                self.phases.enter("lift")
        return action

    def _reopen(self, obs: Obs) -> np.ndarray:
        if self.phases.t == 1:
            self._backoff_to = self.eef_pos(obs) + np.array([0.0, 0.0, 0.05])
        if self._opening(obs) > 0.06 and self.eef_pos(obs)[2] > self._backoff_to[2] - 0.02:
            self._need_plan = True
            self.phases.enter("approach")
        return self._goto(obs, self._backoff_to, self._yaw, -1.0)

    def _lift(self, obs: Obs) -> np.ndarray:
        nut = self._nut()[0]
        if not self._held(obs):
            self.phases.enter("reopen")
        elif nut[2] > self._table_z + 0.05:
            self.phases.enter("transport")
            self._aim, self._hesitated = self._aim_error(), False
        return self._move_nut(obs, np.append(nut[:2], self._table_z + 0.08))

    def _transport(self, obs: Obs) -> np.ndarray:
        nut = self._nut()[0]
        carry_z = self._peg_top + NUT_HALF_HEIGHT + self._plan.clearance
        goal = np.append(self._peg[:2], carry_z) + self._aim
        err = goal - nut
        far = float(np.linalg.norm(err[:2]))
        if nut[2] - NUT_HALF_HEIGHT < self._peg_top + 0.01 and far > 1e-6:
            # still low: stop 10 cm short of the peg until the nut clears its top
            goal[:2] = nut[:2] + err[:2] * max(0.0, far - 0.10) / far
        aligned = far < self._tol(0.004, 0.010) and abs(err[2]) < 0.01
        self._ok_steps = self._ok_steps + 1 if aligned and abs(self._carry_turn(obs)) < 0.3 else 0
        if not self._held(obs):
            self.phases.enter("reopen")
        elif self._ok_steps >= 2:  # settled there, not overshooting through
            if np.any(self._aim):
                self._aim = np.zeros(3)  # correction move onto the real target
            elif not self._hesitated and self.rng.random() < self.profile.hesitation_prob:
                self._hesitated = True
                self._back_off("transport", obs)
            else:
                self.phases.enter("insert")
        elif self._stalled():
            self._replan(obs, "transport")
        return self._move_nut(obs, goal, integrate=True)

    def _insert(self, obs: Obs) -> np.ndarray:
        nut = self._nut()[0]
        xy_err = float(np.linalg.norm(self._peg[:2] - nut[:2]))
        above = nut[2] - NUT_HALF_HEIGHT > self._peg_top - 0.004
        if self.phases.t == 1:
            self._nut_z, self._low = float(nut[2]), (float(nut[2]), self._t)
        if nut[2] < self._low[0] - 0.002:
            self._low = (float(nut[2]), self._t)
        self._nut_z = max(self._nut_z - 0.012 * self.profile.speed, nut[2] - 0.03, self._table_z)
        if above and xy_err > self._tol(0.004, 0.006):
            # not centred: rest lightly on the peg top and slide until the hole finds the peg
            self._nut_z = max(self._nut_z, self._peg_top + NUT_HALF_HEIGHT - 0.002)
        if nut[2] < self._table_z + 0.045:
            self.phases.enter("release")
        elif not self._held(obs):
            self.phases.enter("reopen")
        elif above and self._t - self._low[1] > JAM_STEPS / self.profile.speed:
            self.phases.enter("transport")  # jammed on the peg top: lift, re-align, retry
        return self._move_nut(obs, np.append(self._peg[:2], self._nut_z), integrate=True)

    def _release(self, obs: Obs) -> np.ndarray:
        if self.phases.t == 1:
            self._backoff_to = self.eef_pos(obs) + np.array([0.0, 0.0, 0.08])
        target = self._backoff_to if self._opening(obs) > 0.06 else self.eef_pos(obs)
        return self._goto(obs, target, self._yaw, -1.0)

    def _backoff(self, obs: Obs) -> np.ndarray:
        grip = 1.0 if self._resume == "transport" else -1.0
        if np.linalg.norm(self._backoff_to - self.eef_pos(obs)) < self._tol(0.015, 0.03):
            self.phases.enter(self._resume)
        return self._goto(obs, self._backoff_to, self._yaw, grip)

    def gave_up(self) -> bool:
        """Out of time, too many stalls or grasps, or the nut lies where no re-grasp can help."""
        if self._t > self._budget or self._replans > MAX_REPLANS or self._grasps > MAX_GRASPS:
            return True
        nut = self._nut()[0]
        peg2 = self.body_pos("peg2")
        near_peg2 = nut[2] < self._table_z + 0.03 and np.linalg.norm(nut[:2] - peg2[:2]) < 0.05
        fallen = nut[2] < self._table_z - 0.05
        out_of_reach = fallen or abs(nut[1]) > 0.4 or not -0.3 < nut[0] < 0.35
        return bool(self._tilted_steps > MAX_TILTED or near_peg2 or out_of_reach)
