"""Reading a source file for `multiply`: its demos, env, observation keys, and annotation."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from demolearn.demos.multiply.controller import ArmController
from demolearn.demos.multiply.source import SourceDemo, annotate, read_boundaries, usable_demo
from demolearn.demos.multiply.tasks import TaskInterface, task_interface
from demolearn.errors import DemolearnError
from demolearn.progress import progress

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Sources:
    """A source file made ready for generation."""

    path: Path
    env_args: dict[str, Any]
    task: TaskInterface
    demos: tuple[SourceDemo, ...]
    left_out: dict[str, str]
    """Source demo -> why it is not used."""
    obs_keys: tuple[str, ...]
    """The source's observation keys (empty: it has none; the env's stored keys are written)."""
    attrs: dict[str, Any]
    """The source's `data` attributes (task, dataset type)."""


def _no_usable(path: Path, left_out: dict[str, str]) -> DemolearnError:
    failed = [n for n, why in left_out.items() if why.startswith("the task does not succeed")]
    if len(failed) == len(left_out):
        return DemolearnError(
            f"none of its {len(left_out)} demos succeeds in the simulator",
            "multiply a file with successful demos (or pick them with --filter-key)",
            path=path,
            key="data",
        )
    name, why = next((n, w) for n, w in left_out.items() if n not in failed)
    return DemolearnError(
        f"no source demo can be cut into subtasks ({name}: {why})",
        "give the cuts with --boundaries (docs/multiply.md)",
        path=path,
        key=f"data/{name}",
    )


def recorded_success(demo: Any) -> bool:
    """The demo's stored sparse rewards reach 1 (robosuite's success, as recorded): a restored last
    state stepped once need not succeed again where success is marginal (Tool Hang's hanging tool)."""
    rewards = demo.get("rewards")
    return bool(rewards is not None and rewards.shape[0] and float(rewards[()].max()) >= 1.0)


def load_sources(
    path: Path, *, filter_key: str | None = None, boundaries: Path | None = None, show_progress: bool = False
) -> Sources:
    """Validate, read and annotate the source demos (each state restored in the simulator)."""
    from demolearn.data.extract import read_replay_source
    from demolearn.data.hdf5_io import list_demos, open_dataset
    from demolearn.data.playback import playback_env_args
    from demolearn.data.validate import Part, require_valid
    from demolearn.envs.robosuite_env import RobosuiteEnv

    p = Path(path)
    require_valid(p, part=Part.REPLAY)
    with open_dataset(p) as f:
        names = list_demos(f, filter_key)
        env_args = read_replay_source(f, p, names)
        task = task_interface(str(env_args["env_name"]), path=p)
        given = read_boundaries(boundaries, names, task) if boundaries is not None else {}
        first = f["data"][names[0]]
        obs_keys = tuple(first["obs"].keys()) if "obs" in first else ()
        attrs = {
            k: (v.decode() if isinstance(v, bytes) else v)
            for k, v in f["data"].attrs.items()
            if k in ("task", "dataset_type")
        }
        env = RobosuiteEnv(playback_env_args(env_args), source=str(p))
        bar = progress(total=len(names), desc="annotate source", enabled=show_progress)
        try:
            arm = ArmController.of(env, path=p)
            demos, left_out = [], {}
            for name in names:
                bar.update(1)
                d = f["data"][name]
                info, success = annotate(env, arm, task, d["states"][()], d["actions"][()], str(d.attrs["model_file"]))
                success = success or recorded_success(d)
                got = usable_demo(name, info, success, task, given.get(name))
                if isinstance(got, str):
                    log.warning("%s: source demo %s left out: %s", p, name, got)
                    left_out[name] = got
                else:
                    demos.append(got)
        finally:
            bar.close()
            env.close()
    if not demos:
        raise _no_usable(p, left_out)
    return Sources(p, env_args, task, tuple(demos), left_out, obs_keys, attrs)
