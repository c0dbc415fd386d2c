"""The Transport (TwoArmTransport) scripted demonstrator on a real robosuite env (seeded, no mocks)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from demolearn.demos.profiles import PROFICIENT, PROFILES
from demolearn.demos.rollout import Episode, record_episode
from demolearn.demos.scripted.base import DEMONSTRATORS, get_demonstrator
from demolearn.demos.scripted.transport import TransportDemonstrator
from demolearn.envs.robosuite_env import RobosuiteEnv
from demolearn.envs.tasks import get_task


@pytest.fixture(scope="module")
def transport_env() -> Iterator[RobosuiteEnv]:
    env = RobosuiteEnv.for_task("transport")
    yield env
    env.close()


def _run(env: RobosuiteEnv, profile: str, seeds: range, max_steps: int) -> list[Episode]:
    """One episode per initial-state seed; the demonstrator's randomness is seeded too."""
    episodes = []
    for seed in seeds:
        env.seed(seed)
        episodes.append(
            record_episode(
                env, TransportDemonstrator, PROFILES[profile], np.random.default_rng(1000 + seed), max_steps=max_steps
            )
        )
    return episodes


def test_registered() -> None:
    assert get_demonstrator("transport") is TransportDemonstrator
    assert DEMONSTRATORS["transport"].variants == ("success",)


@pytest.mark.slow
def test_proficient_succeeds_at_paper_length(transport_env: RobosuiteEnv) -> None:
    horizon = get_task("transport").horizon("ph")
    episodes = _run(transport_env, PROFICIENT.operator_id, range(5), max_steps=horizon)
    assert sum(ep.success for ep in episodes) >= 4
    assert all(ep.achieved == ep.success for ep in episodes)
    assert all(ep.actions.shape[1] == 14 for ep in episodes)
    lengths = [ep.length for ep in episodes if ep.success]
    assert 380 <= np.mean(lengths) <= 560  # paper PH Transport: about 470 +- 40
    assert max(lengths) < horizon
    # the episode ends as soon as the hammer and the trash are both in their bins
    assert all(ep.success_flags[-1] for ep in episodes if ep.success)
