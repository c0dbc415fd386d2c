"""Turn `demolearn train` arguments into a resolved RunConfig."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from demolearn.configs import apply_override, parse_overrides
from demolearn.data.hdf5_io import open_dataset, read_env_args
from demolearn.envs.tasks import ENV_NAME_TO_TASK, DatasetType, get_task
from demolearn.errors import DemolearnError
from demolearn.train.config import ObsConfig, ObsSpace, RunConfig, resolve_config


def dataset_facts(path: Path) -> tuple[str | None, str | None]:
    """(task name, dataset type) as recorded in a dataset, when it records them."""
    with open_dataset(path) as f:
        env_args = read_env_args(f)
        dtype = f["data"].attrs.get("dataset_type")
    task = ENV_NAME_TO_TASK.get(env_args.get("env_name", "")) if env_args else None
    if isinstance(dtype, bytes):
        dtype = dtype.decode()
    return task, (str(dtype) if dtype is not None else None)


def default_obs(task: str | None, obs_space: ObsSpace) -> ObsConfig:
    spec = get_task(task) if task else get_task("lift")
    if obs_space is ObsSpace.LOW_DIM:
        return ObsConfig(low_dim=spec.low_dim_keys)
    return ObsConfig(low_dim=spec.proprio_keys, rgb=tuple(f"{c}_image" for c in spec.cameras))


def config_from_args(args: argparse.Namespace) -> tuple[RunConfig, bool]:
    """(config, resume?) for `demolearn train`."""
    if args.resume is not None:
        cfg = RunConfig.load(Path(args.resume) / "config.json")
        for key, value in parse_overrides(args.set):
            cfg = apply_override(cfg, key, value)
        return dataclasses.replace(cfg, out_dir=str(args.resume)), True
    if args.config is not None:
        cfg = RunConfig.load(args.config)
        for key, value in parse_overrides(args.set):
            cfg = apply_override(cfg, key, value)
        if args.out is not None:
            cfg = dataclasses.replace(cfg, out_dir=str(args.out))
        return cfg, False
    if args.dataset is None:
        raise DemolearnError("no dataset given", "pass --dataset FILE.hdf5 (or --config / --resume)")
    dataset = Path(args.dataset)
    task, dtype = dataset_facts(dataset)
    preset = DatasetType(args.preset or ("ph" if dtype in (None, "paired") else dtype))
    obs_space = ObsSpace(args.obs)
    horizon = get_task(task).horizon(preset) if task else 400
    out = args.out or Path("runs") / f"{args.algo}_{dataset.stem}_s{args.seed}"
    cfg = resolve_config(algo=args.algo, dataset=str(dataset), seed=args.seed, out_dir=str(out), preset=preset,
                         obs_space=obs_space, profile=args.profile, horizon=horizon,
                         obs=default_obs(task, obs_space), overrides=parse_overrides(args.set))
    from demolearn.train.loop import preflight

    preflight(cfg)
    return cfg, False
