"""The paper's tasks as data: robosuite env name, arms, cameras, image size, rollout horizons.

A task spec is only a description; `envs.robosuite_env.make_env_args` turns one into robomimic's
`env_args` JSON, which is what datasets and checkpoints carry and what an env is rebuilt from.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

from demolearn.errors import DemolearnError


class DatasetType(str, Enum):
    """The paper's dataset families (section 3.2)."""

    PH = "ph"
    MH = "mh"
    MG = "mg"
    PAIRED = "paired"


@dataclass(frozen=True)
class TaskSpec:
    """Everything demolearn needs to know about one simulated task."""

    name: str
    """Command-line name (`lift`, `can`, ...)."""
    env_name: str
    """robosuite environment class name."""
    title: str
    """Display name in tables, plots and reports (`Lift`, `Tool Hang`, ...)."""
    num_arms: int = 1
    """Number of Panda arms (Transport: 2)."""
    env_kwargs: dict[str, object] = field(default_factory=dict)
    """Extra robosuite constructor arguments (e.g. `env_configuration` for Transport)."""
    cameras: tuple[str, ...] = ("agentview", "robot0_eye_in_hand")
    """Cameras of the image observation space (front + wrist per arm)."""
    image_size: int = 84
    """Square image side in pixels (Tool Hang: 240)."""
    object_dim: int = 0
    """Length of the `object` observation (paper appendix)."""
    horizons: dict[DatasetType, int] = field(default_factory=dict)
    """Evaluation rollout horizon per dataset type (paper appendix table)."""
    instruction: str = ""
    """What the task asks, in words (the task text of an exported LeRobot dataset)."""

    def horizon(self, dataset_type: DatasetType | str = DatasetType.PH) -> int:
        key = DatasetType(dataset_type)
        if key is DatasetType.PAIRED:
            key = DatasetType.PH
        if key not in self.horizons:
            raise DemolearnError(
                f"task '{self.name}' has no {key.value.upper()} dataset in the paper",
                f"use one of {[k.value for k in self.horizons]}",
            )
        return self.horizons[key]

    @property
    def proprio_keys(self) -> tuple[str, ...]:
        keys: list[str] = []
        for arm in range(self.num_arms):
            keys += [f"robot{arm}_eef_pos", f"robot{arm}_eef_quat", f"robot{arm}_gripper_qpos"]
        return tuple(keys)

    @property
    def low_dim_keys(self) -> tuple[str, ...]:
        """The paper's default low-dim observation space: proprioception + object state."""
        return self.proprio_keys + ("object",)


_MG_PH_MH = {DatasetType.MG: 400, DatasetType.PH: 400, DatasetType.MH: 500}

TASKS: dict[str, TaskSpec] = {
    spec.name: spec
    for spec in (
        TaskSpec("lift", "Lift", "Lift", object_dim=10, horizons=dict(_MG_PH_MH), instruction="lift the cube"),
        TaskSpec(
            "can",
            "PickPlaceCan",
            "Can",
            object_dim=14,
            horizons=dict(_MG_PH_MH),
            instruction="pick up the can and place it in its bin",
        ),
        TaskSpec(
            "square",
            "NutAssemblySquare",
            "Square",
            object_dim=14,
            horizons={DatasetType.PH: 400, DatasetType.MH: 500},
            instruction="fit the square nut onto the square peg",
        ),
        TaskSpec(
            "transport",
            "TwoArmTransport",
            "Transport",
            num_arms=2,
            env_kwargs={"env_configuration": "opposed"},
            cameras=(
                "shouldercamera0",
                "shouldercamera1",
                "robot0_eye_in_hand",
                "robot1_eye_in_hand",
            ),
            object_dim=41,
            horizons={DatasetType.PH: 700, DatasetType.MH: 1100},
            instruction="hand the hammer over the barrier and place it in the target bin",
        ),
        TaskSpec(
            "tool_hang",
            "ToolHang",
            "Tool Hang",
            cameras=("sideview", "robot0_eye_in_hand"),
            image_size=240,
            object_dim=44,
            horizons={DatasetType.PH: 700},
            instruction="insert the hook into the base, then hang the tool on the hook",
        ),
    )
}

ENV_NAME_TO_TASK: dict[str, str] = {spec.env_name: spec.name for spec in TASKS.values()}


def get_task(name: str) -> TaskSpec:
    """Look a task up by command-line name or robosuite env name."""
    if name in TASKS:
        return TASKS[name]
    if name in ENV_NAME_TO_TASK:
        return TASKS[ENV_NAME_TO_TASK[name]]
    raise DemolearnError(f"unknown task '{name}'", f"use one of {', '.join(TASKS)}")
