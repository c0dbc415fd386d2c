"""The arm's controller as `multiply` needs it: what pose an action commands, and which action
commands a pose (robosuite 1.5's OSC_POSE with delta input, in its `input_ref_frame`).

robosuite's `OperationalSpaceController.set_goal` clips the arm action `a` to
[input_min, input_max], scales it, `d = (a - in_mid) · s + out_mid` with
`s = |out_max - out_min| / |in_max - in_min|`, and (goal update mode "achieved") sets the goal,
in the controller frame `F` (the arm's `<prefix><arm>_center` site for `base`, the world for
`world`), to

    p_goal = F^-1 p_ref + d[:3]          R_goal = exp(d[3:]) · F^-1 R_ref

where `(p_ref, R_ref)` is the pose of its reference site as it last measured it. `target` is that
map (returned in the world frame) and `action` its inverse (`d` from the two poses, then
`a = (d - out_mid) / s + in_mid`), exact up to rounding for unclipped actions.

The reference the controller measures from is the site's pose in the current state, except at
the first step after an env reset or `reset_to` with a model xml: robosuite's controller then
uses the pose it measured when it was built (`new_update` off), which `reference` reads from it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from demolearn.demos.multiply.poses import make_pose, pose_inv, rotation, rotvec
from demolearn.errors import DemolearnError


class Kinematics:
    """Poses of sites and bodies for the env's current joint positions, computed in a scratch
    `MjData` (forward kinematics only), so that reading them never touches the live simulation."""

    def __init__(self) -> None:
        self._model: Any = None
        self._data: Any = None

    def update(self, sim: Any) -> None:
        import mujoco

        model = sim.model._model
        if model is not self._model:
            self._model, self._data = model, mujoco.MjData(model)
        live = sim.data._data
        self._data.qpos[:] = live.qpos
        self._data.mocap_pos[:] = live.mocap_pos
        self._data.mocap_quat[:] = live.mocap_quat
        mujoco.mj_kinematics(self._model, self._data)

    def site(self, name: str) -> np.ndarray:
        i = self._model.site(name).id
        return make_pose(self._data.site_xpos[i], self._data.site_xmat[i].reshape(3, 3))

    def body(self, name: str) -> np.ndarray:
        i = self._model.body(name).id
        return make_pose(self._data.xpos[i], self._data.xmat[i].reshape(3, 3))


def _controller_problem(c: Any) -> str | None:
    """Why `multiply` cannot invert this arm controller (None: it can)."""
    if type(c).__name__ != "OperationalSpaceController" or not c.use_ori:
        return f"the arm controller is {type(c).__name__} ({getattr(c, 'name_suffix', '?')}), not OSC_POSE"
    if c.input_type != "delta":
        return f"the arm controller takes {c.input_type} input, not delta"
    if c.impedance_mode != "fixed":
        return f"the arm controller's impedance mode is {c.impedance_mode}, not fixed"
    if c.interpolator_pos is not None or c.interpolator_ori is not None:
        return "the arm controller interpolates its goals"
    if getattr(c, "_goal_update_mode", "achieved") != "achieved":
        return "the arm controller updates its goal from the last goal, not the achieved pose"
    return None


@dataclass(frozen=True)
class ArmController:
    """One arm's OSC_POSE delta controller: its action slots, frames and scaling."""

    arm: slice
    """The arm's 6 entries of the env action."""
    gripper: slice
    """The gripper's entries of the env action."""
    ref_site: str
    """The site the controller drives (the end effector)."""
    frame_site: str | None
    """The site of the controller frame (`input_ref_frame` base); None: the world frame."""
    in_min: np.ndarray
    in_max: np.ndarray
    in_mid: np.ndarray
    out_mid: np.ndarray
    scale: np.ndarray

    @classmethod
    def of(cls, env: Any, *, path: object = None) -> ArmController:
        """The first robot's arm controller of a `RobosuiteEnv`, or one line saying why not."""
        robot = env.env.robots[0]
        if len(env.env.robots) != 1 or len(robot.arms) != 1:
            raise DemolearnError(
                "multiply drives one arm; this env has more",
                "use a one-arm task",
                path=path,
                key="data/env_args/env_kwargs/robots",
            )
        arm = robot.arms[0]
        c = robot.part_controllers[arm]
        why = _controller_problem(c)
        if why is not None:
            raise DemolearnError(
                why,
                "multiply sources recorded with robosuite's OSC_POSE delta controller (the BASIC composite)",
                path=path,
                key="data/env_args/env_kwargs/controller_configs",
            )
        split = robot.composite_controller._action_split_indexes
        grip = split.get(f"{arm}_gripper", (0, 0))
        in_min, in_max = np.asarray(c.input_min, float), np.asarray(c.input_max, float)
        out_min, out_max = np.asarray(c.output_min, float), np.asarray(c.output_max, float)
        return cls(
            arm=slice(*split[arm]),
            gripper=slice(*grip),
            ref_site=str(c.ref_name),
            frame_site=f"{c.naming_prefix}{c.part_name}_center" if c.input_ref_frame == "base" else None,
            in_min=in_min,
            in_max=in_max,
            in_mid=(in_max + in_min) / 2.0,
            out_mid=(out_max + out_min) / 2.0,
            scale=np.abs(out_max - out_min) / np.abs(in_max - in_min),
        )

    def frame(self, kin: Kinematics) -> np.ndarray:
        """The controller frame in the world (4, 4)."""
        return kin.site(self.frame_site) if self.frame_site is not None else np.eye(4)

    def reference(self, env: Any, kin: Kinematics, fresh: bool | None = None) -> np.ndarray:
        """The end-effector pose (world) the controller's next `set_goal` measures from.

        `fresh=None` asks the controller (stale right after a reset or an xml restore); True:
        the current state's (after a step, or a plain state restore that is to be stepped as
        recorded)."""
        c = env.env.robots[0].part_controllers[env.env.robots[0].arms[0]]
        if fresh is None:
            fresh = bool(c.new_update)
        if fresh:
            return kin.site(self.ref_site)
        return make_pose(np.asarray(c.ref_pos, float), np.asarray(c.ref_ori_mat, float))

    def target(self, action: np.ndarray, ref: np.ndarray, frame: np.ndarray) -> np.ndarray:
        """The world pose that `action` (the env action) commands from reference `ref`."""
        a = np.clip(np.asarray(action, float)[self.arm], self.in_min, self.in_max)
        d = (a - self.in_mid) * self.scale + self.out_mid
        local = pose_inv(frame) @ ref
        goal = make_pose(local[:3, 3] + d[:3], rotation(d[3:]) @ local[:3, :3])
        return frame @ goal

    def action(self, target: np.ndarray, ref: np.ndarray, frame: np.ndarray) -> np.ndarray:
        """The (unclipped) 6-dim arm action that commands world pose `target` from `ref`."""
        inv = pose_inv(frame)
        goal, local = inv @ target, inv @ ref
        d = np.concatenate([goal[:3, 3] - local[:3, 3], rotvec(goal[:3, :3] @ local[:3, :3].T)])
        return (d - self.out_mid) / self.scale + self.in_mid
