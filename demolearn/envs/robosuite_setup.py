"""Building a robosuite env as demolearn and robomimic's files describe it: `env_args`, the
controller-config upgrade of robosuite < 1.5 files, the checks of file-given `env_args`, model
xml relocation, the names of a compiled model's arrays, and the two costs
robosuite's construction pays that demolearn skips or orders (`_no_robot_only_compile`,
`preload_torch_before_gl`)."""

from __future__ import annotations

import functools
import os
import re
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

from demolearn.envs.object_layout import layout_of
from demolearn.envs.tasks import TaskSpec, get_task
from demolearn.errors import DemolearnError

ROBOSUITE_ENV_TYPE = 1
"""robomimic's `EnvType.ROBOSUITE_TYPE`, stored under `type` in `env_args`."""


@contextmanager
def _no_robot_only_compile() -> Iterator[None]:
    """Skip robosuite's compile of each robot's model on its own, for the duration.

    On every model load (construction and each hard `reset()`), robosuite 1.5 compiles every
    robot's MJCF alone (`RobotModel.set_mujoco_model` -> `get_model`) into
    `robot_model.mujoco_model`, which no robosuite 1.5.2 code reads; on Lift it is 0.09 s of a
    0.23 s hard reset. The scene compile, the one the sim runs, is untouched, so the episodes are
    the same. Outside this block robosuite behaves as shipped.
    """
    from robosuite.models.robots.robot_model import RobotModel

    shipped = RobotModel.set_mujoco_model

    def set_given_model_only(self: Any, mujoco_model: Any = None) -> None:
        self.mujoco_model = mujoco_model

    RobotModel.set_mujoco_model = set_given_model_only  # type: ignore[method-assign]
    try:
        yield
    finally:
        RobotModel.set_mujoco_model = shipped  # type: ignore[method-assign]


_ASSETS = re.compile(r'file="([^"]*?)robosuite/models/assets/([^"]*)"')


def relocate_model_xml(xml: str) -> str:
    """Point mesh / texture paths of a model xml recorded elsewhere at this robosuite's assets.

    Recorded xmls carry absolute paths of the recording machine's robosuite install (what
    robomimic's `postprocess_model_xml` rewrites); files moved between machines need this.
    """
    import robosuite

    root = os.path.join(os.path.dirname(robosuite.__file__), "models", "assets")
    return _ASSETS.sub(lambda m: f'file="{root}/{m.group(2)}"', xml)


def preload_torch_before_gl() -> None:
    """Import torch's compiler stack before this process creates an offscreen GL context.

    With Mesa's software EGL, importing `torch._dynamo` (which the first torch optimizer does)
    after a GL context exists crashes the process: both bring an LLVM. Loading it first is
    harmless; without torch there is nothing to do.
    """
    try:
        import torch._dynamo  # noqa: F401
    except ImportError:
        pass


def make_env_args(
    task: TaskSpec | str,
    *,
    cameras: tuple[str, ...] | None = None,
    image_size: int | None = None,
    reflections: bool = False,
) -> dict[str, Any]:
    """robomimic-style `env_args` for a task; `cameras` empty or None means low-dim only.

    `reflections=False` (demolearn's default) renders the table without mirror reflections:
    offscreen frames cost 2.4x less on a CPU renderer (measured: Lift, two 84x84 cameras, 6.8 ->
    16.4 steps/s). The choice is stored in `env_args["render"]`, so evaluation renders as the
    data was rendered; files without the key (robomimic's) render with robosuite's defaults.
    """
    spec = get_task(task) if isinstance(task, str) else task
    from robosuite.controllers import load_composite_controller_config

    controller = load_composite_controller_config(controller="BASIC", robot="Panda")
    size = image_size or spec.image_size
    cams = list(cameras or ())
    env_kwargs: dict[str, Any] = {
        "robots": ["Panda"] * spec.num_arms,
        "controller_configs": controller,
        "has_renderer": False,
        "has_offscreen_renderer": bool(cams),
        "ignore_done": True,
        "use_object_obs": True,
        "use_camera_obs": bool(cams),
        "control_freq": 20,
        "reward_shaping": False,
        "camera_names": cams or ["agentview"],
        "camera_heights": size,
        "camera_widths": size,
        "camera_depths": False,
        **spec.env_kwargs,
    }
    import robosuite

    return {
        "env_name": spec.env_name,
        "type": ROBOSUITE_ENV_TYPE,
        "env_version": robosuite.__version__,
        "env_kwargs": env_kwargs,
        "render": {"reflections": reflections},
        "object_layout": layout_of({"env_version": robosuite.__version__}).value,  # robosuite's own object-state
    }


def _upgrade_controller_config(env_kwargs: dict[str, Any]) -> None:
    """Files written with robosuite < 1.5 store a part controller (`type: OSC_POSE`); wrap it."""
    cfg = env_kwargs.get("controller_configs")
    if isinstance(cfg, dict) and cfg.get("type") not in (None, "BASIC", "WHOLE_BODY_IK", "HYBRID_MOBILE_BASE"):
        from robosuite.controllers.composite.composite_controller_factory import (
            refactor_composite_controller_config,
        )

        robots = env_kwargs.get("robots", ["Panda"])
        robot = robots[0] if isinstance(robots, list) else robots
        env_kwargs["controller_configs"] = refactor_composite_controller_config(cfg, robot, ["right"])


@functools.cache
def _model_arrays() -> tuple[str, ...]:
    """The names of an `MjModel`'s array fields."""
    import mujoco

    model = mujoco.MjModel.from_xml_string("<mujoco/>")
    return tuple(n for n in dir(model) if not n.startswith("_") and isinstance(getattr(model, n), np.ndarray))


MAX_CAMERA_SIDE = 2048
"""Largest camera side accepted from env metadata (robosuite allocates frames of that size)."""


def _check_env_args(env_args: dict[str, Any], source: str) -> None:
    if "env_name" not in env_args:
        raise DemolearnError("env metadata has no 'env_name'", "regenerate the dataset", path=source, key="env_args")
    env_type = env_args.get("type", env_args.get("env_type", ROBOSUITE_ENV_TYPE))
    if env_type != ROBOSUITE_ENV_TYPE:
        raise DemolearnError(
            f"env type {env_type} is not a robosuite env", "train with rollouts off", path=source, key="env_args"
        )
    kwargs = env_args.get("env_kwargs", {})
    if not isinstance(kwargs, dict):
        raise DemolearnError(
            f"env_kwargs is {type(kwargs).__name__}, not an object",
            "regenerate the dataset",
            path=source,
            key="env_args/env_kwargs",
        )
    for name in ("camera_heights", "camera_widths"):
        sides = kwargs.get(name, 256)
        for side in sides if isinstance(sides, list | tuple) else [sides]:
            if isinstance(side, bool) or not isinstance(side, int) or not 1 <= side <= MAX_CAMERA_SIDE:
                raise DemolearnError(
                    f"{name} holds {side!r}, not a camera side from 1 to {MAX_CAMERA_SIDE} pixels",
                    "fix the file's env_args, or re-extract its images with --image-size",
                    path=source,
                    key=f"env_args/env_kwargs/{name}",
                )
    if kwargs.get("has_renderer") and not os.environ.get("DISPLAY"):
        raise DemolearnError(
            "env_kwargs asks for an on-screen viewer (has_renderer) and there is no display",
            "set has_renderer to false in the file's env_args (the viewer is for teleoperation)",
            path=source,
            key="env_args/env_kwargs/has_renderer",
        )
