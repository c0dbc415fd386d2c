"""An unstable simulation fails one episode, with a warning, and the run goes on.

Instabilities are made for real in MuJoCo: NaN written into the velocities or positions, or an
absurd external force. The env reports each as a `SimulationError` (whatever MuJoCo warning it
raises: bad qpos, qvel or qacc); evaluation counts the episode as crashed, at a step or at its
reset, and runs the next one; generation retries the demo with its next attempt seed and writes
a complete file.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

from demolearn.demos.cli import build_dataset
from demolearn.envs.faults import FAULT_ENV
from demolearn.envs.pool import EnvPool
from demolearn.envs.robosuite_env import RobosuiteEnv, SimulationError, make_env_args
from tests.faults.injection import BOUND_S, env_args_of, untrained_bc, within


def _nan_qvel(data: Any) -> None:
    data.qvel[:] = np.nan


def _nan_qpos(data: Any) -> None:
    data.qpos[3] = np.nan


def _huge_force(data: Any) -> None:
    data.xfrc_applied[:] = 1e12


@pytest.mark.parametrize(
    ("inject", "warning"), [(_nan_qvel, "BADQVEL"), (_nan_qpos, "BADQPOS"), (_huge_force, "BADQACC")]
)
def test_every_mujoco_instability_is_a_simulation_error(inject: Callable[[Any], None], warning: str) -> None:
    env = RobosuiteEnv(make_env_args("lift"))
    env.seed(0)
    env.reset()
    env.step(np.zeros(env.action_dim))
    inject(env.sim.data)
    with pytest.raises(SimulationError, match=rf"\({warning}\) at step 1"):
        env.step(np.zeros(env.action_dim))
    env.reset()  # the env is usable again after a fresh reset
    env.step(np.zeros(env.action_dim))
    env.close()


def _evaluate(dataset: Path, workers: int, episodes: int = 4) -> Any:
    from demolearn.train.evaluate import run_rollouts

    with EnvPool(env_args_of(dataset), workers) as pool:
        return run_rollouts(untrained_bc(dataset), pool, episodes=episodes, horizon=8, show_progress=False)


@pytest.mark.parametrize("workers", [1, 2])
def test_unstable_step_is_a_crashed_episode(
    workers: int, tiny_lift: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setenv(FAULT_ENV, "nan:3")  # each env's first episode gets NaN velocities at step 3
    with caplog.at_level(logging.WARNING):
        res, err = within(BOUND_S, _evaluate, tiny_lift, workers)
    assert err is None, err
    assert res.crashes == workers and res.episodes == 4
    assert res.lengths[:workers] == [4] * workers and not any(res.successes[:workers])
    assert all(n == 8 or s for n, s in zip(res.lengths[workers:], res.successes[workers:], strict=True))
    crashed = [r.message for r in caplog.records if "simulation crashed" in r.message]
    assert len(crashed) == workers and all("BADQVEL" in m for m in crashed)


@pytest.mark.parametrize(("workers", "episodes"), [(1, 4), (2, 5)])  # (2, 5): one slot has no episode left
def test_failed_reset_is_a_failed_episode_and_evaluation_goes_on(
    workers: int, episodes: int, tiny_lift: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setenv(FAULT_ENV, "nan:reset")  # each env's first reset ends in a non-finite state
    with caplog.at_level(logging.WARNING):
        res, err = within(BOUND_S, _evaluate, tiny_lift, workers, episodes)
    assert err is None, err  # it used to stop evaluation with "env reset failed"
    assert res.crashes == workers and res.lengths[:workers] == [0] * workers
    assert all(n > 0 for n in res.lengths[workers:])  # the next episodes ran
    assert res.env_steps == sum(res.lengths)
    failed = [r.message for r in caplog.records if "reset failed" in r.message]
    assert len(failed) == workers and all("not finite at reset" in m for m in failed)


def test_most_episodes_crashing_stops_the_evaluation(
    tiny_lift: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """2 of 3 episodes crash at their reset: the evaluation is an error (exit 1), not a 0% success rate."""
    from demolearn.train.evaluate import EvaluationCrashed

    monkeypatch.setenv(FAULT_ENV, "nan:reset")
    with caplog.at_level(logging.WARNING):
        res, err = within(BOUND_S, _evaluate, tiny_lift, 2, 3)
    assert res is None and isinstance(err, EvaluationCrashed), (res, err)
    assert err.exit_code == 1 and "2 of the 2 episodes run (of 3) crashed the simulation" in str(err), err


def test_unstable_generation_attempt_is_retried_and_the_file_is_complete(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setenv(FAULT_ENV, "nan:5")  # the first attempt of demo 0 goes unstable at step 5
    out = tmp_path / "lift.hdf5"
    with caplog.at_level(logging.WARNING):
        (path, stats), err = within(
            BOUND_S,
            build_dataset,
            task="lift",
            recipe="ph",
            num_demos=3,
            out=out,
            seed=1,
            workers=1,
            show_progress=False,
        )
    assert err is None, err  # it used to abort the run and delete the file
    assert stats["unstable_attempts"] == 1 and stats["kept"] == 3 and stats["attempts"] >= 4
    retried = [r.message for r in caplog.records if "unstable simulation, retried" in r.message]
    assert len(retried) == 1 and retried[0].startswith("demo 0 ") and "BADQVEL" in retried[0]
    with h5py.File(path) as f:
        assert sorted(f["data"]) == ["demo_0", "demo_1", "demo_2"]
        assert all(f["data"][d].attrs["success"] for d in f["data"])
        assert all(np.isfinite(f["data"][d]["states"][()]).all() for d in f["data"])
