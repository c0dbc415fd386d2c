"""Geometry and servo helpers for the Tool Hang demonstrator.

Tool Hang has two sub-tasks: insert the L-shaped frame into the stand's tube, then thread the
wrench's large ring over the frame's hook end and leave it hanging. Both are steered through the
*held object*: a target pose for a point of the object is turned into an end-effector target with
the measured grasp transform, so that slip inside the gripper is corrected on the fly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from robosuite.utils import transform_utils as T

Z = np.array([0.0, 0.0, 1.0])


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


def eef_target_for(eef_pos: np.ndarray, eef_mat: np.ndarray, point: np.ndarray, obj_mat: np.ndarray,
                   target_point: np.ndarray, target_obj_mat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """End-effector pose that puts a held object's `point` at `target_point` with `target_obj_mat`.

    Uses the current grasp transform (eef -> object), so slip in the gripper is compensated.
    """
    rel_mat = eef_mat.T @ obj_mat
    rel_point = eef_mat.T @ (point - eef_pos)
    mat = target_obj_mat @ rel_mat.T
    return target_point - mat @ rel_point, mat


def top_grasp_mat(closing_axis: np.ndarray) -> np.ndarray:
    """Eef orientation pointing straight down whose fingers close along `closing_axis` (eef y)."""
    y = unit(np.array([closing_axis[0], closing_axis[1], 0.0]))
    z = -Z
    return np.column_stack([np.cross(y, z), y, z])


def closest_yaw_branch(mat: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """`mat` or `mat` turned by pi about its own z (the symmetric grasp), whichever is nearer."""
    flipped = mat @ rot(Z, np.pi)
    return mat if rot_angle(mat, reference) <= rot_angle(flipped, reference) else flipped


def tool_mat(theta: float, psi: float, bar: np.ndarray) -> np.ndarray:
    """Wrench orientation for threading its ring onto a bar pointing along `bar` (hang -> corner).

    The ring axis (wrench z) is tilted by `theta` from vertical toward the bar's free end
    (theta = pi/2: axis along the bar). The handle (wrench x, from the ring to the grip) lies in
    the ring plane at angle `psi` from "down and outward" toward the side `Z x bar`
    (theta = pi/2, psi = 0: hanging straight down).
    """
    b = unit(np.array([bar[0], bar[1], 0.0]))
    h = np.cross(Z, b)
    axis = np.cos(theta) * Z - np.sin(theta) * b
    u = np.sin(theta) * Z + np.cos(theta) * b
    handle = -np.cos(psi) * u + np.sin(psi) * h
    return np.column_stack([handle, np.cross(axis, handle), axis])


def ring_waypoint(hang: np.ndarray, bar: np.ndarray, along: float, up: float, side: float = 0.0) -> np.ndarray:
    """World point `along` m inward from the hang site along the bar, `up` m above its axis."""
    b = unit(np.array([bar[0], bar[1], 0.0]))
    return hang + along * b + up * Z + side * np.cross(Z, b)


@dataclass
class Servo:
    """Proportional eef targets plus a bounded integral term against OSC's steady-state error."""

    gain: float = 0.15
    """Integral gain per step (fraction of the remaining error added to the offset)."""
    limit: float = 0.02
    """Largest integral offset (m)."""
    radius: float = 0.03
    """The integral only acts within this distance of the target (m)."""
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def reset(self) -> None:
        self.offset = np.zeros(3)

    def target(self, desired: np.ndarray, current: np.ndarray) -> np.ndarray:
        """The commanded point for a desired point, given where the controlled point is now."""
        err = np.asarray(desired) - np.asarray(current)
        if np.linalg.norm(err) < self.radius:
            self.offset = self.offset + self.gain * err
            norm = float(np.linalg.norm(self.offset))
            if norm > self.limit:
                self.offset *= self.limit / norm
        return np.asarray(desired) + self.offset
