"""What a policy observes: the observation keys of a run, the paper's observation study, and the
task and dataset type a dataset records."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from pathlib import Path

from demolearn.algos.presets import ObsSpace
from demolearn.envs.tasks import ENV_NAME_TO_TASK, get_task
from demolearn.errors import DemolearnError


@dataclass
class ObsConfig:
    """Which observation keys the policy sees."""

    low_dim: tuple[str, ...] = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object")
    """Low-dim keys (concatenated after normalization)."""
    rgb: tuple[str, ...] = ()
    """Image keys (one encoder each)."""
    normalize: bool = True
    """Normalize low-dim keys with training-set mean / std."""
    image_encoder: str = "resnet18"
    """Per-camera trunk: `resnet18` (from scratch) or `shallow_conv` (Finn et al.)."""
    num_keypoints: int = 64
    """Spatial-softmax keypoints per camera."""
    image_feature_dim: int = 64
    """Feature size of each camera's encoding."""
    random_crop: bool = True
    """Pixel-shift randomization (random crops in training, center crop at test)."""

    def __post_init__(self) -> None:
        if self.image_encoder not in ("resnet18", "shallow_conv"):
            raise ValueError(f"obs.image_encoder={self.image_encoder!r}: use resnet18 or shallow_conv")
        if not self.low_dim and not self.rgb:
            raise ValueError("obs: give at least one observation key (obs.low_dim or obs.rgb)")


class ObsVariant(str, Enum):
    """The paper's observation-space study (section 4.3): what is added to or removed from the default."""

    DEFAULT = "default"
    EEF_VEL = "eef_vel"
    """+EEF vel: eef linear and angular velocity and gripper finger velocity per arm."""
    JOINT = "joint"
    """+Joint: joint positions as cos / sin, and joint velocities per arm."""
    NO_RAND = "no_rand"
    """-Rand: no pixel-shift randomization (image only)."""
    NO_WRIST = "no_wrist"
    """-Wrist: no wrist camera (image only)."""

    @property
    def image_only(self) -> bool:
        """Whether the variant changes only what image runs see (it has no low-dim form)."""
        return self in (ObsVariant.NO_RAND, ObsVariant.NO_WRIST)


def default_obs(
    task: str | None, obs_space: ObsSpace | str, variant: ObsVariant | str = ObsVariant.DEFAULT
) -> ObsConfig:
    """The paper's observation keys for a task (None: Lift's), observation space and study variant."""
    spec = get_task(task) if task else get_task("lift")
    try:
        variant, obs_space = ObsVariant(variant), ObsSpace(obs_space)
    except ValueError:
        raise DemolearnError(
            f"observation variant {variant!r} / space {obs_space!r} is unknown",
            f"use a variant of {[v.value for v in ObsVariant]} and a space of {[s.value for s in ObsSpace]}",
            key="--obs-variant",
        ) from None
    arms = range(spec.num_arms)
    extra: tuple[str, ...] = ()
    if variant is ObsVariant.EEF_VEL:
        extra = tuple(
            k for a in arms for k in (f"robot{a}_eef_vel_lin", f"robot{a}_eef_vel_ang", f"robot{a}_gripper_qvel")
        )
    elif variant is ObsVariant.JOINT:
        extra = tuple(
            k for a in arms for k in (f"robot{a}_joint_pos_cos", f"robot{a}_joint_pos_sin", f"robot{a}_joint_vel")
        )
    if obs_space is ObsSpace.LOW_DIM:
        if variant.image_only:
            raise DemolearnError(
                f"observation variant '{variant.value}' applies to image runs only",
                "use --obs image, or a low-dim variant (default, eef_vel, joint)",
            )
        return ObsConfig(low_dim=spec.low_dim_keys + extra)
    cams = [c for c in spec.cameras if not (variant is ObsVariant.NO_WRIST and "eye_in_hand" in c)]
    return ObsConfig(
        low_dim=spec.proprio_keys + extra,
        rgb=tuple(f"{c}_image" for c in cams),
        random_crop=variant is not ObsVariant.NO_RAND,
    )


def dataset_facts(path: Path) -> tuple[str | None, str | None]:
    """(task name, dataset type) as recorded in a dataset, when it records them."""
    from demolearn.data.hdf5_io import open_dataset, read_env_args  # h5py: only when a file is read

    with open_dataset(path) as f:
        env_args = read_env_args(f)
        dtype = f["data"].attrs.get("dataset_type")
    task = ENV_NAME_TO_TASK.get(env_args.get("env_name", "")) if env_args else None
    if isinstance(dtype, bytes):
        dtype = dtype.decode()
    return task, (str(dtype) if dtype is not None else None)
