"""One generation attempt: a new scene, the source segments moved onto it, executed.

For each subtask in order: pick a source demo (the first subtask always; later ones only with
`select_per_subtask`, else the first pick is kept, as MimicGen's default), take its segment of
target poses (the first subtask's preceded by the source's eef pose at the segment's start),
move it by the reference object's new pose relative to its pose at the segment's start in the
source (`poses.transform_segment`), join it to where the robot is (first subtask) or to the
last target (later ones) by `num_interpolation_steps` interpolated poses, and drive the arm to
each pose in turn: the action that commands it from the controller's current reference
(`ArmController.action`), plus Gaussian noise of `action_noise` (not on the joining steps),
clipped to the action range, with the segment's gripper action copied. The attempt succeeds at
the first step the task succeeds, and the demo ends there; if the last segment ends short of
success, its last target is held for up to `settle_steps` more steps.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from demolearn.demos.multiply.controller import ArmController, Kinematics
from demolearn.demos.multiply.poses import interpolate, pose_distance, transform_segment
from demolearn.demos.multiply.source import DatagenInfo, SourceDemo, StepInfo, read_step, stack_info
from demolearn.demos.multiply.tasks import Selection, SubtaskSpec, TaskInterface
from demolearn.envs.robosuite_env import SimulationError, stored_obs_keys


@dataclass(frozen=True)
class AttemptSpec:
    """What every attempt of a run shares (sent to each worker once)."""

    task: TaskInterface
    sources: tuple[SourceDemo, ...]
    seed: int
    obs_keys: tuple[str, ...]
    select_per_subtask: bool = False
    keep_failed: bool = False
    """Return the trajectory of failed attempts too (`--keep-failed`)."""
    settle_steps: int = 20
    """After the last segment, hold its last target (noise-free) for up to this many steps until
    the task succeeds: sources that end at the step they succeed leave no margin for a replay
    that lags them (not in MimicGen, whose human sources run on past success)."""


@dataclass
class Attempt:
    """What one attempt made."""

    index: int
    success: bool
    failed_subtask: int | None = None
    """Index of the subtask that failed (its signal never turned on, or the task did not succeed
    in the last); None on success."""
    why: str = ""
    """Why it failed: 'subtask', 'unstable: ...' or 'reset: ...'."""
    model_xml: str = ""
    states: np.ndarray | None = None
    actions: np.ndarray | None = None
    obs: dict[str, np.ndarray] = field(default_factory=dict)
    next_obs: dict[str, np.ndarray] = field(default_factory=dict)
    success_flags: np.ndarray | None = None
    info: DatagenInfo | None = None
    src_demo_inds: np.ndarray | None = None
    """(S,) source demo index (into `AttemptSpec.sources`) of each executed subtask."""
    src_demo_labels: np.ndarray | None = None
    """(T, 1) the source demo index of each step (MimicGen's field)."""

    def stripped(self) -> Attempt:
        """Only the outcome (a failed attempt whose trajectory is not kept)."""
        return Attempt(self.index, self.success, self.failed_subtask, self.why)


def attempt_seed(seed: int, index: int) -> int:
    return int(np.random.SeedSequence([seed, 31, index]).generate_state(1)[0])


def sample_ends(sources: tuple[SourceDemo, ...], task: TaskInterface, rng: np.random.Generator) -> np.ndarray:
    """(N, S) subtask ends of every source for this attempt: each signal-found end but the last
    plus an offset drawn uniformly from its subtask's range (MimicGen's `randomize_subtask_boundaries`)."""
    ends = np.stack([s.ends for s in sources]).copy()
    for k, spec in enumerate(task.subtasks[:-1]):
        lo, hi = spec.term_offset_range
        draw = rng.integers(lo, hi + 1, size=len(sources))
        ends[:, k] += np.where([s.offsets for s in sources], draw, 0)
    return ends


def select_source(
    spec: SubtaskSpec,
    sources: tuple[SourceDemo, ...],
    starts: np.ndarray,
    obj_now: np.ndarray | None,
    rng: np.random.Generator,
) -> int:
    """Index of the source demo whose segment this subtask replays."""
    if spec.selection is Selection.RANDOM or spec.object_ref is None or obj_now is None:
        return int(rng.integers(len(sources)))
    src = np.stack([s.info.object_poses[spec.object_ref][int(i)] for s, i in zip(sources, starts, strict=True)])
    pos, rot = pose_distance(src, obj_now)
    nearest = np.argsort(pos + rot, kind="stable")[: min(spec.nn_k, len(sources))]
    return int(nearest[rng.integers(len(nearest))])


def segment_waypoints(
    spec: SubtaskSpec,
    source: SourceDemo,
    start: int,
    end: int,
    first: bool,
    origin: np.ndarray,
    obj_now: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(poses (W, 4, 4), gripper actions (W, G), noise scale (W,)) of one subtask's execution."""
    info = source.info
    poses = info.target_pose[start:end]
    grip = info.gripper_action[start:end]
    if first:  # start from where the source robot was, not from its first target
        poses = np.concatenate([info.eef_pose[start : start + 1], poses])
        grip = np.concatenate([grip[:1], grip])
    if spec.object_ref is not None and obj_now is not None:
        poses = transform_segment(poses, info.object_poses[spec.object_ref][start], obj_now)
    n = spec.num_interpolation_steps
    joins = interpolate(origin, poses[0], n)
    return (
        np.concatenate([joins, poses]),
        np.concatenate([np.repeat(grip[:1], n, axis=0), grip]),
        np.concatenate([np.zeros(n), np.full(len(poses), spec.action_noise)]),
    )


@dataclass
class _Trace:
    """What an attempt has recorded so far."""

    frames: list[dict[str, np.ndarray]]
    states: list[np.ndarray] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)
    flags: list[bool] = field(default_factory=list)
    steps: list[StepInfo] = field(default_factory=list)
    labels: list[int] = field(default_factory=list)


class AttemptRunner:
    """Runs attempts in one env (a worker's)."""

    def __init__(self, env: Any, spec: AttemptSpec) -> None:
        self.env, self.spec = env, spec
        self.arm = ArmController.of(env)
        self.kin = Kinematics()
        obs = env.get_observation()
        self.keys = tuple(k for k in spec.obs_keys if k in obs) if spec.obs_keys else stored_obs_keys(obs)
        """The observation keys written: the source's (those this env makes), else robomimic's stored ones."""

    def _execute(
        self, waypoints: tuple[np.ndarray, np.ndarray, np.ndarray], trace: _Trace, src: int, rng: np.random.Generator
    ) -> tuple[bool, set[str]]:
        """Drive the arm through the waypoints; (task succeeded, signals seen on)."""
        env, arm, kin, keys = self.env, self.arm, self.kin, self.keys
        seen: set[str] = set()
        for pose, grip, noise in zip(*waypoints, strict=True):
            kin.update(env.sim)
            ref = arm.reference(env, kin)
            a = arm.action(pose, ref, arm.frame(kin)) + noise * rng.standard_normal(6)
            action = np.zeros(env.action_dim)
            action[arm.arm] = np.clip(a, arm.in_min, arm.in_max)
            action[arm.gripper] = grip
            step = read_step(env, kin, arm, self.spec.task, action)
            seen.update(k for k, on in step.signals.items() if on)
            trace.states.append(env.get_state())
            obs, _, success, _ = env.step(action)
            trace.actions.append(action)
            trace.steps.append(step)
            trace.labels.append(src)
            trace.flags.append(bool(success))
            trace.frames.append({k: obs[k] for k in keys})
            if success:
                return True, seen
        return False, seen

    def run(self, index: int) -> Attempt:
        """Attempt `index` (its seeds: the run seed and `index`; nothing else)."""
        env, spec, task = self.env, self.spec, self.spec.task
        env_seed, own_seed = np.random.SeedSequence([spec.seed, 31, index]).spawn(2)
        env.seed(int(env_seed.generate_state(1)[0]))
        rng = np.random.default_rng(own_seed)
        try:
            env.reset()
            xml = env.model_xml()
            obs = env.reset_to(env.get_state(), xml)  # record from the state a replay restores
        except SimulationError as exc:
            return Attempt(index, False, 0, f"reset: {exc}")
        ends = sample_ends(spec.sources, task, rng)
        starts = np.concatenate([np.zeros((len(ends), 1), dtype=ends.dtype), ends[:, :-1]], axis=1)
        trace = _Trace(frames=[{k: obs[k] for k in self.keys}])
        src, last, failed, done = 0, np.eye(4), None, False
        used: list[int] = []
        for k, sub in enumerate(task.subtasks):
            self.kin.update(env.sim)
            obj = self.kin.body(task.objects(env.env)[sub.object_ref]) if sub.object_ref is not None else None
            if k == 0 or spec.select_per_subtask:
                src = select_source(sub, spec.sources, starts[:, k], obj, rng)
            origin = self.kin.site(self.arm.ref_site) if k == 0 else last
            waypoints = segment_waypoints(
                sub, spec.sources[src], int(starts[src, k]), int(ends[src, k]), k == 0, origin, obj
            )
            try:
                done, seen = self._execute(waypoints, trace, src, rng)
            except SimulationError as exc:
                return self._result(index, trace, xml, used + [src], False, k, f"unstable: {exc}")
            used.append(src)
            last = waypoints[0][-1]
            if not done and k == len(task.subtasks) - 1 and spec.settle_steps:
                hold = (
                    np.repeat(last[None], spec.settle_steps, axis=0),
                    np.repeat(waypoints[1][-1:], spec.settle_steps, axis=0),
                    np.zeros(spec.settle_steps),
                )
                try:
                    done, _ = self._execute(hold, trace, src, rng)
                except SimulationError as exc:
                    return self._result(index, trace, xml, used, False, k, f"unstable: {exc}")
            if done:
                break
            if failed is None and sub.term_signal is not None and sub.term_signal not in seen:
                failed = k
        failed = None if done else (failed if failed is not None else len(task.subtasks) - 1)
        return self._result(index, trace, xml, used, done, failed, "" if done else "subtask")

    def _result(
        self, index: int, trace: _Trace, xml: str, used: list[int], success: bool, failed: int | None, why: str
    ) -> Attempt:
        out = Attempt(index, success, failed, why)
        if not (success or self.spec.keep_failed) or not trace.actions:
            return out
        frames = {k: np.stack([f[k] for f in trace.frames]) for k in trace.frames[0]}
        out.model_xml = xml
        out.states = np.asarray(trace.states)
        out.actions = np.asarray(trace.actions)
        out.obs = {k: v[:-1] for k, v in frames.items()}
        out.next_obs = {k: v[1:] for k, v in frames.items()}
        out.success_flags = np.asarray(trace.flags, dtype=bool)
        out.info = stack_info(trace.steps)
        out.src_demo_inds = np.asarray(used, dtype=np.int64)
        out.src_demo_labels = np.asarray(trace.labels, dtype=np.int64)[:, None]
        return out
