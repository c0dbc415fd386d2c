"""First observations after a reset or a state restore read the current state (real robosuite env)."""

from __future__ import annotations

import numpy as np
import robosuite.utils.transform_utils as T

from demolearn.envs.robosuite_env import RobosuiteEnv


def _can_in_gripper_frame(obs: dict[str, np.ndarray]) -> np.ndarray:
    """Where the can is, in the gripper's frame, from the world poses in the same observation."""
    # robosuite 1.5's Can layout (demolearn's default): the can's pose in the gripper frame (7), then its pose (7)
    can = obs["object"][7:10]
    return T.quat2mat(obs["robot0_eef_quat"]).T @ (can - obs["robot0_eef_pos"])


def test_object_to_gripper_pose_is_current_after_reset_and_restore() -> None:
    env = RobosuiteEnv.for_task("can")
    try:
        env.seed(3)
        first = env.reset()  # robosuite alone reads zeros here (its sensor cache is empty)
        np.testing.assert_allclose(first["object"][0:3], _can_in_gripper_frame(first), atol=1e-3)
        state, xml = env.get_state(), env.model_xml()
        for _ in range(5):
            env.step(np.array([0.8, 0.0, -0.5, 0.0, 0.0, 0.0, -1.0]))
        restored = env.reset_to(state, xml)  # robosuite alone reads the pre-restore gripper pose
        np.testing.assert_allclose(restored["object"][0:3], _can_in_gripper_frame(restored), atol=1e-3)
        np.testing.assert_allclose(restored["object"], first["object"], atol=1e-3)
    finally:
        env.close()


def test_object_vector_is_robosuites_own_by_default() -> None:
    """New files record robosuite 1.5 and store its own object-state (the gripper-frame pose first)."""
    env = RobosuiteEnv.for_task("can")
    try:
        obs = env.reset()
        can_body = env.sim.model.body_name2id("Can_main")
        np.testing.assert_allclose(obs["object"][7:10], env.sim.data.body_xpos[can_body], atol=1e-6)
        assert env.object_keys == ["Can_to_robot0_eef_pos", "Can_to_robot0_eef_quat", "Can_pos", "Can_quat"]
    finally:
        env.close()
