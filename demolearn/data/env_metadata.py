"""A dataset's env metadata: robomimic's `env_args`, or one built from a raw robosuite file, and the
check that its env is one this robosuite knows (read by the validator, `data.validate`)."""

from __future__ import annotations

from typing import Any

import h5py

from demolearn.data.hdf5_io import as_text, json_object_attr, read_env_args
from demolearn.envs.env_args import robosuite_knows
from demolearn.errors import DemolearnError


def env_metadata(f: h5py.File) -> dict[str, Any] | None:
    """robomimic `env_args`, or one built from a raw robosuite file's `env` / `env_info` attrs."""
    args = read_env_args(f)
    if args is not None:
        return args
    attrs = f["data"].attrs
    if "env" not in attrs:
        return None
    env_kwargs = json_object_attr(f, "env_info") or {}
    env_kwargs.pop("env_name", None)
    return {
        "env_name": as_text(attrs["env"]),
        "type": 1,
        "env_kwargs": env_kwargs,
        "env_version": as_text(attrs.get("repository_version", "unknown")),
    }


def check_env_name(env_args: dict[str, Any], path: object) -> None:
    """A robosuite env name this robosuite knows (tasks table first, robosuite only if needed)."""
    from demolearn.envs.tasks import ENV_NAME_TO_TASK

    if env_args.get("type", 1) != 1:
        return
    name = env_args.get("env_name")
    if name in ENV_NAME_TO_TASK:
        return
    if not isinstance(name, str) or not name:
        raise DemolearnError(
            "env metadata has no 'env_name'", "rewrite data.attrs['env_args']", path=path, key="data/env_args/env_name"
        )
    if not robosuite_knows(name):
        raise DemolearnError(
            f"unknown robosuite env '{name}'",
            f"use one of {', '.join(sorted(ENV_NAME_TO_TASK))} in data.attrs['env_args']",
            path=path,
            key="data/env_args/env_name",
        )
