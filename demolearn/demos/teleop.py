"""Teleoperation: record demonstrations from an input device, in the dataset layout `generate` writes.

The device is any object with robosuite's `Device` interface (`start_control()`,
`get_controller_state()`, `input2action()`): robosuite's `Keyboard` or `SpaceMouse` for a person,
or a scripted device in tests. As in robosuite's `collect_human_demonstrations.py`, an attempt
ends when the device signals a reset, `hold_steps` steps after the task is first solved (while it
stays solved), or at `max_steps`; attempts that solved the task are kept. Every step is recorded
as `record_episode` records it: the state before the action, the action, obs / next_obs, and
success in the next state. The file is written to a temp sibling and renamed when done (or when
interrupted with at least one demo kept).
"""

from __future__ import annotations

import copy
import importlib.util
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from demolearn.data.hdf5_io import DatasetWriter, compute_dones
from demolearn.errors import DemolearnError
from demolearn.progress import progress

DEVICES = ("keyboard", "spacemouse")


def device_base_class() -> type:
    """robosuite's `Device` base class, loaded without `robosuite.devices`' package import.

    That package imports the keyboard driver (pynput), which fails without a display; the base
    class itself needs none, so scripted devices can subclass it anywhere.
    """
    name = "robosuite.devices.device"
    if name not in sys.modules:
        import robosuite

        path = os.path.join(os.path.dirname(robosuite.__file__), "devices", "device.py")
        spec = importlib.util.spec_from_file_location(name, path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name].Device  # type: ignore[no-any-return]


def require_display() -> None:
    """Teleoperation shows the scene and reads a keyboard / 3D mouse: it needs a display."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise DemolearnError(
            "no display (DISPLAY is not set): teleoperation needs a screen and an input device",
            "run `demolearn collect` in a desktop session (or ssh -X), or make demos with `demolearn generate`",
            key="DISPLAY",
        )


def open_device(kind: str, env: Any, *, pos_sensitivity: float = 1.0, rot_sensitivity: float = 1.0) -> Any:
    """robosuite's Keyboard or SpaceMouse driving `env` (a RobosuiteEnv); clear errors when unusable."""
    if kind not in DEVICES:
        raise DemolearnError(f"unknown device '{kind}'", f"use one of {', '.join(DEVICES)}", key="--device")
    try:
        if kind == "keyboard":
            from robosuite.devices.keyboard import Keyboard as cls
        else:
            from robosuite.devices.spacemouse import SpaceMouse as cls
    except ImportError as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        fix = (
            "install hidapi (`pip install hidapi`) and plug in a 3Dconnexion SpaceMouse"
            if "hid" in first
            else "run in a desktop session with a working X display (robosuite's drivers read input "
            "through pynput, which needs one)"
        )
        raise DemolearnError(f"cannot load robosuite's {kind} driver ({first})", fix, key="--device") from exc
    try:
        return cls(env=env.env, pos_sensitivity=pos_sensitivity, rot_sensitivity=rot_sensitivity)
    except (OSError, RuntimeError) as exc:
        raise DemolearnError(
            f"cannot open the {kind} ({exc})", "plug the device in, or use --device keyboard", key="--device"
        ) from exc


def device_action(env: Any, device: Any, prev_gripper: list[dict[str, np.ndarray]]) -> np.ndarray | None:
    """One env action from the device (None: the operator asked for a reset).

    As robosuite's collection script: the active robot's arm takes the device's delta (or absolute)
    pose command, other robots hold their last gripper command.
    """
    ac = device.input2action()
    if ac is None:
        return None
    robots = env.robots
    active = robots[device.active_robot]
    action_dict = copy.deepcopy(ac)
    for arm in active.arms:
        input_type = getattr(active.part_controllers[arm], "input_type", "delta")
        action_dict[arm] = ac[f"{arm}_abs"] if input_type == "absolute" else ac[f"{arm}_delta"]
    vec = [r.create_action_vector(prev_gripper[i]) for i, r in enumerate(robots)]
    vec[device.active_robot] = active.create_action_vector(action_dict)
    for key in prev_gripper[device.active_robot]:
        prev_gripper[device.active_robot][key] = action_dict[key]
    return np.concatenate(vec).astype(np.float64)


def _gripper_memory(env: Any) -> list[dict[str, np.ndarray]]:
    return [
        {f"{arm}_gripper": np.zeros(r.gripper[arm].dof) for arm in r.arms if r.gripper[arm].dof > 0} for r in env.robots
    ]


@dataclass
class Attempt:
    states: list[np.ndarray] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)
    frames: list[dict[str, np.ndarray]] = field(default_factory=list)
    success: list[bool] = field(default_factory=list)
    ended_by: str = "max_steps"
    model_xml: str = ""


def record_attempt(
    env: Any,
    device: Any,
    *,
    max_steps: int,
    hold_steps: int = 10,
    render: Callable[[], None] | None = None,
    max_rate_hz: float | None = None,
) -> Attempt:
    """One teleoperated attempt on a freshly reset scene (at most `max_rate_hz` steps a second)."""
    from demolearn.envs.robosuite_env import stored_obs_keys

    env.reset()
    xml = env.model_xml()
    obs = env.reset_to(env.get_state(), xml)  # canonical restored state: replays exactly
    device.start_control()
    prev = _gripper_memory(env.env)
    keys = stored_obs_keys(obs)
    att = Attempt(frames=[{k: obs[k] for k in keys}], model_xml=xml)
    hold: int | None = None
    if render is not None:
        render()
    for _ in range(max_steps):
        started = time.monotonic()
        state = env.get_state()
        action = device_action(env.env, device, prev)
        if action is None:
            att.ended_by = "reset"
            break
        obs, _, success, _ = env.step(action)
        att.states.append(state)
        att.actions.append(action)
        att.frames.append({k: obs[k] for k in keys})
        att.success.append(bool(success))
        if render is not None:
            render()
        if max_rate_hz:  # a person steers in real time: do not run faster than the control rate
            time.sleep(max(0.0, 1.0 / max_rate_hz - (time.monotonic() - started)))
        if success:
            hold = hold_steps if hold is None else hold - 1
            if hold <= 0:
                att.ended_by = "success"
                break
        else:
            hold = None
    return att


def collect_demos(
    env: Any,
    device: Any,
    *,
    out: str | Path,
    env_args: dict[str, Any],
    task: str,
    num_demos: int = 1,
    max_steps: int = 2000,
    hold_steps: int = 10,
    operator_id: str = "human",
    tier: str | None = None,
    device_name: str = "device",
    render: Callable[[], None] | None = None,
    show_progress: bool = True,
    log: Callable[[str], None] = print,
    seed: int = 0,
    max_rate_hz: float | None = None,
    max_attempts: int | None = None,
    force: bool = False,
) -> dict[str, Any]:
    """Record until `num_demos` successful attempts are kept (or `max_attempts` were made).

    Every kept demo is committed at once: `out` is rewritten atomically and durably with all the
    demos kept so far (and their train / valid split), so a crash, a kill or an error in a later
    attempt loses nothing already kept. Low-dim demos are small; the rewrite takes well under a
    second against the tens of seconds a person spends on an attempt.
    """
    if num_demos < 1:
        raise DemolearnError(f"--num-demos {num_demos}", "ask for at least 1 demo")
    from demolearn.fileio import check_output

    check_output(out, force=force, what="--out")
    attrs = {"task": task, "generator": f"demolearn collect ({device_name})"}
    kept: list[dict[str, Any]] = []
    attempts, interrupted = 0, False
    bar = progress(total=num_demos, desc=f"collect {task}", enabled=show_progress)
    try:
        while len(kept) < num_demos:
            if max_attempts is not None and attempts >= max_attempts:
                raise DemolearnError(
                    f"only {len(kept)} of {num_demos} demos solved the task in {attempts} attempts",
                    "keep trying with more attempts",
                    path=out,
                )
            attempts += 1
            att = record_attempt(
                env, device, max_steps=max_steps, hold_steps=hold_steps, render=render, max_rate_hz=max_rate_hz
            )
            if not att.actions or not any(att.success):
                log(f"attempt {attempts}: not solved ({att.ended_by} after {len(att.actions)} steps), discarded")
                continue
            kept.append(_demo_record(att, operator_id, device_name, tier))
            _commit(out, env_args, attrs, kept, operator_id, seed)
            log(f"attempt {attempts}: solved in {len(att.actions)} steps, kept as demo_{len(kept) - 1}")
            bar.update(1)
    except KeyboardInterrupt:
        interrupted = True
        if not kept:
            raise
    except BaseException:
        if kept:
            log(f"stopped by an error; the {len(kept)} demos kept so far are in {out}")
        raise
    finally:
        bar.close()
    return {"path": Path(out), "num_demos": len(kept), "attempts": attempts, "interrupted": interrupted}


def _demo_record(att: Attempt, operator_id: str, device_name: str, tier: str | None) -> dict[str, Any]:
    """`DatasetWriter.add` arguments of one solved attempt."""
    stacked = {k: np.stack([fr[k] for fr in att.frames]) for k in att.frames[0]}
    flags = np.asarray(att.success, dtype=bool)
    attrs: dict[str, Any] = {"operator_id": operator_id, "success": True, "device": device_name}
    if tier is not None:
        attrs["tier"] = tier
    return {
        "actions": np.asarray(att.actions),
        "states": np.asarray(att.states),
        "obs": {k: v[:-1] for k, v in stacked.items()},
        "next_obs": {k: v[1:] for k, v in stacked.items()},
        "rewards": flags.astype(np.float64),
        "dones": compute_dones(flags, 2),
        "model_xml": att.model_xml,
        "attrs": attrs,
    }


def _commit(
    out: str | Path,
    env_args: dict[str, Any],
    attrs: dict[str, Any],
    demos: list[dict[str, Any]],
    operator_id: str,
    seed: int,
) -> Path:
    """Write all `demos` to `out` (temp file, fsync, rename): `out` is always a complete dataset."""
    writer = DatasetWriter(out, env_args, attrs=attrs)
    try:
        names = [writer.add(**demo) for demo in demos]
        if len(names) >= 2:
            from demolearn.data.edit import sample_per_group

            rng = np.random.default_rng(np.random.SeedSequence([seed, 1717]))
            valid = set(sample_per_group({operator_id: names}, 0.1, rng, keep_rest=True))
            writer.set_mask("train", [n for n in names if n not in valid])
            writer.set_mask("valid", sorted(valid))
        return writer.commit()
    except BaseException:
        writer.abort()
        raise


def viewer_env_args(env_args: dict[str, Any]) -> dict[str, Any]:
    """The dataset's env with robosuite's on-screen viewer on (what the operator watches)."""
    args = copy.deepcopy(env_args)
    args["env_kwargs"].update(has_renderer=True, render_camera="agentview")
    return args
