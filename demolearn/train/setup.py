"""Turn `demolearn train` arguments into a resolved RunConfig."""

from __future__ import annotations

import argparse
import dataclasses
from enum import Enum
from pathlib import Path

from demolearn.configs import parse_overrides
from demolearn.data.hdf5_io import open_dataset, read_env_args
from demolearn.envs.tasks import ENV_NAME_TO_TASK, DatasetType, get_task
from demolearn.errors import DemolearnError
from demolearn.train.config import ObsConfig, ObsSpace, RunConfig, resolve_config, with_overrides
from demolearn.train.run_folder import refuse_existing_run


def dataset_facts(path: Path) -> tuple[str | None, str | None]:
    """(task name, dataset type) as recorded in a dataset, when it records them."""
    with open_dataset(path) as f:
        env_args = read_env_args(f)
        dtype = f["data"].attrs.get("dataset_type")
    task = ENV_NAME_TO_TASK.get(env_args.get("env_name", "")) if env_args else None
    if isinstance(dtype, bytes):
        dtype = dtype.decode()
    return task, (str(dtype) if dtype is not None else None)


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


def default_obs(
    task: str | None, obs_space: ObsSpace | str, variant: ObsVariant | str = ObsVariant.DEFAULT
) -> ObsConfig:
    """The paper's observation keys for a task, observation space and study variant."""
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
        if variant in (ObsVariant.NO_RAND, ObsVariant.NO_WRIST):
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


def check_run_dir(out: Path, *, force: bool = False) -> None:
    """Refuse, before any work, a run folder that is a file or already holds a run (unless `force`)."""
    if out.exists() and not out.is_dir():
        raise DemolearnError("the run folder is a file", "pass a folder path as --out", path=out)
    refuse_existing_run(out, force=force)
    ancestor = out.absolute()
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise DemolearnError(
            f"cannot create the run folder: {ancestor} is not a directory", "pass a folder path", path=out
        )


def config_from_args(args: argparse.Namespace) -> tuple[RunConfig, bool]:
    """(config, resume?) for `demolearn train`."""
    if args.resume is not None:
        cfg = with_overrides(RunConfig.load(Path(args.resume) / "config.json"), parse_overrides(args.set))
        return dataclasses.replace(cfg, out_dir=str(args.resume)), True
    if args.config is not None:
        cfg = with_overrides(RunConfig.load(args.config), parse_overrides(args.set))
        if args.out is not None:
            cfg = dataclasses.replace(cfg, out_dir=str(args.out))
        check_run_dir(Path(cfg.out_dir), force=getattr(args, "force", False))
        return cfg, False
    if args.dataset is None:
        raise DemolearnError("no dataset given", "pass --dataset FILE.hdf5 (or --config / --resume)")
    dataset = Path(args.dataset)
    out = args.out or Path("runs") / f"{args.algo}_{dataset.stem}_s{args.seed}"
    check_run_dir(Path(out), force=getattr(args, "force", False))
    task, dtype = dataset_facts(dataset)
    try:
        preset = DatasetType(args.preset or ("ph" if dtype in (None, "paired") else dtype))
    except ValueError:
        raise DemolearnError(
            f"dataset_type {dtype!r} is not a known type",
            "pass --preset ph, mh or mg",
            path=dataset,
            key="data/dataset_type",
        ) from None
    obs_space = ObsSpace(args.obs)  # argparse's choices checked it
    horizon = get_task(task).horizon(preset) if task else 400
    cfg = resolve_config(
        algo=args.algo,
        dataset=str(dataset),
        seed=args.seed,
        out_dir=str(out),
        preset=preset,
        obs_space=obs_space,
        profile=args.profile,
        horizon=horizon,
        obs=default_obs(task, obs_space, args.obs_variant),
        overrides=parse_overrides(args.set),
    )
    return cfg, False  # `train` validates the dataset against it before writing anything
