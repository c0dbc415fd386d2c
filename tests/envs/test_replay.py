"""Generated demos replay exactly: states restore, and recorded actions reproduce the states."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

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


def _model_differences(a: RobosuiteEnv, b: RobosuiteEnv) -> list[str]:
    ma, mb = a.sim.model._model, b.sim.model._model
    names = [n for n in dir(ma) if not n.startswith("_") and isinstance(getattr(ma, n), np.ndarray)]
    return [n for n in names if not np.array_equal(getattr(ma, n), getattr(mb, n), equal_nan=True)]


def test_an_episodes_own_xml_restores_without_a_compile_as_a_fresh_env_does() -> None:
    """`model_xml` is the text the sim was compiled from: a fresh env compiling it gets the
    same model, array for array (robosuite's reset-time edits put back: Can's visual-only bin
    markers), and `reset_to` with it in the env that made it skips the compile and restores the
    same episode: states, observations and the next steps identical to the last bit."""
    made = RobosuiteEnv.for_task("can")
    made.reset()
    xml, state = made.model_xml(), made.get_state()
    sim = made.sim
    obs_made = made.reset_to(state, xml)
    assert made.sim is sim, "its own xml: no recompile"
    fresh = RobosuiteEnv.for_task("can")
    obs_fresh = fresh.reset_to(state, xml)
    assert _model_differences(made, fresh) == []
    assert obs_made.keys() == obs_fresh.keys()
    for key in obs_made:
        np.testing.assert_array_equal(obs_made[key], obs_fresh[key], err_msg=key)
    actions = np.random.default_rng(3).uniform(-1, 1, (25, made.action_dim))
    for t, action in enumerate(actions):
        made.step(action)
        fresh.step(action)
        np.testing.assert_array_equal(made.get_state(), fresh.get_state(), err_msg=f"step {t}")
    made.close()
    fresh.close()


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"camera_heights": 100000}, "camera_heights"),
        ({"camera_widths": [84, -1]}, "camera_widths"),
        ({"camera_heights": "84"}, "camera_heights"),
        ({"has_renderer": True}, "has_renderer"),
    ],
)
def test_env_metadata_out_of_bounds_is_refused_before_robosuite(
    kwargs: dict, key: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    from demolearn.envs.robosuite_env import make_env_args
    from demolearn.errors import DemolearnError

    monkeypatch.delenv("DISPLAY", raising=False)
    args = make_env_args("lift")
    args["env_kwargs"].update(kwargs)
    with pytest.raises(DemolearnError, match=key) as err:
        RobosuiteEnv(args, source="file.hdf5")
    assert err.value.exit_code == 2 and "file.hdf5" in str(err.value)
