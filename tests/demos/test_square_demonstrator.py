"""The Square (NutAssemblySquare) scripted demonstrator on a real robosuite env (seeded, no mocks)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from demolearn.demos.profiles import PROFICIENT, PROFILES, OperatorProfile, profile_for
from demolearn.demos.rollout import Episode, record_episode
from demolearn.demos.scripted.base import DEMONSTRATORS, get_demonstrator
from demolearn.demos.scripted.square import SquareDemonstrator
from demolearn.envs.robosuite_env import RobosuiteEnv


@pytest.fixture(scope="module")
def square_env() -> Iterator[RobosuiteEnv]:
    env = RobosuiteEnv.for_task("square")
    yield env
    env.close()


def _run(env: RobosuiteEnv, profile: str | OperatorProfile, seeds: range, max_steps: int = 800) -> list[Episode]:
    """One episode per initial-state seed; an operator id runs as `generate` calibrates it for Square."""
    demonstrator = profile_for(profile, "square") if isinstance(profile, str) else profile
    episodes = []
    for seed in seeds:
        env.seed(seed)
        episodes.append(
            record_episode(
                env, SquareDemonstrator, demonstrator, np.random.default_rng(1000 + seed), max_steps=max_steps
            )
        )
    return episodes


def test_registered() -> None:
    assert get_demonstrator("square") is SquareDemonstrator
    assert DEMONSTRATORS["square"].variants == ("success",)


def test_proficient_succeeds_at_paper_length(square_env: RobosuiteEnv) -> None:
    episodes = _run(square_env, PROFICIENT.operator_id, range(10))
    assert sum(ep.success for ep in episodes) >= 9
    assert all(ep.achieved == ep.success for ep in episodes)
    lengths = [ep.length for ep in episodes if ep.success]
    assert 120 <= np.mean(lengths) <= 185  # paper PH Square: 151 +- 20
    # the nut ends on peg1, released or about to be
    assert all(ep.success_flags[-1] for ep in episodes if ep.success)


def test_calibration_brings_the_worse_operator_to_the_papers_margin(square_env: RobosuiteEnv) -> None:
    seeds = range(20, 22)
    proficient = np.mean([ep.length for ep in _run(square_env, PROFICIENT.operator_id, seeds)])
    calibrated = _run(square_env, "worse_1", seeds)
    uncalibrated = _run(square_env, PROFILES["worse_1"], seeds)  # the shared profile, unmoderated
    assert all(ep.success for ep in calibrated)
    # paper: MH-worse 357 vs PH 151 steps (2.4x); measured here 357 vs 156 (2.3x)
    assert 1.8 < np.mean([ep.length for ep in calibrated]) / proficient < 2.8
    # the unmoderated profile is what made Square's worse tier too slow (800 and 517 steps here)
    assert np.mean([ep.length for ep in uncalibrated]) > 1.4 * np.mean([ep.length for ep in calibrated])
