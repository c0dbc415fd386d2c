"""MG "checkpoints": graded stochastic policies that stand in for the paper's SAC checkpoints.

The paper's MG datasets (appendix B) are rollouts of Soft Actor-Critic checkpoints saved every
600k environment steps while training on dense reward: 5 checkpoints for Lift, 13 for Can, 300
fixed-length rollouts of 150 steps from each (Lift 225k transitions, Can 585k). "Most checkpoints
achieved 0% average task success rate but the last few checkpoints reached ~70-80%." A SAC policy
samples each action from a squashed Gaussian around its mean, so the actions recorded near a state
are roughly unimodal around what that checkpoint means to do; a checkpoint's skill shows both in
how wide that Gaussian is and in what the mean does (how fast, how well it aims, whether it holds on).

We do not train SAC. A checkpoint of skill s in [0, 1] is the task's scripted demonstrator run as
such a policy:

    a_t   = clip(mu_t + eps_t, -1, 1)
    eps_t = rho * eps_{t-1} + sqrt(1 - rho^2) * sigma(s) * z_t,    z_t ~ N(0, I)  (every dimension)

- `mu_t` is the demonstrator's action under the checkpoint's plan: an `OperatorProfile` with
  speed v(s), a horizontal aim-point error of std d(s) per grasp attempt, and a per-attempt
  early-release probability p_rel(s). Plan errors are drawn per grasp attempt, so they are
  episode-level events (a grasp off-centre or beside the object, detected and retried; an object
  let go soon after lifting, then grasped again), not per-step noise.
- Plan errors are zero-mean or state-local on purpose. The profile's deliberate misses
  (`miss_grasp_prob`: always beside on one side of the fingers, or above the object) would shift
  the mean action near the object by (miss rate x 5-6 cm) and teach "close here" at states that
  good checkpoints pass through open; a SAC policy's mean does not carry such a fixed offset
  across checkpoints, so the MG checkpoints never use them.
- `eps_t` is Gaussian per dimension (gripper included: SAC's gripper output is continuous and
  robosuite closes on its sign), with marginal std sigma(s) and a light lag-one correlation rho
  (an AR(1) process; rho = 0 would be SAC's independent samples). It is unimodal around `mu_t`;
  only the clip to the action box (SAC's tanh) bends its tails near +-1.
- sigma falls geometrically with skill, sigma(s) = sigma_0 (sigma_1 / sigma_0)^s, as SAC's learned
  std shrinks over training; the plan parameters move linearly from their skill-0 to their skill-1
  values (`Ramp`).

Checkpoint skills per task (`MG_TASKS`) were calibrated so that each checkpoint's success rate
follows the paper's description (`MGTask.target_success`); docs/datasets.md has the measurements.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from demolearn.demos.profiles import MACHINE, OperatorProfile

MG_LENGTH = 150
"""Steps of every MG rollout (the paper's SAC episodes and its MG datasets are 150 steps long)."""
MG_MODEL_VERSION = 2
"""Bump when the checkpoint model or table changes what an MG recipe makes (enters study recipe
hashes, `study.datasets.DatasetRecipe`; 1 was the random-motion bursts)."""


@dataclass(frozen=True)
class Ramp:
    """A parameter that moves from `at_0` (skill 0) to `at_1` (skill 1)."""

    at_0: float
    """Value at skill 0 (the first, untrained checkpoint)."""
    at_1: float
    """Value at skill 1."""
    geometric: bool = False
    """Interpolate the logarithm (for scales that shrink by a factor, such as a policy's std)."""

    def __call__(self, skill: float) -> float:
        if self.geometric:
            return self.at_0 * math.exp(skill * math.log(self.at_1 / self.at_0))
        return self.at_0 + (self.at_1 - self.at_0) * skill


@dataclass(frozen=True)
class CheckpointModel:
    """How a checkpoint of skill s acts: its action noise and its plan errors (see the module doc)."""

    noise_std: Ramp
    """sigma(s): marginal std of the Gaussian action noise, every dimension (action units)."""
    noise_corr: float
    """rho: lag-one correlation of the noise between consecutive steps (0: independent)."""
    speed: Ramp
    """v(s): fraction of the demonstrator's speed (an undertrained policy's mean moves less)."""
    grasp_offset: Ramp
    """d(s): std (metres) of the zero-mean horizontal error of each attempt's aim point."""
    release_prob: Ramp
    """p_rel(s): per grasp attempt, probability of letting the object go soon after lifting it."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.noise_corr < 1.0:
            raise ValueError(f"CheckpointModel.noise_corr={self.noise_corr}: use a value in [0, 1)")
        if min(self.noise_std.at_0, self.noise_std.at_1) <= 0:
            raise ValueError("CheckpointModel.noise_std: use positive stds (a geometric ramp)")

    def policy(self, skill: float, index: int) -> CheckpointPolicy:
        """The checkpoint of this skill (`index`: its place in the saving order)."""
        if not 0.0 <= skill <= 1.0:
            raise ValueError(f"skill={skill}: use a value in [0, 1]")
        profile = replace(
            MACHINE,
            speed=self.speed(skill),
            grasp_offset=self.grasp_offset(skill),
            release_prob=self.release_prob(skill),
        )
        return CheckpointPolicy(index, skill, profile, self.noise_std(skill), self.noise_corr)


@dataclass(frozen=True)
class CheckpointPolicy:
    """One MG checkpoint: the plan its demonstrator follows and the noise on its actions."""

    index: int
    """Place in the saving order (0: the first checkpoint)."""
    skill: float
    """Skill in [0, 1]."""
    profile: OperatorProfile
    """Plan-level behaviour: speed, aim errors, early releases."""
    noise_std: float
    """sigma: marginal std of the action noise."""
    noise_corr: float
    """rho: lag-one correlation of the action noise."""

    def sampler(self, rng: np.random.Generator, action_dim: int) -> ActionSampler:
        """A fresh noise process for one rollout."""
        return ActionSampler(self.noise_std, self.noise_corr, rng, action_dim)


class ActionSampler:
    """Samples a_t = clip(mu_t + eps_t, -1, 1) with AR(1) Gaussian eps (stationary from step 0)."""

    def __init__(self, std: float, corr: float, rng: np.random.Generator, action_dim: int) -> None:
        self.std, self.corr, self.rng, self.dim = std, corr, rng, action_dim
        self._eps: np.ndarray | None = None

    def __call__(self, mean: np.ndarray) -> np.ndarray:
        z = self.rng.normal(0.0, self.std, self.dim)
        if self._eps is None:
            self._eps = z
        else:
            self._eps = self.corr * self._eps + math.sqrt(1.0 - self.corr**2) * z
        return np.clip(np.asarray(mean, dtype=np.float64) + self._eps, -1.0, 1.0)


@dataclass(frozen=True)
class MGTask:
    """One task's MG dataset: its checkpoints and the success each should have."""

    skills: tuple[float, ...]
    """Skill of each saved checkpoint, in saving order (calibrated against `target_success`)."""
    target_success: tuple[float, ...]
    """Our reading of the paper per checkpoint: most 0%, the last few ~70-80% (appendix B)."""
    model: CheckpointModel
    """How skill turns into noise and plan errors."""

    def __post_init__(self) -> None:
        if len(self.skills) != len(self.target_success) or list(self.skills) != sorted(self.skills):
            raise ValueError("MGTask: give one target per checkpoint, skills in increasing order")

    @property
    def target_mix(self) -> float:
        """Fraction of successful rollouts in a dataset with equally many rollouts per checkpoint."""
        return float(np.mean(self.target_success))

    def checkpoint(self, index: int) -> CheckpointPolicy:
        return self.model.policy(self.skills[index], index)


_MODEL = CheckpointModel(
    noise_std=Ramp(0.6, 0.05, geometric=True),
    noise_corr=0.3,
    speed=Ramp(0.5, 1.0),
    grasp_offset=Ramp(0.03, 0.0),
    release_prob=Ramp(0.6, 0.0),
)

MG_TASKS: dict[str, MGTask] = {
    "lift": MGTask(skills=(0.0, 0.03, 0.08, 0.55, 0.62), target_success=(0.0, 0.0, 0.0, 0.7, 0.8), model=_MODEL),
    "can": MGTask(
        skills=(0.0, 0.07, 0.14, 0.21, 0.28, 0.35, 0.42, 0.49, 0.56, 0.68, 0.73, 0.76, 0.8),
        target_success=(0.0,) * 9 + (0.4, 0.7, 0.75, 0.8),
        model=_MODEL,
    ),
}
"""Lift: 5 checkpoints, Can: 13, as in the paper. Targets: Lift 30%, Can 20% successful rollouts."""
