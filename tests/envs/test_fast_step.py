"""The compiled control loop (`envs.fast_step`) steps as robosuite 1.5.2's own `env.step` does.

For every task, with the controller config our files use (robosuite 1.5's BASIC composite) and
the one robomimic's files carry (robosuite 1.4's `OSC_POSE` part config, upgraded), 300 actions
of the task's scripted demonstrator (grasps, contacts, lifts) are played from the same state
through robosuite's `env.step` and through the compiled path: states agree within 1e-8 over the
first 50 steps, rewards and success flags are identical over all 300, and so are the observations
robosuite returns (to 1e-6 over 50 steps). The 300-step figures are printed (`-s`).
"""

from __future__ import annotations

import copy
import warnings
from typing import Any

import numpy as np
import pytest

from demolearn.demos.profiles import profile_for
from demolearn.demos.rollout import record_episode
from demolearn.demos.scripted.base import get_demonstrator
from demolearn.envs.robosuite_env import RobosuiteEnv, SimulationError, make_env_args

TASKS = ("lift", "can", "square", "transport", "tool_hang")
STEPS = 300
CLOSE_STEPS = 50

ROBOMIMIC_OSC = {
    "type": "OSC_POSE",
    "input_max": 1,
    "input_min": -1,
    "output_max": [0.05, 0.05, 0.05, 0.5, 0.5, 0.5],
    "output_min": [-0.05, -0.05, -0.05, -0.5, -0.5, -0.5],
    "kp": 150,
    "damping": 1,
    "impedance_mode": "fixed",
    "kp_limits": [0, 300],
    "damping_limits": [0, 10],
    "position_limits": None,
    "orientation_limits": None,
    "uncouple_pos_ori": True,
    "control_delta": True,
    "interpolation": None,
    "ramp_ratio": 0.2,
}
"""The controller config stored in robomimic's v1.4 datasets' `env_args` (robosuite 1.2 - 1.4)."""


def _env_args(task: str, config: str) -> dict[str, Any]:
    args = make_env_args(task)
    if config == "robomimic":
        args["env_kwargs"]["controller_configs"] = copy.deepcopy(ROBOMIMIC_OSC)
    elif config in ("world", "coupled"):
        arm = args["env_kwargs"]["controller_configs"]["body_parts"]["right"]
        arm["input_ref_frame" if config == "world" else "uncouple_pos_ori"] = "world" if config == "world" else False
    return args


def _actions(task: str, args: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, str]:
    """300 actions of the task's proficient demonstrator, from a seeded reset."""
    env = RobosuiteEnv(args)
    env.seed(5)
    rng = np.random.default_rng(5)
    ep = record_episode(
        env, get_demonstrator(task), profile_for("better_1", task), rng, max_steps=STEPS, fixed_length=STEPS
    )
    env.close()
    return ep.states[0], ep.actions, ep.model_xml


def _compare(task: str, config: str) -> dict[str, float]:
    args = _env_args(task, config)
    start, actions, xml = _actions(task, args)
    ref = RobosuiteEnv(args, fast_step=False)
    fast = RobosuiteEnv(args)
    assert not ref.fast_step and fast.fast_step, "the compiled loop must cover this config"
    ref.reset_to(start, xml)
    fast.reset_to(start, xml)
    assert fast._stepper is not None
    worst_state = worst_obs = 0.0
    figures = {}
    for t, action in enumerate(actions):
        obs_r, reward_r, done_r, _ = ref.env.step(action)
        obs_f, reward_f, done_f, _ = fast._stepper.step(action)
        assert reward_f == reward_r and done_f == done_r, f"{task}/{config} step {t}: reward or done differ"
        assert fast.is_success() == ref.is_success(), f"{task}/{config} step {t}: success differs"
        assert obs_f.keys() == obs_r.keys()
        worst_state = max(worst_state, float(np.abs(fast.get_state() - ref.get_state()).max()))
        worst_obs = max(
            worst_obs,
            max(
                float(np.abs(np.asarray(obs_f[k], dtype=float) - np.asarray(obs_r[k], dtype=float)).max())
                for k in obs_r
            ),
        )
        if t + 1 == CLOSE_STEPS:
            figures["state_50"], figures["obs_50"] = worst_state, worst_obs
    figures["state_300"], figures["obs_300"] = worst_state, worst_obs
    figures["successes"] = float(ref.is_success())
    ref.close()
    fast.close()
    print(
        f"fast_step {task}/{config}: max |state diff| 50 steps {figures['state_50']:.1e}, "
        f"300 steps {figures['state_300']:.1e}; obs {figures['obs_50']:.1e} / {figures['obs_300']:.1e}"
    )
    return figures


@pytest.mark.parametrize("config", ["ours", "robomimic"])
@pytest.mark.parametrize("task", TASKS)
def test_same_dynamics_as_robosuite(task: str, config: str) -> None:
    figures = _compare(task, config)
    assert figures["state_50"] <= 1e-8, figures
    assert figures["obs_50"] <= 1e-6, figures


@pytest.mark.parametrize("config", ["world", "coupled"])
def test_other_osc_settings(config: str) -> None:
    """The OSC's world input frame and coupled position / orientation law (Lift)."""
    figures = _compare("lift", config)
    assert figures["state_50"] <= 1e-8, figures


def test_an_uncovered_config_falls_back_and_says_so() -> None:
    args = _env_args("lift", "robomimic")
    args["env_kwargs"]["controller_configs"]["interpolation"] = "linear"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = RobosuiteEnv(args)
    assert not env.fast_step
    said = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    assert len(said) == 1 and "interpolator" in said[0] and "robosuite's own env.step" in said[0]
    env.reset()
    obs, _, _, _ = env.step(np.zeros(env.action_dim))  # robosuite's own step still runs
    assert obs["robot0_eef_pos"].shape == (3,)
    env.close()


def test_image_frames_unchanged() -> None:
    """Rendered observations of the compiled path equal robosuite's, bit for bit."""
    args = make_env_args("lift", cameras=("agentview", "robot0_eye_in_hand"), image_size=64)
    ref = RobosuiteEnv(args, fast_step=False)
    fast = RobosuiteEnv(args)
    ref.seed(2)
    ref.reset()
    start, xml = ref.get_state(), ref.model_xml()
    ref.reset_to(start, xml)
    fast.reset_to(start, xml)
    rng = np.random.default_rng(0)
    for t in range(8):
        action = rng.uniform(-0.5, 0.5, ref.action_dim)
        obs_r, _, _, _ = ref.step(action)
        obs_f, _, _, _ = fast.step(action)
        for key in ("agentview_image", "robot0_eye_in_hand_image"):
            assert np.array_equal(obs_f[key], obs_r[key]), f"step {t}: {key} differs"
    ref.close()
    fast.close()


def test_instability_is_still_caught() -> None:
    """A non-finite velocity injected mid-episode is a SimulationError on the compiled path too."""
    env = RobosuiteEnv(make_env_args("lift"))
    assert env.fast_step
    env.reset()
    env.step(np.zeros(env.action_dim))
    env.sim.data.qvel[:] = np.nan
    with pytest.raises(SimulationError):
        env.step(np.zeros(env.action_dim))
    env.close()


def test_video_frames_from_an_on_demand_context() -> None:
    """A video env (`render_size`, no camera observations) makes its GL context at its first
    frame, not at every sim robosuite builds; its frames equal those of robosuite's eager
    offscreen context, and an episode that renders nothing makes none."""
    lazy = RobosuiteEnv(make_env_args("lift"), render_size=96)
    args = make_env_args("lift")
    args["env_kwargs"]["has_offscreen_renderer"] = True
    eager = RobosuiteEnv(args)
    lazy.seed(4)
    lazy.reset()
    assert lazy.sim._render_context_offscreen is None, "no frame asked for yet: no context"
    start, xml = lazy.get_state(), lazy.model_xml()
    for env in (lazy, eager):
        env.reset_to(start, xml)
    for t in range(3):
        frames = [env.render("agentview", 96) for env in (lazy, eager)]
        assert np.array_equal(frames[0], frames[1]), f"step {t}: the frames differ"
        for env in (lazy, eager):
            env.step(np.full(env.action_dim, 0.2))
    lazy.reset()
    assert lazy.sim._render_context_offscreen is None, "a hard reset's new sim has no context until asked"
    lazy.close()
    eager.close()
