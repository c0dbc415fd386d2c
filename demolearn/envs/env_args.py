"""Reading and adapting robomimic `env_args` (the env metadata a dataset and a checkpoint carry).

Plain dict work with no simulator import at module level, so the training side can ask these
questions before (or without) robosuite being loaded; only `rollouts_unavailable` and
`robosuite_knows` import robosuite, when called.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any

ROBOSUITE_ENV_TYPE = 1
"""robomimic's `EnvType.ROBOSUITE_TYPE`."""


def action_dim(env_args: dict[str, Any] | None) -> int | None:
    """Action size of a robosuite env from its metadata: 7 per arm (6 OSC deltas + gripper)."""
    if not env_args or env_args.get("type", ROBOSUITE_ENV_TYPE) != ROBOSUITE_ENV_TYPE:
        return None
    robots = env_args.get("env_kwargs", {}).get("robots", ["Panda"])
    return 7 * (len(robots) if isinstance(robots, list | tuple) else 1)


def rollouts_unavailable(env_args: dict[str, Any] | None) -> str | None:
    """None if this env can be rolled out here, else the reason it cannot."""
    if env_args is None:
        return "the dataset has no env metadata"
    try:
        import robosuite  # noqa: F401
    except ImportError:
        return "robosuite is not installed"
    if not robosuite_knows(env_args.get("env_name")):
        return f"env '{env_args.get('env_name')}' is not a robosuite env"
    return None


def robosuite_knows(env_name: object) -> bool:
    """Whether the installed robosuite has an env of this name (imports robosuite)."""
    import robosuite

    return env_name in robosuite.ALL_ENVIRONMENTS


def for_rollouts(env_args: dict[str, Any], image_keys: Sequence[str]) -> dict[str, Any]:
    """The env of `env_args`, rendering only the cameras a policy reads (`<camera>_image` keys)."""
    args = copy.deepcopy(env_args)
    kw = args.setdefault("env_kwargs", {})
    cams = [k[: -len("_image")] for k in image_keys]
    kw["use_camera_obs"] = bool(cams)
    kw["has_offscreen_renderer"] = bool(cams)
    if cams:
        kw["camera_names"] = cams
    return args
