"""`dataset playback`: replay demos in the simulator, by states or by actions.

By states (the default), each recorded state is restored in turn (the first with the xml
protocol) and the last action is stepped: this checks that the file's states load and end in
success. With `use_actions`, only the first state is restored and the recorded actions are
stepped open-loop; the largest difference between a replayed and a recorded state is the
demo's drift (0 for files this robosuite/MuJoCo wrote; larger for files from other versions).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from demolearn.data.extract import read_replay_source
from demolearn.data.hdf5_io import list_demos, open_dataset
from demolearn.data.validate import Part, require_valid
from demolearn.envs.robosuite_setup import preload_torch_before_gl, relocate_model_xml
from demolearn.errors import DemolearnError
from demolearn.fileio import write_video
from demolearn.progress import progress


@dataclass
class DemoReplay:
    name: str
    length: int
    success: bool
    """Task solved at some replayed step."""
    final_success: bool
    """Task solved at the end of the replay."""
    recorded_success: bool | None
    """Task solved according to the stored rewards (None: no rewards stored)."""
    drift: float | None
    """Largest |replayed - recorded| state entry (action replay only)."""
    drift_step: int | None = None
    """Step where the drift is largest."""


def playback_env_args(env_args: dict[str, Any]) -> dict[str, Any]:
    import copy

    args = copy.deepcopy(env_args)
    kw = args.setdefault("env_kwargs", {})
    kw.pop("env_name", None)
    kw.update(has_renderer=False, has_offscreen_renderer=False, use_camera_obs=False, ignore_done=True)
    kw.pop("renderer", None)
    kw.pop("render_camera", None)
    return args


def replay_demo(
    env: Any,
    name: str,
    states: np.ndarray,
    actions: np.ndarray,
    model_xml: str,
    *,
    use_actions: bool,
    rewards: np.ndarray | None = None,
    frames: list[np.ndarray] | None = None,
    camera: str = "agentview",
    size: int = 256,
) -> DemoReplay:
    env.reset_to(states[0], relocate_model_xml(model_xml))
    if len(env.get_state()) != states.shape[1]:
        raise DemolearnError(
            f"states are {states.shape[1]}-wide but this env's state is {len(env.get_state())}-wide",
            "the demo was recorded on another task, robot or robosuite version",
        )
    n = len(actions)
    solved = []
    errors = np.zeros(n)
    for t in range(n):
        if t > 0 and use_actions:
            errors[t] = float(np.max(np.abs(env.get_state() - states[t])))
        elif t > 0:
            env.reset_to(states[t])
        if frames is not None:
            frames.append(env.render(camera, size))
        if t == n - 1 or use_actions:
            _, _, done, _ = env.step(actions[t])
        else:
            done = env.is_success()
        solved.append(bool(done))
    if frames is not None:
        frames.append(env.render(camera, size))
    recorded = None if rewards is None or not len(rewards) else bool(np.max(rewards) > 0)
    return DemoReplay(
        name=name,
        length=n,
        success=any(solved),
        final_success=solved[-1],
        recorded_success=recorded,
        drift=float(errors.max()) if use_actions else None,
        drift_step=int(errors.argmax()) if use_actions else None,
    )


def playback(
    path: str | Path,
    *,
    use_actions: bool = False,
    num_demos: int | None = None,
    filter_key: str | None = None,
    video: str | Path | None = None,
    camera: str = "agentview",
    video_size: int = 256,
    show_progress: bool = True,
) -> dict[str, Any]:
    """Replay demos; returns per-demo results and a summary."""
    from demolearn.envs.robosuite_env import RobosuiteEnv

    p = Path(path)
    if num_demos is not None and num_demos < 1:
        raise DemolearnError(f"--demos {num_demos}", "ask for at least 1 demo")
    require_valid(p, part=Part.REPLAY)
    with open_dataset(p) as f:
        names = list_demos(f, filter_key)[:num_demos]
        env_args = read_replay_source(f, p, names)
        if video is not None:
            preload_torch_before_gl()
        env = RobosuiteEnv(playback_env_args(env_args), render_size=video_size if video else None, source=str(p))
        if video is not None and camera not in env.env.sim.model.camera_names:
            raise DemolearnError(
                f"env '{env.env_name}' has no camera '{camera}'",
                f"use one of {', '.join(env.env.sim.model.camera_names)}",
                key="--camera",
            )
        frames: list[np.ndarray] | None = [] if video is not None else None
        results = []
        bar = progress(total=len(names), desc="playback", enabled=show_progress)
        try:
            for name in names:
                d = f["data"][name]
                rewards = d["rewards"][()] if "rewards" in d else None
                try:
                    results.append(
                        replay_demo(
                            env,
                            name,
                            d["states"][()],
                            d["actions"][()],
                            str(d.attrs["model_file"]),
                            use_actions=use_actions,
                            rewards=rewards,
                            frames=frames,
                            camera=camera,
                            size=video_size,
                        )
                    )
                except DemolearnError as exc:
                    raise DemolearnError(str(exc), path=p, key=f"data/{name}") from exc
                except Exception as exc:
                    raise DemolearnError(
                        f"replay failed ({type(exc).__name__}: {exc})",
                        "the demo does not replay in this robosuite / MuJoCo version",
                        path=p,
                        key=f"data/{name}",
                    ) from exc
                bar.update(1)
        finally:
            bar.close()
            env.close()
    if frames:
        write_video(Path(video), frames)  # type: ignore[arg-type]
    drifts = [r.drift for r in results if r.drift is not None]
    return {
        "path": str(p),
        "mode": "actions" if use_actions else "states",
        "num_demos": len(results),
        "num_success": sum(r.success for r in results),
        "max_drift": max(drifts) if drifts else None,
        "video": str(video) if frames else None,
        "demos": [asdict(r) for r in results],
    }


def format_playback(summary: dict[str, Any]) -> str:
    lines = []
    for r in summary["demos"]:
        rec = "" if r["recorded_success"] is None else f" (recorded: {'yes' if r['recorded_success'] else 'no'})"
        drift = "" if r["drift"] is None else f"  drift {r['drift']:.2e} at step {r['drift_step']}"
        lines.append(f"{r['name']}: {r['length']} steps  success {'yes' if r['success'] else 'no'}{rec}{drift}")
    tail = f"replayed {summary['num_demos']} demos by {summary['mode']}: {summary['num_success']} successful"
    if summary["max_drift"] is not None:
        tail += f", max state drift {summary['max_drift']:.2e}"
    if summary["video"]:
        tail += f"; video: {summary['video']}"
    return "\n".join([*lines, tail])
