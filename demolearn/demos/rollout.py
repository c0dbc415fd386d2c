"""Run one scripted demonstration and record it in the form the dataset writer stores."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from demolearn.demos.mg import CheckpointPolicy
from demolearn.demos.profiles import OperatorFilter, OperatorProfile
from demolearn.demos.scripted.base import ScriptedDemonstrator, gripper_dims
from demolearn.envs.robosuite_env import Obs, RobosuiteEnv


@dataclass
class Episode:
    """One recorded trajectory: `states[t]` is the state in which `actions[t]` was taken."""

    model_xml: str
    states: np.ndarray
    actions: np.ndarray
    obs: dict[str, np.ndarray]
    next_obs: dict[str, np.ndarray]
    success_flags: np.ndarray
    """success_flags[t]: task solved in the state reached by actions[t]."""
    success: bool
    """The task was solved at some step."""
    achieved: bool
    """The episode shows what was asked of it (success, or e.g. a toss for Can-Paired)."""
    operator_id: str
    tier: str
    variant: str = "success"
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    """Extra per-step arrays stored beside rewards (e.g. `dense_rewards` for MG)."""

    @property
    def length(self) -> int:
        return int(self.actions.shape[0])


def _stack(frames: list[Obs]) -> dict[str, np.ndarray]:
    return {k: np.stack([f[k] for f in frames]) for k in frames[0]}


def record_episode(
    env: RobosuiteEnv,
    demonstrator_cls: type[ScriptedDemonstrator],
    profile: OperatorProfile,
    rng: np.random.Generator,
    *,
    max_steps: int,
    variant: str = "success",
    extra_steps_after_success: int = 0,
    fixed_length: int | None = None,
    obs_keys: tuple[str, ...] | None = None,
    demo_kwargs: dict[str, Any] | None = None,
    checkpoint: CheckpointPolicy | None = None,
) -> Episode:
    """Reset, run the demonstrator through the operator filter, record every transition.

    The episode ends `extra_steps_after_success` steps after the task is first solved, when the
    demonstrator gives up, or at `max_steps`; with `fixed_length` it always runs that many steps.
    With an MG `checkpoint` (whose `profile` must be the one given), each action is sampled
    around the demonstrator's by the checkpoint's Gaussian noise (`demos.mg`).
    """
    if checkpoint is not None and checkpoint.profile != profile:
        raise ValueError("record_episode: pass the checkpoint's own profile (checkpoint.profile)")
    obs = env.reset()
    model_xml = env.model_xml()
    # Record from the canonical restored state so that the stored first state replays exactly.
    obs = env.reset_to(env.get_state(), model_xml)
    demo = demonstrator_cls(env, profile, rng, variant, **(demo_kwargs or {}))
    grip = gripper_dims(env.action_dim // 7)
    operator = OperatorFilter(profile, rng, grip)
    sample = checkpoint.sampler(rng, env.action_dim) if checkpoint is not None else None
    keep = obs_keys or tuple(obs)
    states, actions, flags, frames = [], [], [], [{k: obs[k] for k in keep}]
    dense: list[float] = []
    solved_at: int | None = None
    limit = fixed_length or max_steps
    for t in range(limit):
        states.append(env.get_state())
        action = operator(demo.act(obs))
        if sample is not None:
            action = sample(action)
        obs, _, success, _ = env.step(action)
        actions.append(action)
        flags.append(success)
        if fixed_length is not None:
            dense.append(env.dense_reward())
        frames.append({k: obs[k] for k in keep})
        if success and solved_at is None:
            solved_at = t
        if fixed_length is None:
            if solved_at is not None and t - solved_at >= extra_steps_after_success:
                break
            if demo.gave_up() or demo.finished():
                break
    all_obs = _stack(frames)
    return Episode(
        model_xml=model_xml,
        states=np.asarray(states),
        actions=np.asarray(actions, dtype=np.float64),
        obs={k: v[:-1] for k, v in all_obs.items()},
        next_obs={k: v[1:] for k, v in all_obs.items()},
        success_flags=np.asarray(flags, dtype=bool),
        success=solved_at is not None,
        achieved=demo.achieved(solved_at is not None),
        operator_id=profile.operator_id,
        tier=profile.tier.value,
        variant=variant,
        extra={"dense_rewards": np.asarray(dense)} if fixed_length is not None else {},
    )
