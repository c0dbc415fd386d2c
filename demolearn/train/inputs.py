"""The dataset side of a run: checks before any work, then the train / validation arrays.

`preflight` fails fast, with one line naming the file and key, on what would otherwise fail
minutes into a run: no demos, a missing observation key, actions of the wrong size for the env.
"""

from __future__ import annotations

from demolearn.data.arrays import DemoArrays, load_demo_arrays
from demolearn.data.hdf5_io import list_filter_keys, open_dataset, read_env_args
from demolearn.envs.env_args import action_dim
from demolearn.errors import DemolearnError
from demolearn.train.config import RunConfig


def preflight(config: RunConfig) -> None:
    """Fail early, with one line, on a missing observation key or a wrong action dimension."""
    keys = tuple(config.obs.low_dim) + tuple(config.obs.rgb)
    with open_dataset(config.dataset) as f:
        demos = list(f["data"].keys())
        if not demos:
            raise DemolearnError("has no demos", "regenerate the dataset", path=config.dataset, key="data")
        first = f["data"][demos[0]]
        if "obs" not in first:
            raise DemolearnError("has no observations", "run `demolearn dataset extract-obs`",
                                 path=config.dataset, key=f"data/{demos[0]}/obs")
        for k in keys:
            if k not in first["obs"]:
                raise DemolearnError(f"observation key missing (has {sorted(first['obs'].keys())})",
                                     "pick keys the dataset has with --set obs.low_dim=..., or re-extract",
                                     path=config.dataset, key=f"data/{demos[0]}/obs/{k}")
        env_args = read_env_args(f)
        want = action_dim(env_args)
        for name in demos:
            if "actions" not in f["data"][name]:
                raise DemolearnError("is missing", "regenerate the demo", path=config.dataset,
                                     key=f"data/{name}/actions")
            shape = f["data"][name]["actions"].shape
            if want is not None and (len(shape) != 2 or shape[1] != want):
                assert env_args is not None
                raise DemolearnError(f"actions are {shape[-1]}-dim but the env '{env_args['env_name']}' "
                                     f"takes {want}", "use a dataset recorded on this task, or fix env_args",
                                     path=config.dataset, key=f"data/{name}/actions")


def load_split(config: RunConfig, keys: tuple[str, ...], next_obs: bool) -> tuple[DemoArrays, DemoArrays | None]:
    """The training demos (`train.filter_key`) and the validation demos (`train.valid_filter_key`)."""
    with open_dataset(config.dataset) as f:
        masks = list_filter_keys(f)
    train_key = config.train.filter_key if config.train.filter_key in masks else None
    valid_key = config.train.valid_filter_key if config.train.valid_filter_key in masks else None
    train = load_demo_arrays(config.dataset, keys, filter_key=train_key, next_obs=next_obs)
    valid = load_demo_arrays(config.dataset, keys, filter_key=valid_key, next_obs=next_obs) if valid_key else None
    return train, valid
