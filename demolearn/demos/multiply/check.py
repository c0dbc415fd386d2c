"""Every demo of a file replayed open-loop: its first state restored, its actions stepped.

What a kept demo must show: the task succeeds at some step of the replay (and, for a file this
robosuite and MuJoCo wrote, the replayed states are the recorded ones: its drift is 0). The
replays run in worker processes (`data.playback.replay_demo` in each); the result is the same for
any number of workers.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

_ENV: Any = None
_FILE: Any = None


def _init(path: Path, env_args: dict[str, Any]) -> None:
    """A worker's env and its own read handle on the file (`replay_all` has checked the file once:
    opening it per demo would walk all of it per demo)."""
    global _ENV, _FILE
    import h5py

    from demolearn.data.playback import playback_env_args
    from demolearn.envs.robosuite_env import RobosuiteEnv

    _ENV, _FILE = RobosuiteEnv(playback_env_args(env_args), torch_in_process=False), h5py.File(path, "r")


def _replay(name: str) -> tuple[str, bool, float]:
    from demolearn.data.playback import replay_demo

    d = _FILE["data"][name]
    r = replay_demo(_ENV, name, d["states"][()], d["actions"][()], str(d.attrs["model_file"]), use_actions=True)
    return name, r.success, float(r.drift or 0.0)


def replay_all(path: str | Path, *, workers: int = 1, show_progress: bool = False) -> dict[str, Any]:
    """{'demos', 'successes', 'failed': [names], 'max_drift'} of an open-loop replay of every demo."""
    from demolearn.data.extract import read_replay_source
    from demolearn.data.hdf5_io import list_demos, open_dataset
    from demolearn.demos.generate import start_method
    from demolearn.envs.workers import ordered_map
    from demolearn.progress import progress

    p = Path(path)
    with open_dataset(p) as f:
        names = list_demos(f)
        env_args = read_replay_source(f, p, names)
    results: Iterator[tuple[str, bool, float]]
    if workers <= 1:
        _init(p, env_args)
        results = map(_replay, names)
    else:
        results = ordered_map(
            _replay,
            names,
            workers=workers,
            start_method=start_method(env_args),
            initializer=_init,
            initargs=(p, env_args),
            timeout_s=600.0,
            name="replay",
            label=lambda n: f"replaying {n}",
        )
    failed, drift = [], 0.0
    bar = progress(total=len(names), desc="replay", enabled=show_progress)
    for name, success, d in results:
        bar.update(1)
        drift = max(drift, d)
        if not success:
            failed.append(name)
    bar.close()
    return {"demos": len(names), "successes": len(names) - len(failed), "failed": failed, "max_drift": drift}
