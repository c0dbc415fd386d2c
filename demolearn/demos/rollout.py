"""Run one scripted demonstration and record it in the form the dataset writer stores."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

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


class Exploration:
    """Degrades a competent controller into a policy of lower skill (for MG datasets).

    With `skill` s < 1, each step starts, with probability (1 - s) / 4, a burst of 2-10 steps of
    a uniformly random arm motion (the gripper keeps its command), and Gaussian noise of std
    0.3 (1 - s) is added to the arm part of the rest: a stand-in for the paper's SAC checkpoints of
    increasing skill, which fail by wandering, missing grasps and running out of time rather than
    by opening the hand at random. s = 1 leaves actions unchanged.
    """

    def __init__(self, skill: float, rng: np.random.Generator, action_dim: int,
                 gripper: tuple[int, ...] = ()) -> None:
        if not 0.0 <= skill <= 1.0:
            raise ValueError(f"skill={skill}: use a value in [0, 1]")
        self.skill, self.rng, self.dim = skill, rng, action_dim
        self.arm = np.ones(action_dim, dtype=bool)
        self.arm[list(gripper)] = False
        self._burst = 0
        self._random = np.zeros(action_dim)

    def __call__(self, action: np.ndarray) -> np.ndarray:
        if self.skill >= 1.0:
            return action
        if self._burst == 0 and self.rng.random() < (1.0 - self.skill) / 4:
            self._burst = int(self.rng.integers(2, 11))
            self._random = self.rng.uniform(-1.0, 1.0, self.dim)
        out = np.array(action, dtype=np.float64)
        if self._burst > 0:
            self._burst -= 1
            out[self.arm] = self._random[self.arm]
            return out
        out[self.arm] += self.rng.normal(0.0, 0.3 * (1.0 - self.skill), int(self.arm.sum()))
        return np.clip(out, -1.0, 1.0)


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
    skill: float = 1.0,
) -> Episode:
    """Reset, run the demonstrator through the operator filter, record every transition.

    The episode ends `extra_steps_after_success` steps after the task is first solved, when the
    demonstrator gives up, or at `max_steps`; with `fixed_length` it always runs that many steps.
    """
    obs = env.reset()
    model_xml = env.model_xml()
    # Record from the canonical restored state so that the stored first state replays exactly.
    obs = env.reset_to(env.get_state(), model_xml)
    demo = demonstrator_cls(env, profile, rng, variant, **(demo_kwargs or {}))
    grip = gripper_dims(env.action_dim // 7)
    operator = OperatorFilter(profile, rng, grip)
    explore = Exploration(skill, rng, env.action_dim, grip)
    keep = obs_keys or tuple(obs)
    states, actions, flags, frames = [], [], [], [{k: obs[k] for k in keep}]
    dense: list[float] = []
    solved_at: int | None = None
    limit = fixed_length or max_steps
    for t in range(limit):
        states.append(env.get_state())
        action = explore(operator(demo.act(obs)))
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
