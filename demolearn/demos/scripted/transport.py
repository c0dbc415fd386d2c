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
"""

from __future__ import annotations

from collections.abc import Callable
from typing import ClassVar

import numpy as np
from robosuite.utils import transform_utils as T

from demolearn.demos.profiles import OperatorProfile
from demolearn.demos.scripted.base import ScriptedDemonstrator, register_demonstrator
from demolearn.demos.scripted.transport_plan import (
    ArmScript,
    Pose,
    PoseFn,
    Step,
    down_mat,
    horizontal,
    nearest_sign,
    oriented,
)
from demolearn.envs.robosuite_env import Obs, RobosuiteEnv

DOWN_AXIS = np.array([0.0, 0.0, -1.0])
TABLE_Z = 0.80
"""Height of both table tops."""
BIN_BASE_Z = 0.811
"""Height of the inner floor of the bins."""
DROP_Z = BIN_BASE_Z + 0.09
"""Handle height at which the hammer is let go into the target bin (walls end at 0.95)."""
CARRY_Z = 1.03
"""Eef height for moving held objects over the bin walls (top at 0.95)."""
MAX_RETRIES = 5
"""Grasp attempts per object after the first before giving up."""
MAX_STALLS = 5
"""Stall recoveries per arm before giving up."""
REACTION_STEPS = (3, 19)
"""Range of the steps an operator takes to react to the partner's cue (e.g. hammer presented)."""
TEMPO_STD = 0.12
"""Spread of an operator's overall tempo from one demonstration to the next."""
GRASP_PITCH = 0.35
"""Tilt (rad) of the giver's hand toward its own base when it takes the hammer from the bin: the
bin is close to that arm's base, and a vertical hand would fold the elbow onto its limit."""
MAX_HAND_TILT = 0.45
"""Largest tilt (rad) of the giver's fingers from vertical while it presents the hammer."""
RECEIVE_PITCH = 0.5
"""Tilt (rad) of the receiving hand toward the giver: the hand-over point is near the limit of
both arms' reach, and fingers pointing forward reach ~7 cm further than fingers pointing down."""


def _gap(obs: Obs, arm: int) -> float:
    q = np.asarray(obs[f"robot{arm}_gripper_qpos"])
    return float(q[0] - q[1])


@register_demonstrator
class TransportDemonstrator(ScriptedDemonstrator):
    """Lid off, hammer out (arm 0); trash out (arm 1); handover; hammer into the target bin."""

    task = "transport"
    partner: ClassVar[OperatorProfile | None] = None
    """Profile of the arm-1 operator when the class is used without the `partner` keyword."""
    pace: ClassVar[float] = 1.0
    """Cruise speed (fraction of the controller's 0.05 m/step) of a speed-1.0 operator."""

    def __init__(self, env: RobosuiteEnv, profile: OperatorProfile, rng: np.random.Generator,
                 variant: str = "success", partner: OperatorProfile | None = None) -> None:
        super().__init__(env, profile, rng, variant)
        self.partner_profile = partner or type(self).partner or profile
        self.profiles = (profile, self.partner_profile)
        self.events: dict[str, int] = {}
        """Control step at which each coordination event (lid removed, hammer presented...) happened."""
        self.t = 0
        self.attempts: dict[str, int] = {}
        self._failed = False
        sim = env.sim
        self.handle_half = float(sim.model.geom_size[sim.model.geom_name2id("payload_handle")][2])
        self.head_half = float(sim.model.geom_size[sim.model.geom_name2id("payload_head")][1])
        self.neutral = [-self.base_mat(arm)[:, 1] for arm in range(2)]
        """Closing axis of each hand at its neutral wrist angle (joint 7 mid-range)."""
        self.home = [self._home(arm) for arm in range(2)]
        """A well-conditioned eef point per arm: 0.45 m in front of its base, at z 1.0."""
        # the recorder's operator filter delays both arms by the (arm 0) profile's lag
        self.scripts = [ArmScript(self, arm, self._cruise(arm), self._recover, profile.lag_steps)
                        for arm in range(2)]
        self._choose_strategy()
        self._planned = False

    def _home(self, arm: int) -> np.ndarray:
        base = self.body_pos(self.env.env.robots[arm].robot_model.root_body)
        return np.r_[(base + 0.45 * self.base_mat(arm)[:, 0])[:2], 1.0]

    # ------------------------------------------------------------------ strategy
    def _cruise(self, arm: int) -> float:
        """Cruise speed passed to `arm_action` (which multiplies in arm 0's profile speed)."""
        tempo = float(np.clip(self.rng.normal(1.0, TEMPO_STD), 0.7, 1.3))
        return self.pace * tempo * self.profiles[arm].speed / self.profile.speed

    def _u(self, low: float, high: float, arm: int | None = None) -> float:
        """A uniform draw scaled by the strategy spread (0 for a fixed strategy)."""
        spread = (self.profiles[arm].strategy_spread if arm is not None
                  else 0.5 * (self.profiles[0].strategy_spread + self.profiles[1].strategy_spread))
        return float(self.rng.uniform(low, high)) * spread

    def _choose_strategy(self) -> None:
        spread = 0.5 * (self.profiles[0].strategy_spread + self.profiles[1].strategy_spread)
        self.order = "parallel"
        if self.rng.random() < 0.5 * spread:
            self.order = str(self.rng.choice(["lid_first", "trash_first"]))
        self.approach_h = [0.08 + self._u(-0.02, 0.05, arm) for arm in range(2)]
        self.via = [self.rng.random() < 0.5 * self.profiles[arm].strategy_spread for arm in range(2)]
        self.lid_offset = self._u(-0.025, 0.025, 0)
        self.lid_place = np.array([-0.2 + self._u(-0.06, 0.06, 0), -0.45 + self._u(-0.04, 0.04, 0)])
        self.grip_jitter = (self._u(-0.008, 0.008, 0), self._u(-0.008, 0.008, 1))
        self.handover = np.array([0.02 + self._u(-0.08, 0.08), -0.10 + self._u(-0.02, 0.02),
                                  1.05 + self._u(-0.05, 0.05)])
        self.trash_alt_face = self.rng.random() < 0.3 * self.profiles[1].strategy_spread

    # ------------------------------------------------------------------ coordination
    def _signal(self, event: str) -> None:
        self.events.setdefault(event, self.t)

    def _noticed(self, event: str) -> Callable[[], bool]:
        """Condition: `event` happened and the partner has had time to react to it.

        Two operators coordinate by watching each other; each cue is noticed after a reaction
        time drawn per cue (task-level timing, unlike the action-level lag of the filter).
        """
        delay = int(self.rng.integers(*REACTION_STEPS))
        return lambda: event in self.events and self.t - self.events[event] >= delay

    # ------------------------------------------------------------------ object geometry
    def hammer_axis(self, obs: Obs) -> np.ndarray:
        """Unit handle axis, pointing from the handle toward the head."""
        return T.quat2mat(np.asarray(obs["payload_quat"]))[:, 2]

    def hammer_center(self, obs: Obs) -> np.ndarray:
        """Middle of the hammer's full length (handle plus head)."""
        return np.asarray(obs["payload_pos"]) + self.head_half * self.hammer_axis(obs)

    def grasp_offset(self, obs: Obs, arm: int) -> float:
        """Signed handle coordinate (head side positive) where `arm` takes the hammer.

        Each arm holds the half of the handle on its own side. The hammer's centre of mass is
        ~4.5 cm from the handle centre toward the head and the fingers resist little torque
        about their closing axis, so both grips stay near the middle: the giver (arm 0) 3 cm
        off centre (further would fold its elbow onto the joint limit: the start bin is close
        to its base), the receiver ~9.5 cm from the giver, 6-6.5 cm off centre.
        """
        head_at_arm0 = float(self.hammer_axis(obs)[1]) < 0.0
        if arm == 0:
            s = 0.03 if head_at_arm0 else -0.03
        else:
            s = -0.06 if head_at_arm0 else 0.065
        return s + self.grip_jitter[arm] * (1.0 if s > 0 else -1.0)

    def handle_point(self, obs: Obs, s: float) -> np.ndarray:
        """The point at handle coordinate `s` (from the handle centre, toward the head)."""
        return np.asarray(obs["payload_pos"]) + s * self.hammer_axis(obs)

    def level_hold(self, obs: Obs, arm: int, direction: np.ndarray) -> np.ndarray:
        """Hand orientation that puts the held handle horizontal, grip-to-centre along `direction`.

        Built from the current hand-to-hammer relation, so it also undoes a handle that has
        pitched in the fingers (the closing axis stays horizontal).
        """
        hand = self.eef_mat(obs, arm)
        c_hand = np.array([0.0, 1.0, 0.0])
        v = hand.T @ (np.asarray(obs["payload_pos"]) - self.eef_pos(obs, arm))
        if abs(float(np.dot(v, self.hammer_axis(obs) @ hand))) < 0.01:  # gripping near the centre
            v = hand.T @ self.hammer_axis(obs)
        v = v - np.dot(v, c_hand) * c_hand
        v = v / max(float(np.linalg.norm(v)), 1e-9)
        src = np.stack([c_hand, v, np.cross(c_hand, v)], axis=1)
        want = horizontal(direction)
        closing = nearest_sign(np.cross(want, [0.0, 0.0, 1.0]), hand[:, 1])
        dst = np.stack([closing, want, np.cross(closing, want)], axis=1)
        target = dst @ src.T
        # the fingers stay within MAX_HAND_TILT of vertical (an arm stretched toward the partner
        # cannot tip its hand back further); a hammer that slipped more stays tilted
        tilt = float(np.arccos(np.clip(-target[2, 2], -1.0, 1.0)))
        if tilt > MAX_HAND_TILT:
            d = target[:, 2]
            toward_down = np.sign(float(np.dot(np.cross(d, DOWN_AXIS), closing))) or 1.0
            angle = toward_down * (tilt - MAX_HAND_TILT)
            target = T.quat2mat(T.axisangle2quat(closing * angle)) @ target
        return target

    def closing_for(self, arm: int, axis: np.ndarray) -> np.ndarray:
        """Down-pointing orientation closing along `axis`, on the wrist branch nearest neutral."""
        return down_mat(nearest_sign(horizontal(axis), self.neutral[arm]))

    def held(self, obs: Obs, arm: int) -> bool:
        return _gap(obs, arm) > 0.01

    # ------------------------------------------------------------------ generic skills
    def _fixed(self, arm: int, gripper: float, name: str, steps: int,
               on_done: Callable[[Obs], None] | None = None, lift: float = 0.0) -> Step:
        """Stay at (or `lift` above) the pose held when the step starts, for `steps` steps."""
        anchor: dict[str, Pose] = {}

        def enter(obs: Obs) -> None:
            anchor["p"] = (self.eef_pos(obs, arm) + [0.0, 0.0, lift], self.eef_mat(obs, arm))

        return Step(name, lambda o: anchor["p"], gripper, tol=None if lift == 0 else 0.015,
                    min_steps=steps, max_steps=steps + 60, on_enter=enter, on_done=on_done,
                    timeout_ok=True, speed=0.6)

    def _holding(self, arm: int, name: str, steps: list[Step],
                 again: Callable[[], list[Step]]) -> list[Step]:
        """Mark `steps` as carrying object `name`: if it slips out, drop them and start `again`."""
        def lost(obs: Obs) -> None:
            if self._on_floor(obs):
                self._failed = True
                return
            self.attempts[name] = self.attempts.get(name, 0) + 1
            if self.attempts[name] > MAX_RETRIES:
                self._failed = True
                return
            script = self.scripts[arm]
            while script.queue and script.queue[0].name.startswith(f"{name}_"):
                script.queue.popleft()
            script.interrupt([self._fixed(arm, -1.0, f"{name}_reopen", 6)] + again())

        for step in steps:
            step.abort = lambda o: not self.held(o, arm)
            step.on_abort = lost
        return steps

    def _give_up(self) -> list[Step]:
        """Re-plan for a hammer dropped on the partner's side: not attempted."""
        self._failed = True
        return []

    def _on_floor(self, obs: Obs) -> bool:
        return any(float(obs[k][2]) < TABLE_Z - 0.1 for k in ("payload_pos", "trash_pos"))

    def _transit(self, arm: int, name: str, gripper: float, mat: np.ndarray) -> Step:
        """Pass in front of the arm when crossing from one side of its table to the other.

        The straight line between the two bins runs ~0.36 m from the base, where a hand held
        level at carrying height folds the elbow onto its joint limit; the arm's home point is
        ~0.45 m out.
        """
        via = np.r_[self.home[arm][:2], CARRY_Z]
        return Step(name, lambda o: (via, mat), gripper, tol=0.06, max_steps=80, timeout_ok=True)

    def _close(self, arm: int, name: str, on_done: Callable[[Obs], None]) -> Step:
        """Close the gripper in place until the fingers stop (on the object or on each other)."""
        anchor: dict[str, Pose] = {}
        lag = self.profiles[arm].lag_steps

        def enter(obs: Obs) -> None:
            anchor["p"] = (self.eef_pos(obs, arm), self.eef_mat(obs, arm))

        def still(obs: Obs) -> bool:
            return float(np.max(np.abs(obs[f"robot{arm}_gripper_qvel"]))) < 0.02

        return Step(name, lambda o: anchor["p"], 1.0, tol=None, min_steps=6 + lag, until=still,
                    max_steps=30 + lag, on_enter=enter, on_done=on_done, timeout_ok=True)

    def _wait(self, arm: int, name: str, cond: Callable[[], bool], gripper: float,
              pose: PoseFn | None = None) -> Step:
        """Hold (or move to `pose`) until `cond()` holds."""
        anchor: dict[str, Pose] = {}

        def enter(obs: Obs) -> None:
            anchor["p"] = (self.eef_pos(obs, arm), self.eef_mat(obs, arm))

        return Step(name, pose or (lambda o: anchor["p"]), gripper, tol=None,
                    until=lambda o: cond(), max_steps=2000, on_enter=enter, timeout_ok=True)

    def _pick(self, arm: int, name: str, grasp: PoseFn, lift_to: float | None,
              lifted: Callable[[Obs], bool], on_held: Callable[[Obs], None] | None = None,
              speed: float = 1.0, min_z: float = 0.0) -> list[Step]:
        """Approach above, descend, close, lift; re-grasp on a miss (closed-loop on `grasp`).

        Without `lift_to` the object stays where it is grasped (taking the handed-over hammer).
        `on_held` runs once the grasp (and lift) is verified. The pre-grasp pose is at least at
        `min_z` (above bin walls), so the hand enters a bin from above.
        """
        steps: list[Step] = []
        own: list[Step] = []  # this attempt's steps, for `_regrasp` to drop
        retry = (arm, name, grasp, lift_to, lifted, on_held, speed, min_z, own)
        prof = self.profiles[arm]
        attempt = self.attempts.get(name, 0)
        tol = 0.012 * prof.precision
        slow = 1.0 / max(0.3, prof.speed)  # step budgets grow for slower operators
        h = self.approach_h[arm]

        def above(dz: float, floor: float = 0.0) -> PoseFn:
            """`dz` back along the approach direction (straight up for a top-down grasp)."""
            def pose(o: Obs) -> Pose:
                p, m = grasp(o)
                q = p - dz * (m[:, 2] if m is not None else DOWN_AXIS)
                return np.r_[q[:2], max(q[2], floor)], m
            return pose

        if self.via[arm] and attempt == 0:
            side = np.array([self.rng.uniform(-0.1, 0.1), 0.0, self.rng.uniform(0.02, 0.06)])

            def via(o: Obs) -> Pose:  # a detour: come in from one side, a little higher
                p, m = above(h, min_z)(o)
                return p + side, m

            steps.append(Step(f"{name}_via", via, -1, tol=0.04, speed=speed, max_steps=120,
                              timeout_ok=True))
        steps.append(Step(f"{name}_approach", above(h, min_z), -1, tol=tol, rot_tol=0.15 * prof.precision,
                          speed=speed, max_steps=250))
        if self.rng.random() < prof.hesitation_prob:
            back = np.array([self.rng.uniform(-0.03, 0.03), self.rng.uniform(-0.03, 0.03),
                             self.rng.uniform(0.04, 0.09)])
            steps.append(Step(f"{name}_hesitate", lambda o: (above(h, min_z)(o)[0] + back, None),
                              -1, tol=0.02, speed=0.5, max_steps=60, timeout_ok=True))
            steps.append(Step(f"{name}_reapproach", above(h, min_z), -1, tol=tol, rot_tol=0.15, speed=0.6))
        miss = attempt == 0 and self.rng.random() < prof.miss_grasp_prob
        dz = float(self.rng.uniform(0.03, 0.045)) if miss else 0.0
        descend = above(dz)

        def check_aligned(obs: Obs) -> None:  # ran out of patience far off: back up, try again
            if np.linalg.norm(descend(obs)[0] - self.eef_pos(obs, arm)) > 0.02 * prof.precision:
                self._regrasp(*retry)

        steps.append(Step(f"{name}_descend", descend, -1, tol=0.006 * prof.precision,
                          rot_tol=0.1 * prof.precision, speed=0.6, max_steps=int(50 * slow),
                          timeout_ok=True, gain=1.0, on_done=check_aligned))

        def check_closed(obs: Obs) -> None:
            if not self.held(obs, arm):
                self._regrasp(*retry)
            elif lift_to is None and on_held is not None:
                on_held(obs)

        def check_lifted(obs: Obs) -> None:
            if not (self.held(obs, arm) and lifted(obs)):
                self._regrasp(*retry)
            elif on_held is not None:
                on_held(obs)

        steps.append(self._close(arm, f"{name}_close", check_closed))
        if lift_to is None:
            own.extend(steps)
            return list(steps)
        anchor: dict[str, np.ndarray] = {}

        def enter(obs: Obs) -> None:
            anchor["p"] = self.eef_pos(obs, arm)
            anchor["m"] = self.eef_mat(obs, arm)

        steps.append(Step(f"{name}_lift", lambda o: (np.r_[anchor["p"][:2], lift_to], anchor["m"]),
                          1.0, tol=0.02, speed=0.6 * speed, on_enter=enter, on_done=check_lifted,
                          abort=lambda o: not self.held(o, arm)))
        own.extend(steps)
        return list(steps)

    def _regrasp(self, arm: int, name: str, grasp: PoseFn, lift_to: float | None,
                 lifted: Callable[[Obs], bool], on_held: Callable[[Obs], None] | None,
                 speed: float, min_z: float, failed: list[Step]) -> None:
        """Open, back off and pick again (the rest of the `failed` attempt is dropped)."""
        self.attempts[name] = self.attempts.get(name, 0) + 1
        if self.attempts[name] > MAX_RETRIES:
            self._failed = True
            return
        script = self.scripts[arm]
        while script.queue and any(script.queue[0] is step for step in failed):
            script.queue.popleft()
        retry = [self._fixed(arm, -1.0, f"{name}_reopen", 6)]
        script.interrupt(retry + self._pick(arm, name, grasp, lift_to, lifted, on_held, speed, min_z))

    def _recover(self, script: ArmScript, obs: Obs, step: Step) -> None:
        """Stall handler: go back to the arm's home pose, let it settle, then retry the step.

        Stalls come from joint limits (the elbow folds fully near the base, the arm stretches
        far from it, noisy wrist motion twists the arm's redundant joints) or from contact. The
        home point, where the arm starts, is well inside its range in every joint.
        """
        if script.stalls > MAX_STALLS:
            self._failed = True
            return
        arm = script.arm
        pos = self.eef_pos(obs, arm)
        up = np.r_[pos[:2], max(pos[2] + 0.04, CARRY_Z)]
        home = np.r_[self.home[arm][:2], max(CARRY_Z, pos[2])]
        mat = self.closing_for(arm, self.neutral[arm])
        script.interrupt([
            Step(f"recover_up_{step.name}", lambda o: (up, None), step.gripper, tol=0.03,
                 max_steps=20, timeout_ok=True),
            Step(f"recover_home_{step.name}", lambda o: (home, mat), step.gripper, tol=0.04,
                 rot_tol=0.3, max_steps=80, timeout_ok=True),
            self._fixed(arm, step.gripper, f"recover_settle_{step.name}", 8),
        ], retry_current=True)

    # ------------------------------------------------------------------ arm 0: lid and hammer
    def _plan_arm0(self) -> list[Step]:
        a = 0
        steps: list[Step] = []
        if self.order == "trash_first":  # let the partner get going on the trash first
            steps.append(self._wait(a, "wait_trash", self._noticed("trash_lifted"), -1))
        return steps + self._lid_steps() + self._hammer_steps()

    def _lid_steps(self) -> list[Step]:
        a = 0

        def lid_grasp(o: Obs) -> Pose:
            m = T.quat2mat(np.asarray(o["lid_handle_quat"]))
            return np.asarray(o["lid_handle_pos"]) + self.lid_offset * m[:, 1], self.closing_for(a, m[:, 0])

        def lid_up(o: Obs) -> bool:
            return float(o["lid_handle_pos"][2]) > 0.995

        def lid_lifted(o: Obs) -> None:
            self._signal("lid_lifted")

        steps = self._pick(a, "lid", lid_grasp, CARRY_Z, lid_up, on_held=lid_lifted)
        place = self.lid_place
        lid_mat = self.closing_for(a, np.array([1.0, 0.0, 0.0]))
        carry = [self._transit(a, "lid_transit", 1.0, lid_mat),
                 Step("lid_carry", lambda o: (np.r_[place, CARRY_Z], lid_mat), 1, tol=0.02,
                      rot_tol=0.2),
                 Step("lid_lower", lambda o: (np.r_[place, TABLE_Z + 0.05], lid_mat), 1,
                      tol=0.012, speed=0.7, max_steps=80, timeout_ok=True)]
        steps += self._holding(a, "lid", carry, self._lid_steps)

        def lid_off(o: Obs) -> None:
            self._signal("lid_removed")

        steps.append(self._fixed(a, -1.0, "lid_release", 6, on_done=lid_off))
        steps.append(Step("lid_retreat", lambda o: (np.r_[place, 1.0], lid_mat), -1, tol=0.03,
                          max_steps=60, timeout_ok=True))
        steps.append(self._transit(a, "lid_transit_back", -1.0, lid_mat))
        return steps

    def _hammer_steps(self) -> list[Step]:
        a = 0

        def hammer_grasp(o: Obs) -> Pose:
            u = self.hammer_axis(o)
            closing = nearest_sign(horizontal(np.cross(u, [0, 0, 1.0])), self.neutral[a])
            own_side = horizontal(nearest_sign(u, np.array([0.0, -1.0, 0.0])))
            approach = np.sin(GRASP_PITCH) * own_side + np.cos(GRASP_PITCH) * DOWN_AXIS
            grip = self.handle_point(o, self.grasp_offset(o, a)) + [0.0, 0.0, 0.002]
            return grip, oriented(closing, approach)

        def hammer_up(o: Obs) -> bool:
            return float(o["payload_pos"][2]) > 0.94

        steps = self._pick(a, "hammer", hammer_grasp, 1.02, hammer_up, min_z=1.0)
        toward = np.array([0.0, 1.0, 0.0])
        hand = self.handover

        def present(o: Obs) -> Pose:
            return hand, self.level_hold(o, a, toward)

        def presented(o: Obs) -> None:
            self._signal("presented")

        hold = [Step("hammer_present", present, 1, tol=0.012, rot_tol=0.08),
                Step("hammer_settle", present, 1, tol=0.015, min_steps=4, max_steps=25,
                     until=lambda o: abs(float(self.hammer_axis(o)[2])) < 0.08,
                     timeout_ok=True, on_done=presented),
                self._wait(a, "hammer_wait_receiver", self._noticed("received"), 1, pose=present)]
        steps += self._holding(a, "hammer", hold, self._hammer_steps)

        def released(o: Obs) -> None:
            self._signal("released")

        steps.append(self._fixed(a, -1.0, "hammer_release", 8))
        # straight up first: the hammer's face and claw stick out wider than the open fingers
        steps.append(self._fixed(a, -1.0, "hammer_retract_up", 0, lift=0.07, on_done=released))
        steps.append(Step("hammer_retract", lambda o: (hand + [0.0, -0.18, 0.09], None), -1, tol=0.03,
                          max_steps=80, timeout_ok=True))
        return steps

    # ------------------------------------------------------------------ arm 1: trash, receive, place
    def _plan_arm1(self) -> list[Step]:
        a = 1
        steps: list[Step] = []
        if self.order == "lid_first":  # let the partner get going on the lid first
            steps.append(self._wait(a, "wait_lid", self._noticed("lid_lifted"), -1))
        steps += self._trash_steps()

        hand = self.handover
        recv_mat = oriented(self.neutral[a], [0.0, -np.sin(RECEIVE_PITCH), -np.cos(RECEIVE_PITCH)])
        wait_pos = hand + [0.0, 0.35, 0.12]
        steps.append(Step("to_handover", lambda o: (wait_pos, recv_mat), -1, tol=0.03, rot_tol=0.2,
                          max_steps=200, timeout_ok=True))
        steps.append(self._wait(a, "wait_present", self._noticed("presented"), -1,
                                pose=lambda o: (wait_pos, recv_mat)))
        steps += self._receive_steps()
        return steps

    def _trash_steps(self) -> list[Step]:
        a = 1

        def trash_grasp(o: Obs) -> Pose:
            m = T.quat2mat(np.asarray(o["trash_quat"]))
            faces = sorted((m[:, 0], m[:, 1]), key=lambda ax: -abs(float(np.dot(ax, self.neutral[a]))))
            axis = faces[1] if self.trash_alt_face else faces[0]
            return np.asarray(o["trash_pos"]) + [0, 0, 0.008], self.closing_for(a, axis)

        def trash_up(o: Obs) -> bool:
            return float(o["trash_pos"][2]) > 0.95

        def lifted(o: Obs) -> None:
            self._signal("trash_lifted")

        steps = self._pick(a, "trash", trash_grasp, CARRY_Z, trash_up, on_held=lifted, min_z=1.0)
        # over the bin's half nearer the partner: further from the base, the arm is freer
        drop = np.r_[np.asarray(self.env.env.transport.trash_bin_pos)[:2]
                     + [self._u(-0.05, 0.05, a), -0.04], CARRY_Z]
        # turn the wrist back to neutral on the way: a free wrist drifts toward joint 7's limit
        neutral = self.closing_for(a, self.neutral[a])
        carry = [self._transit(a, "trash_transit", 1.0, neutral),
                 Step("trash_carry", lambda o: (drop, neutral), 1, tol=0.02),
                 Step("trash_lower", lambda o: (drop - [0, 0, 0.12], neutral), 1, tol=0.015,
                      speed=0.5, max_steps=60, timeout_ok=True)]
        steps += self._holding(a, "trash", carry, self._trash_steps)
        steps.append(self._fixed(a, -1.0, "trash_release", 6))

        def check(o: Obs) -> None:
            if bool(o["trash_in_trash_bin"]):
                self._signal("trash_done")
                return
            self.attempts["trash"] = self.attempts.get("trash", 0) + 1
            if self.attempts["trash"] > MAX_RETRIES:
                self._failed = True
            else:  # the cube bounced out: pick it up again from where it lies
                self.scripts[a].interrupt(self._trash_steps())

        steps.append(Step("trash_check", lambda o: (drop, neutral), -1, tol=None, min_steps=6,
                          until=lambda o: bool(o["trash_in_trash_bin"]), max_steps=25,
                          timeout_ok=True, on_done=check))
        return steps

    def _receive_steps(self) -> list[Step]:
        a = 1

        def recv_grasp(o: Obs) -> Pose:
            u = self.hammer_axis(o)
            closing = nearest_sign(horizontal(np.cross(u, [0, 0, 1.0])), self.neutral[a])
            giver = horizontal(nearest_sign(u, np.array([0.0, -1.0, 0.0])))
            approach = np.sin(RECEIVE_PITCH) * giver + np.cos(RECEIVE_PITCH) * DOWN_AXIS
            grip = self.handle_point(o, self.grasp_offset(o, a)) + [0.0, 0.0, 0.002]
            return grip, oriented(closing, approach)

        def received(o: Obs) -> None:
            self._signal("received")

        # no lift: the giver still holds the hammer
        steps = self._pick(a, "receive", recv_grasp, None, lambda o: True, on_held=received)
        steps.append(self._wait(a, "wait_release", self._noticed("released"), 1))
        withdraw: dict[str, Pose] = {}

        def pull(o: Obs) -> None:  # slide the hammer out along its axis, away from the giver
            withdraw["p"] = (self.eef_pos(o, a) + [0.0, 0.1, 0.02], self.eef_mat(o, a))

        withdrawing = Step("hammer_withdraw", lambda o: withdraw["p"], 1, tol=0.02, on_enter=pull,
                           max_steps=60, timeout_ok=True)
        keep: dict[str, np.ndarray] = {}

        def enter(o: Obs) -> None:
            keep["m"] = self.eef_mat(o, a)

        bin_xy = np.asarray(self.env.env.transport.target_bin_pos)[:2]

        def over_bin(z: float | None) -> PoseFn:
            def pose(o: Obs) -> Pose:
                eef = self.eef_pos(o, a)
                xy = bin_xy + (eef - self.hammer_center(o))[:2]
                zz = z if z is not None else eef[2] - (float(o["payload_pos"][2]) - DROP_Z)
                return np.r_[xy, zz], keep["m"]
            return pose

        carry = [withdrawing,
                 Step("hammer_carry", over_bin(CARRY_Z), 1, tol=0.015, on_enter=enter),
                 Step("hammer_lower", over_bin(None), 1, tol=0.015, speed=0.6, max_steps=40,
                      timeout_ok=True)]
        steps += self._holding(a, "hammer", carry, self._give_up)
        steps.append(self._fixed(a, -1.0, "hammer_drop", 10))
        steps.append(self._fixed(a, -1.0, "final_retreat", 0, lift=0.1))
        return steps

    # ------------------------------------------------------------------ demonstrator API
    def act(self, obs: Obs) -> np.ndarray:
        if not self._planned:
            self.scripts[0].plan(self._plan_arm0())
            self.scripts[1].plan(self._plan_arm1())
            self._planned = True
        if self._on_floor(obs):  # an object fell between the tables: unrecoverable
            self._failed = True
        action = np.concatenate([self.scripts[0].act(obs), self.scripts[1].act(obs)])
        self.t += 1
        return action

    def gave_up(self) -> bool:
        return self._failed

    def phase(self) -> tuple[str, str]:
        """Names of the steps the two arms are executing (for debugging and logs)."""
        return self.scripts[0].name, self.scripts[1].name

