"""Turn `demolearn train` arguments into a resolved RunConfig."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from demolearn.algos.presets import ObsSpace
from demolearn.configs import parse_overrides
from demolearn.envs.tasks import DatasetType
from demolearn.errors import DemolearnError
from demolearn.train.config import RunConfig, resolve_config, with_overrides
from demolearn.train.observations import dataset_facts
from demolearn.train.run_folder import read_run, refuse_existing_run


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
        cfg = with_overrides(RunConfig.load(read_run(args.resume).config_path), parse_overrides(args.set))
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
    cfg = resolve_config(
        algo=args.algo,
        dataset=str(dataset),
        seed=args.seed,
        out_dir=str(out),
        preset=preset,
        obs_space=ObsSpace(args.obs),  # argparse's choices checked it
        profile=args.profile,
        task=task,
        obs_variant=args.obs_variant,
        overrides=parse_overrides(args.set),
    )
    return cfg, False  # `train` validates the dataset against it before writing anything
