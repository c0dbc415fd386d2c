"""Scene constants and pure geometry of the scripted Transport demonstrator.

Everything here is a function of the observation (object and eef poses) and of explicit
parameters, never of the demonstrator: where the hammer's handle and head are, where each arm
takes the handle, the grasp poses of the lid, the trash cube and the handle, the hand
orientation that holds the hammer level, and the gripper opening. Frames follow
`transport_plan`: the fingers close along the eef y axis and point along its z axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from robosuite.utils import transform_utils as T

from demolearn.demos.scripted.transport_plan import (
    DOWN,
    Pose,
    down_mat,
    horizontal,
    nearest_sign,
    oriented,
)
from demolearn.envs.robosuite_env import Obs

TABLE_Z = 0.80
"""Height of both table tops."""
BIN_BASE_Z = 0.811
"""Height of the inner floor of the bins."""
DROP_Z = BIN_BASE_Z + 0.09
"""Handle height at which the hammer is let go into the target bin (walls end at 0.95)."""
CARRY_Z = 1.03
"""Eef height for moving held objects over the bin walls (top at 0.95)."""
GRASP_PITCH = 0.35
"""Tilt (rad) of the giver's hand toward its own base when it takes the hammer from the bin: the
bin is close to that arm's base, and a vertical hand would fold the elbow onto its limit."""
MAX_HAND_TILT = 0.45
"""Largest tilt (rad) of the giver's fingers from vertical while it presents the hammer."""
RECEIVE_PITCH = 0.5
"""Tilt (rad) of the receiving hand toward the giver: the hand-over point is near the limit of
both arms' reach, and fingers pointing forward reach ~7 cm further than fingers pointing down."""


@dataclass(frozen=True)
class Scene:
    """Fixed facts of the scene, measured once from the simulator."""

    head_half: float
    """Half length of the hammer's head along the handle axis (m)."""
    neutral: tuple[np.ndarray, np.ndarray]
    """Closing axis of each hand at its neutral wrist angle (joint 7 mid-range)."""
    home: tuple[np.ndarray, np.ndarray]
    """A well-conditioned eef point per arm: 0.45 m in front of its base, at z 1.0."""


# ----------------------------------------------------------------------------------- gripper
def gripper_gap(obs: Obs, arm: int) -> float:
    """Opening between the two fingers of `arm`."""
    q = np.asarray(obs[f"robot{arm}_gripper_qpos"])
    return float(q[0] - q[1])


def held(obs: Obs, arm: int) -> bool:
    """The closed fingers of `arm` are stopped apart by an object."""
    return gripper_gap(obs, arm) > 0.01


def on_floor(obs: Obs) -> bool:
    """The hammer or the trash cube fell off the tables (unrecoverable)."""
    return any(float(obs[k][2]) < TABLE_Z - 0.1 for k in ("payload_pos", "trash_pos"))


def closing_for(neutral: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Down-pointing orientation closing along `axis`, on the wrist branch nearest `neutral`."""
    return down_mat(nearest_sign(horizontal(axis), neutral))


# ----------------------------------------------------------------------------------- hammer
def hammer_axis(obs: Obs) -> np.ndarray:
    """Unit handle axis, pointing from the handle toward the head."""
    return T.quat2mat(np.asarray(obs["payload_quat"]))[:, 2]


def hammer_center(obs: Obs, head_half: float) -> np.ndarray:
    """Middle of the hammer's full length (handle plus head)."""
    return np.asarray(obs["payload_pos"]) + head_half * hammer_axis(obs)


def handle_point(obs: Obs, s: float) -> np.ndarray:
    """The point at handle coordinate `s` (from the handle centre, toward the head)."""
    return np.asarray(obs["payload_pos"]) + s * hammer_axis(obs)


def grasp_offset(obs: Obs, arm: int, jitter: float) -> float:
    """Signed handle coordinate (head side positive) where `arm` takes the hammer.

    Each arm holds the half of the handle on its own side. The hammer's centre of mass is
    ~4.5 cm from the handle centre toward the head and the fingers resist little torque
    about their closing axis, so both grips stay near the middle: the giver (arm 0) 3 cm
    off centre (further would fold its elbow onto the joint limit: the start bin is close
    to its base), the receiver ~9.5 cm from the giver, 6-6.5 cm off centre. `jitter` moves
    the grip away from the centre (toward it when negative).
    """
    head_at_arm0 = float(hammer_axis(obs)[1]) < 0.0
    if arm == 0:
        s = 0.03 if head_at_arm0 else -0.03
    else:
        s = -0.06 if head_at_arm0 else 0.065
    return s + jitter * (1.0 if s > 0 else -1.0)


def handle_grasp(obs: Obs, s: float, neutral: np.ndarray, pitch: float) -> Pose:
    """Grasp pose at handle coordinate `s`, closing across the handle (branch nearest `neutral`).

    The fingers tilt by `pitch` from vertical toward arm 0's end of the handle: toward its own
    base for the giver, toward the giver for the receiver.
    """
    u = hammer_axis(obs)
    closing = nearest_sign(horizontal(np.cross(u, [0, 0, 1.0])), neutral)
    toward_arm0 = horizontal(nearest_sign(u, np.array([0.0, -1.0, 0.0])))
    approach = np.sin(pitch) * toward_arm0 + np.cos(pitch) * DOWN
    grip = handle_point(obs, s) + [0.0, 0.0, 0.002]
    return grip, oriented(closing, approach)


def level_hold(obs: Obs, hand: np.ndarray, eef: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Hand orientation that puts the held handle horizontal, grip-to-centre along `direction`.

    `hand` and `eef` are the holding hand's orientation and position. Built from the current
    hand-to-hammer relation, so it also undoes a handle that has pitched in the fingers (the
    closing axis stays horizontal).
    """
    c_hand = np.array([0.0, 1.0, 0.0])
    v = hand.T @ (np.asarray(obs["payload_pos"]) - eef)
    if abs(float(np.dot(v, hammer_axis(obs) @ hand))) < 0.01:  # gripping near the centre
        v = hand.T @ hammer_axis(obs)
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
        toward_down = np.sign(float(np.dot(np.cross(d, DOWN), closing))) or 1.0
        angle = toward_down * (tilt - MAX_HAND_TILT)
        target = T.quat2mat(T.axisangle2quat(closing * angle)) @ target
    return target


def receive_mat(neutral: np.ndarray) -> np.ndarray:
    """The receiver's hand waiting for the hammer: closing along `neutral`, tilted toward -y."""
    return oriented(neutral, np.array([0.0, -np.sin(RECEIVE_PITCH), -np.cos(RECEIVE_PITCH)]))


def over_bin(obs: Obs, eef: np.ndarray, bin_xy: np.ndarray, head_half: float, z: float | None) -> np.ndarray:
    """Eef position that puts the held hammer's centre over `bin_xy`.

    The eef is at height `z`, or with `z` None where the handle is at `DROP_Z`.
    """
    xy = bin_xy + (eef - hammer_center(obs, head_half))[:2]
    zz = z if z is not None else eef[2] - (float(obs["payload_pos"][2]) - DROP_Z)
    return np.r_[xy, zz]


# ----------------------------------------------------------------------------------- lid, trash
def lid_grasp(obs: Obs, offset: float, neutral: np.ndarray) -> Pose:
    """Grasp pose on the lid's handle, `offset` along it from its middle."""
    m = T.quat2mat(np.asarray(obs["lid_handle_quat"]))
    return np.asarray(obs["lid_handle_pos"]) + offset * m[:, 1], closing_for(neutral, m[:, 0])


def trash_grasp(obs: Obs, neutral: np.ndarray, alt_face: bool) -> Pose:
    """Grasp pose on the trash cube, across the faces closest to `neutral` (or the other pair)."""
    m = T.quat2mat(np.asarray(obs["trash_quat"]))
    faces = sorted((m[:, 0], m[:, 1]), key=lambda ax: -abs(float(np.dot(ax, neutral))))
    axis = faces[1] if alt_face else faces[0]
    return np.asarray(obs["trash_pos"]) + [0, 0, 0.008], closing_for(neutral, axis)
