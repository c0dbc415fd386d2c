"""Geometry, per-episode strategy and servo helpers for the Tool Hang demonstrator.

Tool Hang has two sub-tasks: insert the L-shaped frame into the stand's tube, then thread the
wrench's large ring over the frame's hook end and leave it hanging. Both are steered through the
*held object*: a target pose for a point of the object becomes an end-effector target through
the measured grasp transform, so slip inside the gripper is corrected on the fly.

Frame convention (robosuite 1.5.2, measured): the frame lies on its side with local y down; it is
inserted with local axes equal to the world axes, so the bar points +x from its hook end (which is
toward the robot) and the gripper points +y while inserting (the elbow stays bent). The ring is
threaded at ~45 deg tilt over the hook post, with the handle sideways (+y): with the handle down
or over the bar the wrist or the elbow runs into its joint limits this close to the shoulder.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from robosuite.utils import transform_utils as T

from demolearn.demos.profiles import OperatorProfile

Z = np.array([0.0, 0.0, 1.0])
TUBE_ENTRY_Z = 0.968
"""Frame tip height just above the tube mouth (top at 0.961) before lowering."""
TIP_DOWN_Z = 0.824
"""Tip height of a bottomed frame (the assembly check needs < ~0.828)."""
PRE_DIST = 0.045
"""Length of the straight move down the tilted ring's axis to just above the hook post (m)."""
HUNG_YAW = -0.35
"""Ring yaw off the bar when hung (rad): turning it eases the elbow and wrist near their limits."""
HOME_POS = np.array([-0.05, -0.05, 1.15])
"""Carry pose between the tool pick and the hook: from here the wrist keeps a good branch."""
OPEN, CLOSE = -1.0, 1.0
ROT_GAIN = 1.5
"""Orientation servo stiffness relative to `arm_action`'s plain proportional rotation."""
STALL_STEPS = 30
"""Steps without 2 mm of progress that count as a stall (scaled by 1 / speed)."""
PHASE_LIMIT = 250
"""Steps (scaled by 1 / speed) after which any phase counts as stuck and is re-planned."""
MAX_REPLANS = 8
MAX_GRASPS = 4
HOOK_SEGMENTS = (("pre", "top", 20, 1.0), ("top", "corner", 12, 1.0), ("corner", "hung", 20, 2.0))
"""The ring's path on the hook: (from, to, steps, tolerance scale) between `ring_plan` waypoints."""
MISS_HEIGHT = 0.035
"""A missed grasp closes the fingers this far above the grip (a misjudged depth)."""


HOLDING = frozenset(
    {
        "frame_lift",
        "frame_turn",
        "frame_align",
        "frame_insert",
        "tool_lift",
        "tool_carry",
        "tool_stage",
        "tool_pre",
        "tool_hook",
    }
)
"""Phases in which the fingers hold the frame or the wrench."""
SELF_TIMED = frozenset({"frame_insert", "tool_hook", "done"})
"""Phases with their own stall handling (the generic `PHASE_LIMIT` re-plan skips them)."""


class Waypoint(NamedTuple):
    """Ring-centre pose relative to the hook: position in the bar's frame and wrench tilt."""

    along: float
    """Metres inward along the bar from the hang site (its free end)."""
    up: float
    """Metres above the bar axis."""
    side: float
    """Metres toward `Z x bar` (the handle side)."""
    theta: float
    """Ring-axis tilt from vertical toward the free end (pi/2: axis along the bar)."""
    psi: float
    """Handle direction in the ring plane (0: down and outward; pi/2: sideways)."""
    yaw: float = 0.0
    """Turn of the tilt direction about vertical, away from the bar (rad; < 0 eases the wrist)."""

    def lerp(self, other: Waypoint, s: float) -> Waypoint:
        return Waypoint(*(a + s * (b - a) for a, b in zip(self, other)))


@dataclass(frozen=True)
class Strategy:
    """Per-episode choices, drawn once from the operator's `strategy_spread`."""

    frame_shift: float
    """Grasp point along the frame's grip (m, along the frame's local z)."""
    tool_shift: float
    """Grasp point along the wrench's grip (m, along its handle)."""
    hover: float
    """Height of the pre-grasp hovers above the grasp points."""
    lift_z: float
    """Eef height the frame is lifted to before it is turned upright."""
    frame_yaw: float
    """Frame yaw at insertion (rad; the square bar fits the tube within ~+-20 deg)."""
    tilt: float
    """Ring tilt while threading over the hook post (rad)."""
    stage_side: float
    """Sideways offset of the staging point the ring comes in from."""
    hung_yaw: float
    """Ring yaw off the bar when hung, before release (the ring turns freely once on the bar)."""


def draw_strategy(profile: OperatorProfile, rng: np.random.Generator) -> Strategy:
    """A strategy around the nominal one, spread by `profile.strategy_spread` (0: nominal)."""
    spread = profile.strategy_spread

    def u(lo: float, hi: float) -> float:
        return float(rng.uniform(lo, hi)) * spread

    return Strategy(
        frame_shift=u(-0.012, 0.012),
        tool_shift=u(-0.015, 0.015),
        hover=0.08 + u(-0.02, 0.04),
        lift_z=1.18 + u(-0.02, 0.05),
        frame_yaw=u(-0.07, 0.07),
        tilt=np.pi / 4 + u(-0.06, 0.06),
        stage_side=0.08 + u(-0.02, 0.04),
        hung_yaw=HUNG_YAW + u(-0.1, 0.15),
    )


def ring_plan(s: Strategy) -> dict[str, Waypoint]:
    """The ring's waypoints: staging, threading start, over the post, hook corner, hung.

    The tilted ring comes down its own axis until the post's top is inside it, then drops
    straight down the post to the corner (a path with clearance all the way, unlike the straight
    axial one), then turns upright around the bar.
    """
    c, k = np.cos(s.tilt), np.sin(s.tilt)
    top = Waypoint(0.003, 0.018, 0.0, s.tilt, np.pi / 2)
    pre = top._replace(along=top.along - PRE_DIST * k, up=top.up + PRE_DIST * c)
    return {
        "stage": pre._replace(up=pre.up + 0.015, side=s.stage_side),
        "pre": pre,
        "top": top,
        "corner": top._replace(along=0.004, up=0.002),
        "hung": Waypoint(0.018, -0.004, 0.0, np.pi / 2, np.pi / 2, s.hung_yaw),
    }


# ---------------------------------------------------------------------- geometry
def rot(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix of `angle` radians about `axis` (any length)."""
    axis = np.asarray(axis, dtype=np.float64)
    return np.asarray(T.quat2mat(T.axisangle2quat(axis / np.linalg.norm(axis) * angle)))


def unit(v: np.ndarray) -> np.ndarray:
    return np.asarray(v, dtype=np.float64) / max(float(np.linalg.norm(v)), 1e-9)


def rot_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle (rad) of the rotation between two rotation matrices."""
    cos = (np.trace(np.asarray(a).T @ np.asarray(b)) - 1.0) / 2.0
    return float(np.arccos(np.clip(cos, -1.0, 1.0)))


def overshoot(target: np.ndarray, current: np.ndarray, gain: float) -> np.ndarray:
    """A rotation `gain` times as far from `current` as `target` is (a stiffer rotation servo)."""
    aa = np.asarray(T.quat2axisangle(T.mat2quat(target @ current.T)))
    angle = float(np.linalg.norm(aa))
    return target if angle < 1e-6 else rot(aa, min(gain * angle, np.pi - 1e-3)) @ current


def top_grasp_mat(closing_axis: np.ndarray) -> np.ndarray:
    """Eef orientation pointing straight down whose fingers close along `closing_axis` (eef y)."""
    y = unit(np.array([closing_axis[0], closing_axis[1], 0.0]))
    z = -Z
    return np.column_stack([np.cross(y, z), y, z])


def frame_mat(yaw: float) -> np.ndarray:
    """Upright frame orientation whose bar points along world x turned by `yaw`."""
    return rot(Z, yaw) if yaw else np.eye(3)


def tool_mat(wp: Waypoint, bar: np.ndarray) -> np.ndarray:
    """Wrench orientation of a waypoint for a bar pointing along `bar` (hang site -> corner)."""
    b = rot(Z, wp.yaw) @ unit(np.array([bar[0], bar[1], 0.0]))
    h = np.cross(Z, b)
    axis = np.cos(wp.theta) * Z - np.sin(wp.theta) * b
    u = np.sin(wp.theta) * Z + np.cos(wp.theta) * b
    handle = -np.cos(wp.psi) * u + np.sin(wp.psi) * h
    return np.column_stack([handle, np.cross(axis, handle), axis])


def ring_point(wp: Waypoint, hang: np.ndarray, bar: np.ndarray) -> np.ndarray:
    """World position of a waypoint's ring centre."""
    b = unit(np.array([bar[0], bar[1], 0.0]))
    return hang + wp.along * b + wp.up * Z + wp.side * np.cross(Z, b)


@dataclass
class HookWalk:
    """Progress along `HOOK_SEGMENTS`, forward or (after a stall) backing out to the start."""

    seg: int = 0
    """Index of the current segment (`len(HOOK_SEGMENTS)` once done)."""
    s: float = 0.0
    """Fraction of the current segment."""
    dir: int = 1
    """+1 forward, -1 backing out."""

    @property
    def last(self) -> bool:
        return self.seg == len(HOOK_SEGMENTS) - 1

    @property
    def done(self) -> bool:
        return self.seg >= len(HOOK_SEGMENTS)

    def segment(self, wp: dict[str, Waypoint]) -> tuple[Waypoint, Waypoint, int, float]:
        """The current segment's end waypoints, its step count and its tolerance scale."""
        start, end, steps, scale = HOOK_SEGMENTS[self.seg]
        return wp[start], wp[end], steps, scale

    def remaining(self) -> float:
        """Segments left to walk in the current direction."""
        return len(HOOK_SEGMENTS) - self.seg - self.s if self.dir > 0 else self.seg + self.s

    def advance(self, tracking: bool, steps: int, arrived: bool, back: bool) -> bool:
        """Move the target along while the ring tracks it; True when a segment was completed."""
        if tracking:
            self.s = float(np.clip(self.s + self.dir / steps, 0.0, 1.0))
        if self.dir > 0 and self.s >= 1.0 and arrived:
            self.seg, self.s = self.seg + 1, 0.0
            return True
        if self.dir < 0 and self.s <= 0.0 and back:
            self.dir, self.seg, self.s = (1, 0, 0.0) if self.seg == 0 else (-1, self.seg - 1, 1.0)
        return False


def opening(obs: dict[str, np.ndarray]) -> float:
    """Distance between the Panda's fingers (m)."""
    return float(obs["robot0_gripper_qpos"][0] - obs["robot0_gripper_qpos"][1])


def ring_on_bar(ring: np.ndarray, ring_axis: np.ndarray, hang: np.ndarray, bar: np.ndarray) -> bool:
    """The ring already encircles the bar inward of the hook post (it will hang if let go)."""
    rel = ring - hang
    along = float(rel @ bar)
    off_axis = float(np.linalg.norm(rel - along * bar))
    return along > 0.012 and off_axis < 0.008 and abs(float(ring_axis @ bar)) > 0.7


@dataclass
class Servo:
    """Integral and damping terms for a point driven through OSC's delta commands.

    The integral removes OSC's steady-state error near a goal. It integrates a smoothed error and
    only while the point is nearly still, so an operator's noisy hand does not wind it up; the
    velocity damping keeps the loop from ringing around the goal.
    """

    ki: float = 0.06
    """Fraction of the (smoothed) remaining error added to the offset each still step."""
    kd: float = 1.5
    """Velocity feedback near the goal (steps of the point's velocity subtracted)."""
    limit: float = 0.015
    """Largest integral offset (m)."""
    radius: float = 0.03
    """The integral only acts within this distance of the goal (m)."""
    smooth: float = 0.3
    """Weight of the newest sample in the smoothed error and speed."""
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    err: np.ndarray = field(default_factory=lambda: np.full(3, np.inf))
    """Smoothed error (goal - point) of the latest call; an operator judges alignment by it."""
    prev: np.ndarray | None = None
    speed: float = 0.0

    def reset(self) -> None:
        self.offset, self.err, self.prev, self.speed = np.zeros(3), np.full(3, np.inf), None, 0.0

    def __call__(self, desired: np.ndarray, current: np.ndarray, damp: bool = True) -> np.ndarray:
        """The offset to add to a command for `desired`, given where the controlled point is.

        Leave `damp` off while tracking a moving goal (damping would only add lag).
        """
        current = np.asarray(current, dtype=np.float64)
        vel = current - self.prev if self.prev is not None else np.zeros(3)
        self.prev = current
        err = np.asarray(desired, dtype=np.float64) - current
        a = self.smooth
        self.err = (1 - a) * self.err + a * err if np.isfinite(self.err).all() else err
        self.speed = (1 - a) * self.speed + a * float(np.linalg.norm(vel))
        if float(np.linalg.norm(self.err)) < self.radius and self.speed < 0.003:
            self.offset = self.offset + self.ki * self.err
            norm = float(np.linalg.norm(self.offset))
            if norm > self.limit:
                self.offset *= self.limit / norm
        return self.offset - (self.kd * vel if damp and float(np.linalg.norm(err)) < 0.05 else 0.0)
