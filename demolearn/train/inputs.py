"""The dataset side of a run: checks before any work, then the train / validation arrays.

`preflight` runs the validator `dataset validate` runs (`data.validate`), once per run, and then
checks the config against the file: a missing observation key, a filter key that is not there.
Everything stops with one line naming the file and the key, before the run folder is touched.
"""

from __future__ import annotations

import logging
from collections.abc import Collection

from demolearn.data.arrays import DemoArrays, load_demo_arrays
from demolearn.data.validate import require_valid
from demolearn.errors import DemolearnError
from demolearn.train.config import RunConfig, TrainConfig

log = logging.getLogger(__name__)

Split = tuple[str | None, str | None]
"""(train, validation) filter keys to load; None: all demos / no validation."""


def preflight(config: RunConfig) -> Split:
    """Validate the dataset, check the config's observation keys, and pick the filter keys."""
    sc = require_valid(config.dataset, full=False)
    if sc.raw:
        raise DemolearnError(
            "has no observations",
            "run `demolearn dataset extract-obs`",
            path=config.dataset,
            key=f"data/{sc.demos[0].name}/obs",
        )
    for k in tuple(config.obs.low_dim) + tuple(config.obs.rgb):
        if k not in sc.obs:
            raise DemolearnError(
                f"observation key missing (has {sorted(sc.obs)})",
                "pick keys the dataset has with --set obs.low_dim=..., or re-extract",
                path=config.dataset,
                key=f"data/{sc.demos[0].name}/obs/{k}",
            )
    split = split_keys(config.train, sc.masks, config.dataset)
    refuse_overlap(split, sc.masks, [d.name for d in sc.demos], config.dataset)
    return split


def refuse_overlap(split: Split, masks: dict[str, list[str]], demos: list[str], path: str) -> None:
    """A validation demo must not be trained on (train None: every demo trains)."""
    train_key, valid_key = split
    if valid_key is None:
        return
    trained = set(masks[train_key]) if train_key is not None else set(demos)
    both = [n for n in masks[valid_key] if n in trained]
    if both:
        where = f"filter key '{train_key}'" if train_key is not None else "the training demos (all of them)"
        raise DemolearnError(
            f"demo '{both[0]}' (and {len(both) - 1} more) is in both {where} and the validation "
            f"filter key '{valid_key}': its validation loss would be a training loss",
            "rebuild the split with `demolearn dataset split --force`, or set train.valid_filter_key=null",
            path=path,
            key=f"mask/{valid_key}",
        )


def split_keys(train: TrainConfig, masks: Collection[str], path: str) -> Split:
    """The (train, validation) filter keys to load, or one line saying why the file does not fit.

    A filter key that is set and missing is an error, except the defaults (`train` / `valid`) on a
    file that has no train key: then every demo trains and nothing validates, as robomimic does for
    a file without filter keys, unless the file has the validation key (training on all demos would
    train on the validation demos).
    """
    default = TrainConfig()
    train_key, valid_key = train.filter_key, train.valid_filter_key
    fix = f"use one of {sorted(masks) or '(none)'}, or make them with `demolearn dataset split`"
    for name, key, field in (("train", train_key, "filter_key"), ("validation", valid_key, "valid_filter_key")):
        if key is not None and key not in masks and key != getattr(default, field):
            raise DemolearnError(f"no {name} filter key '{key}' (train.{field})", fix, path=path, key=f"mask/{key}")
    if train_key is not None and train_key not in masks:
        if valid_key is not None and valid_key in masks:
            raise DemolearnError(
                f"has the validation filter key '{valid_key}' but no train key '{train_key}': "
                "training on all demos would train on the validation demos",
                fix,
                path=path,
                key=f"mask/{train_key}",
            )
        log.warning("%s has no filter key '%s': training on all demos, no validation loss", path, train_key)
        return None, None
    return train_key, valid_key if valid_key in masks else None


def load_split(
    config: RunConfig, split: Split, keys: tuple[str, ...], next_obs: bool
) -> tuple[DemoArrays, DemoArrays | None]:
    """The training demos and the validation demos (the file was validated by `preflight`)."""
    train_key, valid_key = split
    train = load_demo_arrays(config.dataset, keys, filter_key=train_key, next_obs=next_obs, checked=True)
    valid = (
        load_demo_arrays(config.dataset, keys, filter_key=valid_key, next_obs=next_obs, checked=True)
        if valid_key
        else None
    )
    return train, valid
