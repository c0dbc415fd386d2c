"""Operator profiles: what makes human demonstrations hard (paper section 2, C1-C2), as data.

A profile is applied in two places. Task demonstrators read the task-level fields (`speed`,
`miss_grasp_prob`, `hesitation_prob`, `strategy_spread`, `precision`) to shape *what* they do;
`OperatorFilter` applies the action-level, non-Markovian fields (`action_noise`, `lag_steps`,
`persistence`, pauses) to *how* the commands reach the robot, identically for every task.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace
from enum import Enum

import numpy as np


class Tier(str, Enum):
    """Operator skill tier, named as robomimic's filter keys name them."""

    BETTER = "better"
    OKAY = "okay"
    WORSE = "worse"


@dataclass(frozen=True)
class OperatorProfile:
    """One simulated teleoperator."""

    operator_id: str
    """Stable id recorded with every demo (e.g. `better_1`)."""
    tier: Tier
    """Skill tier."""
    speed: float = 1.0
    """Fraction of the demonstrator's full translation speed (worse operators are slower)."""
    action_noise: float = 0.0
    """Std of Gaussian noise added to the arm part of each action (action units)."""
    lag_steps: int = 0
    """Reaction lag: the robot receives the command issued this many steps earlier."""
    persistence: float = 0.0
    """Probability of repeating the previous command instead of the new one (sticky input)."""
    pause_prob: float = 0.0
    """Per-step probability of starting a pause (zero arm motion, gripper held)."""
    pause_steps: tuple[int, int] = (0, 0)
    """Inclusive range of a pause's length in steps."""
    hesitation_prob: float = 0.0
    """Per-phase probability that the demonstrator backs off and re-approaches a waypoint."""
    miss_grasp_prob: float = 0.0
    """Probability that a grasp is attempted off-target, fails, and is retried (re-grasp)."""
    strategy_spread: float = 0.0
    """0: always the same strategy; 1: approach direction, grasp point and sub-task order vary."""
    precision: float = 1.0
    """Scales the demonstrator's alignment tolerances (>1: sloppier, more corrections)."""
    grasp_offset: float = 0.0
    """Std (metres) of a horizontal, zero-mean error in each grasp attempt's aim point."""
    release_prob: float = 0.0
    """Per grasp attempt: probability of letting the object go while lifting or carrying it."""
    settle_before_grasp: bool = True
    """Wait, gripper open, until the arm has come to rest over the grasp point before closing. The
    wait is a decision on the last few steps' motion, which one observation does not show: in the
    resting state the recorded command is "stay open" for several steps, then "close" (a
    non-Markovian choice, like a human's pause). False: close as soon as the grasp point is
    reached, a decision the current state determines (a proficient operator; an RL policy)."""

    def __post_init__(self) -> None:
        if not 0.05 <= self.speed <= 1.5:
            raise ValueError(f"OperatorProfile.speed={self.speed}: use a value in [0.05, 1.5]")
        for name in (
            "persistence",
            "pause_prob",
            "hesitation_prob",
            "miss_grasp_prob",
            "strategy_spread",
            "release_prob",
        ):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"OperatorProfile.{name}={value}: use a probability in [0, 1]")
        if self.lag_steps < 0 or self.pause_steps[0] > self.pause_steps[1]:
            raise ValueError("OperatorProfile: lag_steps must be >= 0 and pause_steps a (low, high) range")
        if self.grasp_offset < 0:
            raise ValueError(f"OperatorProfile.grasp_offset={self.grasp_offset}: use a std >= 0 (metres)")

    def moderated(self, k: float) -> OperatorProfile:
        """This operator with every deficit scaled by `k` (1: unchanged; 0: no slowness or noise).

        Speed, noise, lag, sticky input, pauses, hesitations, missed grasps, grasp offsets, early
        releases and sloppiness are scaled toward a flawless operator; the strategy spread
        (multimodality) is kept.
        """
        if not 0.0 <= k <= 1.0:
            raise ValueError(f"OperatorProfile.moderated(k={k}): use k in [0, 1]")
        return replace(
            self,
            speed=1.0 - (1.0 - self.speed) * k,
            action_noise=self.action_noise * k,
            lag_steps=round(self.lag_steps * k),
            persistence=self.persistence * k,
            pause_prob=self.pause_prob * k,
            hesitation_prob=self.hesitation_prob * k,
            miss_grasp_prob=self.miss_grasp_prob * k,
            precision=1.0 + (self.precision - 1.0) * k,
            grasp_offset=self.grasp_offset * k,
            release_prob=self.release_prob * k,
        )


PROFICIENT = OperatorProfile(
    "proficient", Tier.BETTER, speed=1.0, action_noise=0.02, persistence=0.05, settle_before_grasp=False
)
"""The single experienced operator of the PH datasets."""

MULTI_HUMAN: tuple[OperatorProfile, ...] = (
    OperatorProfile(
        "better_1",
        Tier.BETTER,
        speed=0.85,
        action_noise=0.03,
        lag_steps=0,
        persistence=0.10,
        pause_prob=0.005,
        pause_steps=(2, 6),
        hesitation_prob=0.10,
        miss_grasp_prob=0.05,
        strategy_spread=0.3,
        precision=1.0,
    ),
    OperatorProfile(
        "better_2",
        Tier.BETTER,
        speed=0.80,
        action_noise=0.04,
        lag_steps=1,
        persistence=0.10,
        pause_prob=0.008,
        pause_steps=(2, 8),
        hesitation_prob=0.15,
        miss_grasp_prob=0.08,
        strategy_spread=0.4,
        precision=1.1,
    ),
    OperatorProfile(
        "okay_1",
        Tier.OKAY,
        speed=0.65,
        action_noise=0.06,
        lag_steps=1,
        persistence=0.20,
        pause_prob=0.012,
        pause_steps=(3, 10),
        hesitation_prob=0.25,
        miss_grasp_prob=0.15,
        strategy_spread=0.6,
        precision=1.3,
    ),
    OperatorProfile(
        "okay_2",
        Tier.OKAY,
        speed=0.60,
        action_noise=0.07,
        lag_steps=2,
        persistence=0.25,
        pause_prob=0.015,
        pause_steps=(3, 12),
        hesitation_prob=0.30,
        miss_grasp_prob=0.18,
        strategy_spread=0.7,
        precision=1.4,
    ),
    OperatorProfile(
        "worse_1",
        Tier.WORSE,
        speed=0.42,
        action_noise=0.10,
        lag_steps=2,
        persistence=0.35,
        pause_prob=0.025,
        pause_steps=(4, 18),
        hesitation_prob=0.45,
        miss_grasp_prob=0.30,
        strategy_spread=1.0,
        precision=1.7,
    ),
    OperatorProfile(
        "worse_2",
        Tier.WORSE,
        speed=0.38,
        action_noise=0.12,
        lag_steps=3,
        persistence=0.40,
        pause_prob=0.030,
        pause_steps=(4, 20),
        hesitation_prob=0.50,
        miss_grasp_prob=0.35,
        strategy_spread=1.0,
        precision=1.8,
    ),
)
"""The six MH operators, two per tier (paper section 3.2)."""

MACHINE = OperatorProfile("machine", Tier.BETTER, speed=1.0, settle_before_grasp=False)
"""The MG datasets' policies: no human input artefacts. Each MG checkpoint is this profile with
its skill's plan errors (`demos.mg.CheckpointModel`), plus Gaussian action noise."""

PROFILES: dict[str, OperatorProfile] = {p.operator_id: p for p in (PROFICIENT, MACHINE, *MULTI_HUMAN)}

TASK_TIER_SCALE: dict[str, dict[Tier, float]] = {
    "square": {Tier.OKAY: 0.92, Tier.WORSE: 0.75},
    "transport": {Tier.OKAY: 0.6, Tier.WORSE: 0.4},
}
"""Per task and tier, how much of a profile's deficit applies (`OperatorProfile.moderated`).

The profiles' deficits compound on long, precise tasks: unmoderated, the worse tier took 3.2x
the better tier's time on Square (580 vs 182 steps) and the worse-worse pair 3.2x the
better-better pair's on Transport (1690 vs 525), where the paper's operators took 1.9x and 1.7x
(appendix, trajectory lengths). These factors, fitted on 8 (Square) and 3 (Transport) probe
demos per setting, bring the tiers' mean lengths to the paper's; Lift and Can need none.
"""


def profile_for(operator_id: str, task: str) -> OperatorProfile:
    """The profile of `operator_id` as it demonstrates `task` (calibrated per task and tier)."""
    profile = PROFILES[operator_id]
    k = TASK_TIER_SCALE.get(task, {}).get(profile.tier, 1.0)
    return profile if k == 1.0 else profile.moderated(k)


class OperatorFilter:
    """Applies a profile's action-level effects: noise, reaction lag, sticky input, pauses.

    The arm part of the action (all but the gripper entries) is perturbed; the gripper command
    is only delayed and held, never noised, as a human's button press is binary.
    """

    def __init__(self, profile: OperatorProfile, rng: np.random.Generator, gripper_dims: tuple[int, ...]):
        self.profile = profile
        self.rng = rng
        self.gripper_dims = gripper_dims
        self._queue: deque[np.ndarray] = deque()
        self._intent: np.ndarray | None = None
        """The last command the operator meant (before noise): what sticky input repeats."""
        self._grip: np.ndarray | None = None
        """The last gripper command sent: what a pause holds."""
        self._pause_left = 0

    def __call__(self, command: np.ndarray) -> np.ndarray:
        p = self.profile
        grip = list(self.gripper_dims)
        self._queue.append(np.array(command, dtype=np.float64))
        if len(self._queue) > p.lag_steps:
            intent = self._queue.popleft()
        else:  # not reacting yet: arm still, gripper as commanded
            intent = np.zeros_like(self._queue[0])
            intent[grip] = command[grip]
        if self._intent is not None and self.rng.random() < p.persistence:
            intent = self._intent  # sticky input: the previous command once more
        self._intent = intent
        if self._pause_left == 0 and self.rng.random() < p.pause_prob:
            self._pause_left = int(self.rng.integers(p.pause_steps[0], p.pause_steps[1] + 1))
        action = intent.copy()
        if self._pause_left > 0:  # hands off the arm, gripper held as it was
            self._pause_left -= 1
            action[:] = 0.0
            action[grip] = self._grip if self._grip is not None else intent[grip]
        elif p.action_noise > 0:
            arm = np.ones(action.shape[0], dtype=bool)
            arm[grip] = False
            action[arm] += self.rng.normal(0.0, p.action_noise, size=int(arm.sum()))
        action = np.clip(action, -1.0, 1.0)
        self._grip = action[grip].copy()
        return action
