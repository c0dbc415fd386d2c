"""Arm skills of the scripted Transport demonstrator, with their re-planning.

`ArmSkills` builds the `Step`s (`transport_plan`) that the sub-tasks are made of, for either
arm: hold still, wait for a cue, close the fingers, pass in front of the arm, pick an object
up. The skills re-plan while they run: a missed grasp opens, backs off and picks again; an
object that slips out of the fingers while carried is picked up again where it lies; a
stalled arm goes home and retries its step. Each has a budget (`MAX_RETRIES` per object,
`MAX_STALLS` per arm) after which the demonstration is given up (`ArmSkills.failed`).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from demolearn.demos.profiles import OperatorProfile
from demolearn.demos.scripted.base import ScriptedDemonstrator
from demolearn.demos.scripted.transport_geometry import CARRY_Z, Scene, closing_for, held, on_floor
from demolearn.demos.scripted.transport_plan import DOWN, ArmScript, Pose, PoseFn, Step
from demolearn.envs.robosuite_env import Obs

MAX_RETRIES = 5
"""Grasp attempts per object after the first before giving up."""
MAX_STALLS = 5
"""Stall recoveries per arm before giving up."""


def _above(grasp: PoseFn, dz: float, floor: float = 0.0) -> PoseFn:
    """`dz` back along the approach direction of `grasp` (straight up for a top-down grasp)."""

    def pose(o: Obs) -> Pose:
        p, m = grasp(o)
        q = p - dz * (m[:, 2] if m is not None else DOWN)
        return np.r_[q[:2], max(q[2], floor)], m

    return pose


class ArmSkills:
    """Step builders of both arms; owns their `ArmScript`s and the retry and give-up state."""

    def __init__(
        self,
        demo: ScriptedDemonstrator,
        profiles: tuple[OperatorProfile, OperatorProfile],
        rng: np.random.Generator,
        scene: Scene,
        cruise: list[float],
        approach_h: tuple[float, float],
        via: tuple[bool, bool],
    ) -> None:
        self.eef_pos, self.eef_mat = demo.eef_pos, demo.eef_mat
        self.profiles = profiles
        self.rng = rng
        self.scene = scene
        self.approach_h = approach_h
        """Per arm, height of the pre-grasp pose above the grasp (along the approach direction)."""
        self.via = via
        """Per arm, whether its first approach to each object detours from one side."""
        self.attempts: dict[str, int] = {}
        """Re-grasps so far per object (lid, hammer, trash, receive)."""
        self.failed = False
        """Set once the demonstration cannot succeed (retries or stalls used up, object lost)."""
        # the recorder's operator filter delays both arms by the (arm 0) profile's lag
        self.scripts = [ArmScript(demo, arm, cruise[arm], self._recover, profiles[0].lag_steps) for arm in range(2)]

    # ------------------------------------------------------------------ generic skills
    def fixed(
        self,
        arm: int,
        gripper: float,
        name: str,
        steps: int,
        on_done: Callable[[Obs], None] | None = None,
        lift: float = 0.0,
    ) -> Step:
        """Stay at (or `lift` above) the pose held when the step starts, for `steps` steps."""
        anchor: dict[str, Pose] = {}

        def enter(obs: Obs) -> None:
            anchor["p"] = (self.eef_pos(obs, arm) + [0.0, 0.0, lift], self.eef_mat(obs, arm))

        return Step(
            name,
            lambda o: anchor["p"],
            gripper,
            tol=None if lift == 0 else 0.015,
            min_steps=steps,
            max_steps=steps + 60,
            on_enter=enter,
            on_done=on_done,
            timeout_ok=True,
            speed=0.6,
        )

    def wait(self, arm: int, name: str, cond: Callable[[], bool], gripper: float, pose: PoseFn | None = None) -> Step:
        """Hold (or move to `pose`) until `cond()` holds."""
        anchor: dict[str, Pose] = {}

        def enter(obs: Obs) -> None:
            anchor["p"] = (self.eef_pos(obs, arm), self.eef_mat(obs, arm))

        return Step(
            name,
            pose or (lambda o: anchor["p"]),
            gripper,
            tol=None,
            until=lambda o: cond(),
            max_steps=2000,
            on_enter=enter,
            timeout_ok=True,
        )

    def close(self, arm: int, name: str, on_done: Callable[[Obs], None]) -> Step:
        """Close the gripper in place until the fingers stop (on the object or on each other)."""
        anchor: dict[str, Pose] = {}
        lag = self.profiles[arm].lag_steps

        def enter(obs: Obs) -> None:
            anchor["p"] = (self.eef_pos(obs, arm), self.eef_mat(obs, arm))

        def still(obs: Obs) -> bool:
            return float(np.max(np.abs(obs[f"robot{arm}_gripper_qvel"]))) < 0.02

        return Step(
            name,
            lambda o: anchor["p"],
            1.0,
            tol=None,
            min_steps=6 + lag,
            until=still,
            max_steps=30 + lag,
            on_enter=enter,
            on_done=on_done,
            timeout_ok=True,
        )

    def transit(self, arm: int, name: str, gripper: float, mat: np.ndarray) -> Step:
        """Pass in front of the arm when crossing from one side of its table to the other.

        The straight line between the two bins runs ~0.36 m from the base, where a hand held
        level at carrying height folds the elbow onto its joint limit; the arm's home point is
        ~0.45 m out.
        """
        via = np.r_[self.scene.home[arm][:2], CARRY_Z]
        return Step(name, lambda o: (via, mat), gripper, tol=0.06, max_steps=80, timeout_ok=True)

    def holding(self, arm: int, name: str, steps: list[Step], again: Callable[[], list[Step]]) -> list[Step]:
        """Mark `steps` as carrying object `name`: if it slips out, drop them and start `again`."""

        def lost(obs: Obs) -> None:
            if on_floor(obs):
                self.failed = True
                return
            self.attempts[name] = self.attempts.get(name, 0) + 1
            if self.attempts[name] > MAX_RETRIES:
                self.failed = True
                return
            script = self.scripts[arm]
            script.phases.drop(lambda next_name, _: next_name.startswith(f"{name}_"))
            script.interrupt([self.fixed(arm, -1.0, f"{name}_reopen", 6)] + again())

        for step in steps:
            step.abort = lambda o: not held(o, arm)
            step.on_abort = lost
        return steps

    def give_up(self) -> list[Step]:
        """Re-plan for a hammer dropped on the partner's side: not attempted."""
        self.failed = True
        return []

    # ------------------------------------------------------------------ pick, regrasp, recover
    def pick(
        self,
        arm: int,
        name: str,
        grasp: PoseFn,
        lift_to: float | None,
        lifted: Callable[[Obs], bool],
        on_held: Callable[[Obs], None] | None = None,
        speed: float = 1.0,
        min_z: float = 0.0,
    ) -> list[Step]:
        """Approach above, descend, close, lift; re-grasp on a miss (closed-loop on `grasp`).

        Without `lift_to` the object stays where it is grasped (taking the handed-over hammer).
        `on_held` runs once the grasp (and lift) is verified. The pre-grasp pose is at least at
        `min_z` (above bin walls), so the hand enters a bin from above.
        """
        own: list[Step] = []  # this attempt's steps, for `_regrasp` to drop

        def regrasp() -> None:
            self._regrasp(arm, name, grasp, lift_to, lifted, on_held, speed, min_z, own)

        attempt = self.attempts.get(name, 0)
        steps = self._pick_approach(arm, name, grasp, attempt, speed, min_z)
        steps.append(self._pick_descend(arm, name, grasp, attempt, regrasp))
        steps.append(self._pick_close(arm, name, lift_to, on_held, regrasp))
        if lift_to is not None:
            steps.append(self._pick_lift(arm, name, lift_to, lifted, on_held, speed, regrasp))
        own.extend(steps)
        return list(steps)

    def _pick_approach(
        self, arm: int, name: str, grasp: PoseFn, attempt: int, speed: float, min_z: float
    ) -> list[Step]:
        """`pick`'s way to the pre-grasp pose: a detour on a first attempt (per `via`), the
        approach, and the operator's hesitation."""
        steps: list[Step] = []
        prof = self.profiles[arm]
        tol = 0.012 * prof.precision
        h = self.approach_h[arm]
        if self.via[arm] and attempt == 0:
            side = np.array([self.rng.uniform(-0.1, 0.1), 0.0, self.rng.uniform(0.02, 0.06)])

            def via(o: Obs) -> Pose:  # a detour: come in from one side, a little higher
                p, m = _above(grasp, h, min_z)(o)
                return p + side, m

            steps.append(Step(f"{name}_via", via, -1, tol=0.04, speed=speed, max_steps=120, timeout_ok=True))
        steps.append(
            Step(
                f"{name}_approach",
                _above(grasp, h, min_z),
                -1,
                tol=tol,
                rot_tol=0.15 * prof.precision,
                speed=speed,
                max_steps=250,
            )
        )
        steps += self._hesitation(arm, name, _above(grasp, h, min_z), tol)
        return steps

    def _pick_descend(self, arm: int, name: str, grasp: PoseFn, attempt: int, regrasp: Callable[[], None]) -> Step:
        """`pick`'s descent onto the grasp (a first attempt may miss: stop short of it); far off
        when it ends, `regrasp`."""
        prof = self.profiles[arm]
        slow = 1.0 / max(0.3, prof.speed)  # step budgets grow for slower operators
        miss = attempt == 0 and self.rng.random() < prof.miss_grasp_prob
        dz = float(self.rng.uniform(0.03, 0.045)) if miss else 0.0
        descend = _above(grasp, dz)

        def check_aligned(obs: Obs) -> None:  # ran out of patience far off: back up, try again
            if np.linalg.norm(descend(obs)[0] - self.eef_pos(obs, arm)) > 0.02 * prof.precision:
                regrasp()

        return Step(
            f"{name}_descend",
            descend,
            -1,
            tol=0.006 * prof.precision,
            rot_tol=0.1 * prof.precision,
            speed=0.6,
            max_steps=int(50 * slow),
            timeout_ok=True,
            gain=1.0,
            on_done=check_aligned,
        )

    def _pick_close(
        self,
        arm: int,
        name: str,
        lift_to: float | None,
        on_held: Callable[[Obs], None] | None,
        regrasp: Callable[[], None],
    ) -> Step:
        """`pick`'s closing of the fingers: `regrasp` on a miss; `on_held` if nothing is lifted."""

        def check_closed(obs: Obs) -> None:
            if not held(obs, arm):
                regrasp()
            elif lift_to is None and on_held is not None:
                on_held(obs)

        return self.close(arm, f"{name}_close", check_closed)

    def _pick_lift(
        self,
        arm: int,
        name: str,
        lift_to: float,
        lifted: Callable[[Obs], bool],
        on_held: Callable[[Obs], None] | None,
        speed: float,
        regrasp: Callable[[], None],
    ) -> Step:
        """`pick`'s lift straight up to `lift_to`: `on_held` once `lifted`, else `regrasp`."""

        def check_lifted(obs: Obs) -> None:
            if not (held(obs, arm) and lifted(obs)):
                regrasp()
            elif on_held is not None:
                on_held(obs)

        anchor: dict[str, np.ndarray] = {}

        def enter(obs: Obs) -> None:
            anchor["p"] = self.eef_pos(obs, arm)
            anchor["m"] = self.eef_mat(obs, arm)

        return Step(
            f"{name}_lift",
            lambda o: (np.r_[anchor["p"][:2], lift_to], anchor["m"]),
            1.0,
            tol=0.02,
            speed=0.6 * speed,
            on_enter=enter,
            on_done=check_lifted,
            abort=lambda o: not held(o, arm),
        )

    def _hesitation(self, arm: int, name: str, approach: PoseFn, tol: float) -> list[Step]:
        """With the operator's hesitation probability: back off a few cm from `approach`, then come again."""
        if not self.rng.random() < self.profiles[arm].hesitation_prob:
            return []
        back = np.array([self.rng.uniform(-0.03, 0.03), self.rng.uniform(-0.03, 0.03), self.rng.uniform(0.04, 0.09)])
        return [
            Step(
                f"{name}_hesitate",
                lambda o: (approach(o)[0] + back, None),
                -1,
                tol=0.02,
                speed=0.5,
                max_steps=60,
                timeout_ok=True,
            ),
            Step(f"{name}_reapproach", approach, -1, tol=tol, rot_tol=0.15, speed=0.6),
        ]

    def _regrasp(
        self,
        arm: int,
        name: str,
        grasp: PoseFn,
        lift_to: float | None,
        lifted: Callable[[Obs], bool],
        on_held: Callable[[Obs], None] | None,
        speed: float,
        min_z: float,
        failed: list[Step],
    ) -> None:
        """Open, back off and pick again (the rest of the `failed` attempt is dropped)."""
        self.attempts[name] = self.attempts.get(name, 0) + 1
        if self.attempts[name] > MAX_RETRIES:
            self.failed = True
            return
        script = self.scripts[arm]
        script.phases.drop(lambda _, queued: any(queued is step for step in failed))
        retry = [self.fixed(arm, -1.0, f"{name}_reopen", 6)]
        script.interrupt(retry + self.pick(arm, name, grasp, lift_to, lifted, on_held, speed, min_z))

    def _recover(self, script: ArmScript, obs: Obs, step: Step) -> None:
        """Stall handler: go back to the arm's home pose, let it settle, then retry the step.

        Stalls come from joint limits (the elbow folds fully near the base, the arm stretches
        far from it, noisy wrist motion twists the arm's redundant joints) or from contact. The
        home point, where the arm starts, is well inside its range in every joint.
        """
        if script.stalls > MAX_STALLS:
            self.failed = True
            return
        arm = script.arm
        pos = self.eef_pos(obs, arm)
        up = np.r_[pos[:2], max(pos[2] + 0.04, CARRY_Z)]
        home = np.r_[self.scene.home[arm][:2], max(CARRY_Z, pos[2])]
        mat = closing_for(self.scene.neutral[arm], self.scene.neutral[arm])
        script.interrupt(
            [
                Step(
                    f"recover_up_{step.name}",
                    lambda o: (up, None),
                    step.gripper,
                    tol=0.03,
                    max_steps=20,
                    timeout_ok=True,
                ),
                Step(
                    f"recover_home_{step.name}",
                    lambda o: (home, mat),
                    step.gripper,
                    tol=0.04,
                    rot_tol=0.3,
                    max_steps=80,
                    timeout_ok=True,
                ),
                self.fixed(arm, step.gripper, f"recover_settle_{step.name}", 8),
            ],
            retry_current=True,
        )
