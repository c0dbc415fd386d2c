"""Building a robosuite env as demolearn and robomimic's files describe it: `env_args`, the
controller-config upgrade of robosuite < 1.5 files, model xml relocation, and the two costs
robosuite's construction pays that demolearn skips or orders (`_no_robot_only_compile`,
`preload_torch_before_gl`)."""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from demolearn.envs.object_layout import layout_of
from demolearn.envs.tasks import TaskSpec, get_task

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
        env_kwargs["controller_configs"] = refactor_composite_controller_config(
            cfg, robot, ["right"]
        )
