"""The scripted Tool Hang demonstrator solves the real robosuite task (seeded, no mocks)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace

import numpy as np
import pytest

from demolearn.demos.profiles import PROFICIENT
from demolearn.demos.rollout import record_episode
from demolearn.demos.scripted.base import get_demonstrator
from demolearn.demos.scripted.tool_hang import ToolHangDemonstrator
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


@pytest.mark.slow
def test_proficient_operator_hangs_the_tool(env: RobosuiteEnv) -> None:
    """At least 4 of 5 seeded proficient episodes hang the tool (20/20 measured on seeds 0-19)."""
    lengths: list[int] = []
    for seed in range(5):
        if len(lengths) >= 4 or seed - len(lengths) > 1:  # the 4/5 verdict is already decided
            break
        env.seed(seed)
        rng = np.random.default_rng(seed)
        ep = record_episode(env, ToolHangDemonstrator, PROFICIENT, rng, max_steps=HORIZON)
        if ep.success:
            assert env.is_success() and ep.success_flags[-1]
            lengths.append(ep.length)
    assert len(lengths) >= 4, f"only {len(lengths)}/5 proficient episodes succeeded"
    # Measured: 478-579 steps, mean 504 over seeds 0-19; the paper's PH demos take 480 +- 88.
    assert 400 < float(np.mean(lengths)) < 600, f"mean length {np.mean(lengths):.0f}"


@pytest.mark.slow
def test_missed_grasp_and_hesitation_shape_the_plan(env: RobosuiteEnv) -> None:
    """A clumsy, hesitant operator re-grasps the frame and backs off once before inserting it."""
    env.seed(7)
    env.reset()
    obs = env.reset_to(env.get_state(), env.model_xml())
    clumsy = replace(PROFICIENT, miss_grasp_prob=1.0, hesitation_prob=1.0)
    demo = ToolHangDemonstrator(env, clumsy, np.random.default_rng(7))
    for _ in range(400):
        obs, _, _, _ = env.step(demo.act(obs))
        if demo.log and demo.log[-1].endswith("frame_insert"):
            break
    phases = [entry.split(":")[1] for entry in demo.log if ":" in entry]
    assert phases.count("frame_close") == 2 and "reopen" in phases, demo.log
    assert phases[-3:] == ["backoff", "frame_align", "frame_insert"], demo.log
    assert not demo.gave_up()
