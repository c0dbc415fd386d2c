"""Base class and registry of the privileged-state scripted demonstrators.

A demonstrator reads privileged simulator state (object and site poses from `env.sim`, the
observation dict) and returns one action per control step: for each arm 3 translation + 3
axis-angle rotation deltas in the arm's base frame, scaled to [-1, 1] (0.05 m and 0.5 rad per
unit), then the gripper command (-1 open, +1 close). The operator profile shapes the plan;
`demos.profiles.OperatorFilter` adds the action-level effects afterwards, so a demonstrator
never adds noise, lag or pauses itself.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any, ClassVar, TypeVar

import numpy as np
from robosuite.utils import transform_utils as T

from demolearn.demos.profiles import OperatorProfile
from demolearn.envs.robosuite_env import Obs, RobosuiteEnv
from demolearn.errors import DemolearnError

MAX_POS_STEP = 0.05
"""Metres per action unit of the OSC_POSE delta controller."""
MAX_ROT_STEP = 0.5
"""Radians per action unit of the OSC_POSE delta controller."""


def wrap(angle: float, period: float = 2 * math.pi) -> float:
    """Wrap an angle into [-period/2, period/2)."""
    return float((angle + period / 2) % period - period / 2)


class ScriptedDemonstrator(ABC):
    """One task's demonstrator. Subclasses set `task` and implement `act`."""

    task: ClassVar[str]
    variants: ClassVar[tuple[str, ...]] = ("success",)
    """Behaviours the demonstrator can be asked for (Can adds `toss` for Can-Paired)."""

    def __init__(
        self, env: RobosuiteEnv, profile: OperatorProfile, rng: np.random.Generator, variant: str = "success"
    ) -> None:
        if variant not in self.variants:
            raise DemolearnError(
                f"demonstrator for '{self.task}' has no variant '{variant}'", f"use one of {self.variants}"
            )
        self.env = env
        self.profile = profile
        self.rng = rng
        self.variant = variant

    @abstractmethod
    def act(self, obs: Obs) -> np.ndarray:
        """The next action for the current simulator state."""

    def gave_up(self) -> bool:
        """True once the demonstrator knows the episode cannot succeed (stalled, object lost)."""
        return False

    def finished(self) -> bool:
        """True when a non-success variant has done what it was asked (e.g. the can is tossed)."""
        return False

    def achieved(self, task_solved: bool) -> bool:
        """Whether the episode shows the requested variant; for `success` that is task success."""
        return task_solved if self.variant == "success" else self.finished()

    # --------------------------------------------------------------- helpers for subclasses
    @property
    def task_env(self) -> Any:
        """The robosuite task environment, for a task's own privileged attributes and checks."""
        return self.env.env

    @property
    def num_arms(self) -> int:
        return len(self.env.env.robots)

    def eef_pos(self, obs: Obs, arm: int = 0) -> np.ndarray:
        return np.asarray(obs[f"robot{arm}_eef_pos"], dtype=np.float64)

    def eef_mat(self, obs: Obs, arm: int = 0) -> np.ndarray:
        return T.quat2mat(np.asarray(obs[f"robot{arm}_eef_quat"], dtype=np.float64))

    def base_pos(self, arm: int = 0) -> np.ndarray:
        """World position of an arm's base."""
        return self.body_pos(self.env.env.robots[arm].robot_model.root_body)

    def base_mat(self, arm: int = 0) -> np.ndarray:
        """World rotation of an arm's base (OSC deltas are expressed in this frame)."""
        robot = self.env.env.robots[arm]
        body_id = self.env.sim.model.body_name2id(robot.robot_model.root_body)
        return np.array(self.env.sim.data.body_xmat[body_id]).reshape(3, 3)

    def site_pos(self, name: str) -> np.ndarray:
        return np.array(self.env.sim.data.site_xpos[self.env.sim.model.site_name2id(name)])

    def site_mat(self, name: str) -> np.ndarray:
        return np.array(self.env.sim.data.site_xmat[self.env.sim.model.site_name2id(name)]).reshape(3, 3)

    def geom_pos(self, name: str) -> np.ndarray:
        return np.array(self.env.sim.data.geom_xpos[self.env.sim.model.geom_name2id(name)])

    def geom_size(self, name: str) -> np.ndarray:
        return np.array(self.env.sim.model.geom_size[self.env.sim.model.geom_name2id(name)])

    def body_pos(self, name: str) -> np.ndarray:
        return np.array(self.env.sim.data.body_xpos[self.env.sim.model.body_name2id(name)])

    def body_mat(self, name: str) -> np.ndarray:
        return np.array(self.env.sim.data.body_xmat[self.env.sim.model.body_name2id(name)]).reshape(3, 3)

    def gripper_touches(self, arm: int = 0) -> bool:
        """Whether an arm's gripper touches anything (privileged contact state)."""
        return bool(self.env.env.check_contact(self.env.env.robots[arm].gripper["right"]))

    def joint_limits(self, arm: int = 0) -> np.ndarray:
        """(7, 2) lower and upper limits of an arm's joints (rad)."""
        robot = self.env.env.robots[arm]
        ids = [self.env.sim.model.joint_name2id(j) for j in robot.robot_joints]
        return np.array(self.env.sim.model.jnt_range[ids])

    def arm_action(
        self,
        obs: Obs,
        target_pos: np.ndarray,
        target_mat: np.ndarray | None,
        gripper: float,
        arm: int = 0,
        speed: float = 1.0,
    ) -> np.ndarray:
        """7-dim action driving one arm's eef toward a world pose (proportional, capped).

        `speed` scales the largest translation step (times the profile's speed); rotation is the
        axis-angle of R_target R_current^T, capped at one action unit.
        """
        base = self.base_mat(arm)
        delta = np.asarray(target_pos, dtype=np.float64) - self.eef_pos(obs, arm)
        step = MAX_POS_STEP * max(0.05, speed * self.profile.speed)
        dist = float(np.linalg.norm(delta))
        if dist > step:
            delta = delta * (step / dist)
        pos = base.T @ delta / MAX_POS_STEP
        rot = np.zeros(3)
        if target_mat is not None:
            err = T.quat2axisangle(T.mat2quat(np.asarray(target_mat) @ self.eef_mat(obs, arm).T))
            rot = base.T @ err / MAX_ROT_STEP
            norm = float(np.linalg.norm(rot))
            if norm > 1.0:
                rot = rot / norm
        return np.concatenate([np.clip(pos, -1, 1), np.clip(rot, -1, 1), [gripper]])


D = TypeVar("D", bound=type[ScriptedDemonstrator])
DEMONSTRATORS: dict[str, type[ScriptedDemonstrator]] = {}


def register_demonstrator(cls: D) -> D:
    """Class decorator: make a demonstrator available under its task name."""
    DEMONSTRATORS[cls.task] = cls
    return cls


def gripper_dims(num_arms: int) -> tuple[int, ...]:
    """Indices of the gripper entries in a (num_arms * 7)-dim action."""
    return tuple(7 * arm + 6 for arm in range(num_arms))


def get_demonstrator(task: str) -> type[ScriptedDemonstrator]:
    """The registered demonstrator of a task (its module, `scripted/<task>.py`, is imported on demand)."""
    import importlib

    if task not in DEMONSTRATORS:
        try:
            importlib.import_module(f"demolearn.demos.scripted.{task}")
        except ModuleNotFoundError as exc:
            if exc.name != f"demolearn.demos.scripted.{task}":
                raise
    if task not in DEMONSTRATORS:
        raise DemolearnError(
            f"no scripted demonstrator for task '{task}'", "use one of lift, can, square, transport, tool_hang"
        )
    return DEMONSTRATORS[task]
