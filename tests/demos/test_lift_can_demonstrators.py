"""The Lift and Can scripted demonstrators on real robosuite envs (seeded, no mocks)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from demolearn.demos.profiles import PROFICIENT, PROFILES
from demolearn.demos.rollout import Episode, record_episode
from demolearn.demos.scripted.base import ScriptedDemonstrator
from demolearn.demos.scripted.can import CanDemonstrator
from demolearn.demos.scripted.lift import LiftDemonstrator
from demolearn.envs.robosuite_env import RobosuiteEnv


@pytest.fixture(scope="module")
def lift_env() -> Iterator[RobosuiteEnv]:
    env = RobosuiteEnv.for_task("lift")
    yield env
    env.close()


@pytest.fixture(scope="module")
def can_env() -> Iterator[RobosuiteEnv]:
    env = RobosuiteEnv.for_task("can")
    yield env
    env.close()


def _run(
    env: RobosuiteEnv,
    cls: type[ScriptedDemonstrator],
    profile: str,
    n: int,
    seed: int,
    variant: str = "success",
    max_steps: int = 500,
) -> list[Episode]:
    env.seed(seed)
    rng = np.random.default_rng(seed)
    return [record_episode(env, cls, PROFILES[profile], rng, max_steps=max_steps, variant=variant) for _ in range(n)]


def test_registered() -> None:
    from demolearn.demos.scripted.base import DEMONSTRATORS

    assert DEMONSTRATORS["lift"] is LiftDemonstrator
    assert DEMONSTRATORS["can"] is CanDemonstrator
    assert CanDemonstrator.variants == ("success", "toss")


def test_lift_proficient_succeeds(lift_env: RobosuiteEnv) -> None:
    episodes = _run(lift_env, LiftDemonstrator, PROFICIENT.operator_id, 10, seed=0)
    assert sum(ep.success for ep in episodes) >= 9
    assert all(ep.achieved == ep.success for ep in episodes)
    assert 30 <= np.mean([ep.length for ep in episodes]) <= 70  # paper PH Lift: 48 +- 6


def test_lift_worse_operator_is_slower(lift_env: RobosuiteEnv) -> None:
    proficient = _run(lift_env, LiftDemonstrator, "proficient", 3, seed=1)
    worse = _run(lift_env, LiftDemonstrator, "worse_1", 3, seed=1)
    assert np.mean([ep.length for ep in worse]) > 1.5 * np.mean([ep.length for ep in proficient])
    assert sum(ep.success for ep in worse) >= 2


def test_lift_is_reproducible(lift_env: RobosuiteEnv) -> None:
    first, second = (_run(lift_env, LiftDemonstrator, "okay_1", 1, seed=7)[0] for _ in range(2))
    np.testing.assert_array_equal(first.actions, second.actions)


def test_can_proficient_succeeds(can_env: RobosuiteEnv) -> None:
    episodes = _run(can_env, CanDemonstrator, PROFICIENT.operator_id, 6, seed=0)
    assert sum(ep.success for ep in episodes) >= 5
    assert 80 <= np.mean([ep.length for ep in episodes]) <= 170  # paper PH Can: 116 +- 14


def test_can_toss_leaves_workspace(can_env: RobosuiteEnv) -> None:
    can_env.seed(0)
    rng = np.random.default_rng(0)
    ep = record_episode(can_env, CanDemonstrator, PROFICIENT, rng, max_steps=300, variant="toss")
    assert ep.achieved and not ep.success
    assert ep.length < 300  # `finished` ended the episode early
    can_pos = can_env.sim.data.body_xpos[can_env.sim.model.body_name2id("Can_main")]
    bins = [np.asarray(can_env.env.bin1_pos), np.asarray(can_env.env.bin2_pos)]
    half = np.asarray(can_env.env.bin_size[:2]) / 2
    assert can_pos[2] < 0.7 or all(np.any(np.abs(can_pos[:2] - b[:2]) > half) for b in bins)


def rest_before_close(ep: Episode, still: float = 0.002) -> int:
    """Steps right before the first close command in which the arm was at rest with the gripper open."""
    close = int(np.argmax(ep.actions[:, -1] > 0))
    speed = np.linalg.norm(np.diff(ep.obs["robot0_eef_pos"], axis=0), axis=1)
    n = 0
    for t in range(close - 1, -1, -1):
        if speed[t] >= still or ep.actions[t, -1] > 0:
            break
        n += 1
    return n


def test_proficient_close_is_decided_by_the_state(lift_env: RobosuiteEnv, can_env: RobosuiteEnv) -> None:
    """PH closes on arrival (a state the observation shows); an MH operator settles first (history-dependent)."""
    lift = _run(lift_env, LiftDemonstrator, PROFICIENT.operator_id, 5, seed=3)
    can = _run(can_env, CanDemonstrator, PROFICIENT.operator_id, 3, seed=3)
    assert max(rest_before_close(ep) for ep in lift + can) <= 2
    human = _run(lift_env, LiftDemonstrator, "better_1", 5, seed=3)
    assert np.mean([rest_before_close(ep) for ep in human]) >= 2
    assert sum(ep.success for ep in lift) >= 4 and sum(ep.success for ep in can) >= 2
