"""A source dataset made ready for generation: each demo's `datagen_info` and subtask ends.

Nothing beyond states and actions is needed from the file. Each recorded state is restored (the
first with the demo's model xml, as a replay does) and read: the end-effector pose of the
controller's site, the object poses, the subtask end signals, and the target pose the step's
action commanded (`controller.ArmController.target`); the gripper action is the action's gripper
entries. A demo is usable when the task succeeds in it (in a restored state, after its last
action, or by its recorded rewards) and its subtasks can be cut: each signal turns on (a 0 -> 1
transition) after the previous cut, at step `i`, and the subtask ends at `i + 1` (MimicGen's
convention, slice ends); or the user gave the ends (`read_boundaries`).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from demolearn.demos.multiply.controller import ArmController, Kinematics
from demolearn.demos.multiply.tasks import TaskInterface
from demolearn.errors import DemolearnError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DatagenInfo:
    """Per-step generation info of one trajectory, under MimicGen's `datagen_info` field names."""

    eef_pose: np.ndarray
    """(T, 4, 4) world pose of the controller's site in each state."""
    object_poses: dict[str, np.ndarray]
    """Object name -> (T, 4, 4) world poses."""
    subtask_term_signals: dict[str, np.ndarray]
    """Signal name -> (T,) 0 / 1."""
    target_pose: np.ndarray
    """(T, 4, 4) world pose each step's action commanded."""
    gripper_action: np.ndarray
    """(T, G) the actions' gripper entries."""

    def arrays(self) -> dict[str, np.ndarray]:
        """HDF5 datasets under a demo: `datagen_info/<field>[/<name>]`."""
        out = {
            "datagen_info/eef_pose": self.eef_pose,
            "datagen_info/target_pose": self.target_pose,
            "datagen_info/gripper_action": self.gripper_action,
        }
        out.update({f"datagen_info/object_poses/{k}": v for k, v in self.object_poses.items()})
        out.update({f"datagen_info/subtask_term_signals/{k}": v for k, v in self.subtask_term_signals.items()})
        return out


@dataclass(frozen=True)
class StepInfo:
    """One step's `DatagenInfo` entries."""

    eef_pose: np.ndarray
    object_poses: dict[str, np.ndarray]
    signals: dict[str, bool]
    target_pose: np.ndarray
    gripper_action: np.ndarray


def stack_info(steps: list[StepInfo]) -> DatagenInfo:
    return DatagenInfo(
        eef_pose=np.stack([s.eef_pose for s in steps]),
        object_poses={k: np.stack([s.object_poses[k] for s in steps]) for k in steps[0].object_poses},
        subtask_term_signals={
            k: np.asarray([int(s.signals[k]) for s in steps], dtype=np.int64) for k in steps[0].signals
        },
        target_pose=np.stack([s.target_pose for s in steps]),
        gripper_action=np.stack([s.gripper_action for s in steps]),
    )


def read_step(
    env: Any, kin: Kinematics, arm: ArmController, task: TaskInterface, action: np.ndarray, fresh: bool | None = None
) -> StepInfo:
    """The current state's entries; `action` is the one taken in it."""
    kin.update(env.sim)
    ref, frame = arm.reference(env, kin, fresh), arm.frame(kin)
    return StepInfo(
        eef_pose=kin.site(arm.ref_site),
        object_poses={k: kin.body(b) for k, b in task.objects(env.env).items()},
        signals=task.signals(env.env),
        target_pose=arm.target(action, ref, frame),
        gripper_action=np.asarray(action, float)[arm.gripper].copy(),
    )


@dataclass(frozen=True)
class SourceDemo:
    """One usable source demo."""

    name: str
    info: DatagenInfo
    ends: np.ndarray
    """(S,) slice end of each subtask; the last is the demo's length."""
    offsets: bool
    """Whether the ends get the task's random offsets (found from signals: yes; given: no)."""

    @property
    def length(self) -> int:
        return int(self.info.target_pose.shape[0])


def annotate(
    env: Any, arm: ArmController, task: TaskInterface, states: np.ndarray, actions: np.ndarray, model_xml: str
) -> tuple[DatagenInfo, bool]:
    """(the demo's `DatagenInfo`, whether the task succeeds in it) by restoring its states."""
    from demolearn.envs.robosuite_setup import relocate_model_xml

    kin = Kinematics()
    env.reset_to(states[0], relocate_model_xml(model_xml))
    steps, success = [], False
    for t in range(len(states)):
        if t > 0:
            env.sim.set_state_from_flattened(states[t])
            env.sim.forward()
        steps.append(read_step(env, kin, arm, task, actions[t], fresh=None if t == 0 else True))
        success = success or env.is_success()
    if not success:  # scripted and teleoperated demos stop at the step that succeeds: take it
        controller = env.env.robots[0].part_controllers[env.env.robots[0].arms[0]]
        controller.update(force=True)  # measure the restored state, as the recorded step did
        _, _, success, _ = env.step(actions[-1])
    return stack_info(steps), bool(success)


def signal_ends(info: DatagenInfo, task: TaskInterface, length: int) -> list[int] | str:
    """Subtask slice ends from the signals (MimicGen's rule), or why they cannot be found."""
    ends: list[int] = []
    prev = 0
    for spec in task.subtasks:
        if spec.term_signal is None:
            ends.append(length)
            continue
        sig = info.subtask_term_signals[spec.term_signal]
        rises = [i for i in np.flatnonzero(np.diff(sig) > 0) + 1 if i >= prev]
        if not rises:
            return f"its '{spec.term_signal}' signal never turns on after step {prev}"
        prev = int(rises[0]) + 1
        ends.append(prev)
    return ends


def check_ends(ends: list[int], task: TaskInterface, length: int, offsets: bool) -> str | None:
    """Why these ends (with offsets at their widest) can leave a subtask empty (None: they cannot)."""
    lo = [s.term_offset_range[0] if offsets else 0 for s in task.subtasks]
    hi = [s.term_offset_range[1] if offsets else 0 for s in task.subtasks]
    if len(ends) != len(task.subtasks) or ends[-1] != length:
        return f"needs {len(task.subtasks)} subtask ends, the last the demo's length {length}"
    if ends[0] + lo[0] <= 0:
        return "its first subtask is empty"
    for i in range(1, len(ends)):
        if not ends[i - 1] + hi[i - 1] < ends[i] + lo[i]:
            return (
                f"subtask {i} ends at step {ends[i - 1]} (+ up to {hi[i - 1]}), too close to the end "
                f"of subtask {i + 1} at {ends[i]}"
            )
    return None


def read_boundaries(path: Path, names: list[str], task: TaskInterface) -> dict[str, list[int]]:
    """A JSON object {demo name: [end of subtask 1, ...]} (the last subtask's end, the demo's
    length, may be left out): the user's cuts, used without offsets."""
    try:
        raw = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise DemolearnError(f"cannot be read as JSON ({exc})", 'write {"demo_0": [40], ...}', path=path) from exc
    if not isinstance(raw, dict):
        raise DemolearnError("is not a JSON object", 'write {"demo_0": [40], ...}', path=path)
    out: dict[str, list[int]] = {}
    want = len(task.subtasks)
    for name in names:
        ends = raw.get(name)
        if ends is None:
            raise DemolearnError(
                f"has no boundaries for source demo '{name}'",
                "add it, or pick the demos with --filter-key",
                path=path,
                key=name,
            )
        if not (
            isinstance(ends, list)
            and len(ends) in (want - 1, want)
            and all(isinstance(e, int) and not isinstance(e, bool) for e in ends)
        ):
            raise DemolearnError(
                f"is {ends!r}, expected {want - 1} step indices (the ends of all subtasks but the last)",
                "give a list of integers",
                path=path,
                key=name,
            )
        out[name] = list(ends)
    return out


def usable_demo(
    name: str, info: DatagenInfo, success: bool, task: TaskInterface, given: list[int] | None
) -> SourceDemo | str:
    """The demo ready for generation, or why it is left out."""
    length = int(info.target_pose.shape[0])
    if not success:
        return "the task does not succeed in it"
    ends = signal_ends(info, task, length) if given is None else given + [length] * (len(given) < len(task.subtasks))
    if isinstance(ends, str):
        return ends
    why = check_ends(ends, task, length, offsets=given is None)
    if why is not None:
        return why
    return SourceDemo(name, info, np.asarray(ends, dtype=np.int64), offsets=given is None)
