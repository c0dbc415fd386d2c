"""Generated demos replay exactly: states restore, and recorded actions reproduce the states."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from demolearn.data.hdf5_io import read_env_args
from demolearn.envs.robosuite_env import RobosuiteEnv


def test_states_and_actions_replay_exactly(lift_dataset: Path) -> None:
    with h5py.File(lift_dataset) as f:
        env = RobosuiteEnv(read_env_args(f))
        for name in ("demo_0", "demo_5"):
            demo = f["data"][name]
            states, actions = demo["states"][()], demo["actions"][()]
            env.reset_to(states[0], demo.attrs["model_file"])
            for t in range(len(actions)):
                np.testing.assert_allclose(env.get_state(), states[t], atol=1e-9, err_msg=f"{name} step {t}")
                env.step(actions[t])
            assert env.is_success(), f"{name}: replayed actions must solve the task"
            assert demo["rewards"][-1] == 1.0 and demo["dones"][-1] == 1
        # state restore alone gives the recorded observation (up to the documented ~5e-4)
        demo = f["data/demo_3"]
        obs = env.reset_to(demo["states"][7], demo.attrs["model_file"])
        np.testing.assert_allclose(obs["object"], demo["obs/object"][7], atol=1e-3)
        env.close()


def test_env_args_rebuild_the_same_task(lift_dataset: Path) -> None:
    with h5py.File(lift_dataset) as f:
        args = read_env_args(f)
    assert args["env_name"] == "Lift" and args["type"] == 1
    env = RobosuiteEnv(args)
    obs = env.reset()
    assert obs["object"].shape == (10,) and env.action_dim == 7
    env.close()
