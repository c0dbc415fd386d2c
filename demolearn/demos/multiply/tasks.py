"""What `demolearn multiply` knows of each task: its objects, its subtasks and their end signals.

A task is a sequence of object-centric subtasks (MimicGen's task spec). Each subtask's motion is
recorded relative to one object (`object_ref`; None: relative to the world, e.g. a fixed bin),
and ends where its signal, computed from the simulator state, first turns on (a grasp, the frame
in the base), plus a random offset drawn per attempt from `term_offset_range` so that the cut
falls after the motion that the signal only starts. The last subtask ends with the demo.

MimicGen's own specs (`mimicgen/exps/templates/robosuite/*.json`) give the defaults used here:
offsets of 10-20 steps after a grasp, 5 interpolation steps, action noise 0.05, nearest-object
selection among the 3 nearest for a grasp, random selection otherwise. MimicGen has no Lift, Can
or Tool Hang; their specs below follow the same pattern (docs/multiply.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from typing import Any

from demolearn.errors import DemolearnError


class Selection(str, Enum):
    """How the source segment of a subtask is chosen (MimicGen's selection strategies)."""

    RANDOM = "random"
    """Uniformly among the source demos."""
    NEAREST_OBJECT = "nearest_neighbor_object"
    """Uniformly among the `nn_k` demos whose reference object started nearest the new one's pose
    (position distance + rotation angle, MimicGen's weights 1 and 1)."""


@dataclass(frozen=True)
class SubtaskSpec:
    """One subtask of a task."""

    object_ref: str | None
    """The object its motion is relative to (a key of the task's `objects`); None: the world."""
    term_signal: str | None = None
    """The signal that ends it (a key of the task's `signals`); None for the last subtask."""
    term_offset_range: tuple[int, int] = (0, 0)
    """Steps added to the end found from the signal, drawn uniformly in [low, high] per attempt."""
    selection: Selection = Selection.RANDOM
    """How its source segment is chosen."""
    nn_k: int = 3
    """Candidates of `Selection.NEAREST_OBJECT`."""
    action_noise: float = 0.05
    """Std of the Gaussian noise added to the normalized arm action of each replayed step."""
    num_interpolation_steps: int = 5
    """Poses interpolated between the last target and the segment's first (noise-free)."""


@dataclass(frozen=True)
class TaskInterface:
    """A robosuite env as `multiply` sees it."""

    env_name: str
    subtasks: tuple[SubtaskSpec, ...]
    objects: Callable[[Any], dict[str, str]]
    """robosuite env -> {object name: MuJoCo body whose frame is the object's pose}."""
    signals: Callable[[Any], dict[str, bool]]
    """robosuite env -> {signal name: on}, for the current (forwarded) simulator state."""

    @property
    def signal_names(self) -> tuple[str, ...]:
        return tuple(s.term_signal for s in self.subtasks if s.term_signal is not None)


def _grasping(env: Any, model: Any) -> bool:
    """robosuite's grasp check: both finger pads touch the object."""
    return bool(env._check_grasp(gripper=env.robots[0].gripper, object_geoms=model))


def _lift_objects(env: Any) -> dict[str, str]:
    return {"cube": env.cube.root_body}


def _lift_signals(env: Any) -> dict[str, bool]:
    return {"grasp": _grasping(env, env.cube)}


def _can(env: Any) -> Any:
    return env.objects[env.object_to_id["can"]]


def _can_objects(env: Any) -> dict[str, str]:
    return {"can": _can(env).root_body}


def _can_signals(env: Any) -> dict[str, bool]:
    return {"grasp": _grasping(env, _can(env))}


def _nut(env: Any) -> Any:
    return env.nuts[env.nut_to_id["square"]]


def _square_objects(env: Any) -> dict[str, str]:
    return {"square_nut": _nut(env).root_body, "square_peg": "peg1"}


def _square_signals(env: Any) -> dict[str, bool]:
    return {"grasp": _grasping(env, _nut(env))}


def _tool_hang_objects(env: Any) -> dict[str, str]:
    return {"stand": env.stand.root_body, "frame": env.frame.root_body, "tool": env.tool.root_body}


def _tool_hang_signals(env: Any) -> dict[str, bool]:
    return {
        "grasp_frame": _grasping(env, env.frame),
        "frame_assembled": bool(env._check_frame_assembled()),
        "grasp_tool": _grasping(env, env.tool),
    }


def _grasp(obj: str, signal: str = "grasp", offsets: tuple[int, int] = (10, 20)) -> SubtaskSpec:
    """A grasp: nearest-object selection, ended `offsets` steps after the fingers close on `obj`."""
    return SubtaskSpec(obj, signal, term_offset_range=offsets, selection=Selection.NEAREST_OBJECT)


TASKS: dict[str, TaskInterface] = {
    t.env_name: t
    for t in (
        TaskInterface("Lift", (_grasp("cube", offsets=(1, 3)), SubtaskSpec("cube")), _lift_objects, _lift_signals),
        TaskInterface("PickPlaceCan", (_grasp("can"), SubtaskSpec(None)), _can_objects, _can_signals),
        TaskInterface(
            "NutAssemblySquare", (_grasp("square_nut"), SubtaskSpec("square_peg")), _square_objects, _square_signals
        ),
        TaskInterface(
            "ToolHang",
            (
                _grasp("frame", "grasp_frame"),
                SubtaskSpec("stand", "frame_assembled", term_offset_range=(10, 20)),
                SubtaskSpec("tool", "grasp_tool", term_offset_range=(10, 20)),
                SubtaskSpec("frame"),
            ),
            _tool_hang_objects,
            _tool_hang_signals,
        ),
    )
}
"""Per robosuite env name. Lift's grasp offset is shorter (1-3 steps): a scripted Lift demo
succeeds about 5 steps after its grasp."""


def task_interface(env_name: str, *, path: object = None) -> TaskInterface:
    """The interface of a source's env, or one line saying which envs `multiply` covers."""
    if env_name in TASKS:
        return TASKS[env_name]
    why = " (two arms: see docs/multiply.md for what Transport would take)" if env_name == "TwoArmTransport" else ""
    raise DemolearnError(
        f"multiply has no subtask spec for env '{env_name}'{why}",
        f"use a source of {', '.join(TASKS)}",
        path=path,
        key="data/env_args/env_name",
    )
