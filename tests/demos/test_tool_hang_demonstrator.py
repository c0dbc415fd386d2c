"""The scripted Tool Hang demonstrator solves the real robosuite task through the operator filter."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace

import numpy as np
import pytest

from demolearn.demos.profiles import PROFICIENT
from demolearn.demos.rollout import record_episode
from demolearn.demos.scripted.base import get_demonstrator
from demolearn.demos.scripted.tool_hang import Phase, ToolHangDemonstrator
from demolearn.envs.robosuite_env import RobosuiteEnv

HORIZON = 700
"""The paper's Tool Hang PH rollout horizon."""


@pytest.fixture(scope="module")
def env() -> Iterator[RobosuiteEnv]:
    env = RobosuiteEnv.for_task("tool_hang")
    yield env
    env.close()


def test_registered_under_the_task_name() -> None:
    assert get_demonstrator("tool_hang") is ToolHangDemonstrator


def test_proficient_operator_hangs_the_tool(env: RobosuiteEnv) -> None:
    lengths = []
    for seed in range(5):
        env.seed(seed)
        ep = record_episode(env, ToolHangDemonstrator, PROFICIENT, np.random.default_rng(seed), max_steps=HORIZON)
        if ep.success:
            assert env.is_success() and ep.success_flags[-1]
            lengths.append(ep.length)
    assert len(lengths) >= 4, f"only {len(lengths)}/5 proficient episodes succeeded"
    assert 300 < float(np.mean(lengths)) < 600, "the paper's PH demos take 480 +- 88 steps"


def test_missed_grasp_is_detected_and_retried(env: RobosuiteEnv) -> None:
    env.seed(7)
    env.reset()
    obs = env.reset_to(env.get_state(), env.model_xml())
    clumsy = replace(PROFICIENT, miss_grasp_prob=1.0)
    demo = ToolHangDemonstrator(env, clumsy, np.random.default_rng(7))
    for _ in range(250):
        obs, _, _, _ = env.step(demo.act(obs))
        if demo._phase is Phase.F_TURN:
            break
    visited = " ".join(demo.log)
    assert "reopen" in visited and demo._grasps == 2, visited
    assert demo._phase is Phase.F_TURN, "the re-grasp must hold the frame"
    assert not demo.gave_up()
