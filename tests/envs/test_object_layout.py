"""The `object` observation in each layout, checked against the simulator (real robosuite envs).

For every task, from a real sim state reached by stepping: each field of `object` (positions and
quaternions of the objects, their poses in the gripper frame, the sign of relative positions, the
flags) against values computed here from MuJoCo's body / site / geom poses; robosuite 1.5's layout
equal to robosuite's own `object-state`; converting one layout's array gives the other's.
"""

from __future__ import annotations

import numpy as np
import pytest
import robosuite.utils.transform_utils as T

from demolearn.envs.object_layout import (
    LAYOUT_FIELD,
    ObjectLayout,
    convert_object,
    layout_of,
    object_dim,
    object_fields,
)
from demolearn.envs.robosuite_env import RobosuiteEnv, make_env_args
from demolearn.envs.tasks import get_task


def _pose(pos: np.ndarray, mat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.array(pos, dtype=np.float64), np.array(mat, dtype=np.float64).reshape(3, 3)


def _object_poses(env: RobosuiteEnv) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """World (position, rotation) of each object the `object` vector describes, read from MuJoCo."""
    e, d = env.env, env.sim.data
    if env.env_name == "Lift":
        return {"cube": _pose(d.body_xpos[e.cube_body_id], d.body_xmat[e.cube_body_id])}
    if env.env_name in ("PickPlaceCan", "NutAssemblySquare"):
        name = "Can" if env.env_name == "PickPlaceCan" else "SquareNut"
        body = e.obj_body_id[name]
        return {name: _pose(d.body_xpos[body], d.body_xmat[body])}
    if env.env_name == "ToolHang":
        base, frame, tool = e.obj_geom_id["stand_base"], e.obj_site_id["frame_intersection_site"], e.obj_body_id["tool"]
        return {
            "base": _pose(d.geom_xpos[base], d.geom_xmat[base]),
            "frame": _pose(d.site_xpos[frame], d.site_xmat[frame]),
            "tool": _pose(d.body_xpos[tool], d.body_xmat[tool]),
        }
    tr = e.transport
    return {
        name: (np.asarray(getattr(tr, f"{name}_pos")), T.quat2mat(np.asarray(getattr(tr, f"{name}_quat"))))
        for name in ("payload", "trash", "lid_handle")
    }


def _eef(env: RobosuiteEnv, arm: int) -> tuple[np.ndarray, np.ndarray]:
    """The gripper frame of robosuite's relative poses: the grip site's position with the hand body's
    orientation (what `robot0_eef_pos` / `robot0_eef_quat` report, robosuite issue 298)."""
    robot = env.env.robots[arm]
    site = robot.eef_site_id["right"]
    body = env.sim.model.body_name2id(robot.robot_model.eef_name["right"])
    return _pose(env.sim.data.site_xpos[site], env.sim.data.xmat[body])


def _truth(env: RobosuiteEnv) -> dict[str, np.ndarray]:
    """robosuite 1.5's value of every object observable of this state, from the sim poses."""
    poses = _object_poses(env)
    out: dict[str, np.ndarray] = {}
    eef_pos, eef_rot = _eef(env, 0)
    for name, (pos, rot) in poses.items():
        out[f"{name}_pos"] = pos
        out[f"{name}_quat"] = T.mat2quat(rot)
        if env.env_name in ("PickPlaceCan", "NutAssemblySquare", "ToolHang"):  # poses in the gripper frame
            out[f"{name}_to_robot0_eef_pos"] = eef_rot.T @ (pos - eef_pos)
            out[f"{name}_to_robot0_eef_quat"] = T.mat2quat(eef_rot.T @ rot)
    if env.env_name == "Lift":
        out["gripper_to_cube_pos"] = poses["cube"][0] - eef_pos  # robosuite 1.5: cube - eef
    if env.env_name == "ToolHang":
        out["frame_is_assembled"] = np.array([float(env.env._check_frame_assembled())])
        out["tool_on_frame"] = np.array([float(env.env._check_tool_on_frame())])
    if env.env_name == "TwoArmTransport":
        tr = env.env.transport
        eef1 = _eef(env, 1)[0]
        out["target_bin_pos"], out["trash_bin_pos"] = np.asarray(tr.target_bin_pos), np.asarray(tr.trash_bin_pos)
        out["gripper0_to_payload"] = poses["payload"][0] - eef_pos
        out["gripper0_to_lid_handle"] = poses["lid_handle"][0] - eef_pos
        out["gripper1_to_payload"] = poses["payload"][0] - eef1
        out["gripper1_to_trash"] = poses["trash"][0] - eef1
        out["payload_in_target_bin"] = np.array([float(tr.payload_in_target_bin)])
        out["trash_in_trash_bin"] = np.array([float(tr.trash_in_trash_bin)])
    return out


def _split(vector: np.ndarray, env_name: str, layout: ObjectLayout) -> dict[str, tuple[np.ndarray, float]]:
    out, start = {}, 0
    for f in object_fields(env_name, layout):
        out[f.name] = (vector[start : start + f.size], f.sign)
        start += f.size
    assert start == len(vector)
    return out


def _assert_field(name: str, got: np.ndarray, want: np.ndarray) -> None:
    if name.endswith("_quat"):  # q and -q are one rotation
        err = min(np.abs(got - want).max(), np.abs(got + want).max())
        assert err < 1e-5, f"{name}: {got} vs {want}"
    else:
        np.testing.assert_allclose(got, want, atol=1e-6, err_msg=name)


def _env(task: str, layout: ObjectLayout) -> RobosuiteEnv:
    return RobosuiteEnv({**make_env_args(task), LAYOUT_FIELD: layout.value})


ACTION = {"lift": [0.4, 0.3, -0.6, 0.1, 0.0, 0.2, -1.0]}


@pytest.mark.parametrize("task", ["lift", "can", "square", "transport", "tool_hang"])
def test_each_layout_matches_the_simulator(task: str) -> None:
    legacy, new = _env(task, ObjectLayout.LEGACY), _env(task, ObjectLayout.ROBOSUITE_1_5)
    try:
        legacy.seed(7)
        legacy.reset()
        rng = np.random.default_rng(0)
        for _ in range(12):  # move the arm(s) so relative poses are not the reset's
            legacy.step(np.clip(rng.normal(0.0, 0.6, legacy.action_dim), -1, 1))
        state, xml = legacy.get_state(), legacy.model_xml()
        obs_legacy = legacy.reset_to(state, xml)
        obs_new = new.reset_to(state, xml)
        assert len(obs_new["object"]) == get_task(task).object_dim == object_dim(new.env_name)

        # robosuite 1.5's layout is robosuite's own object-state, bit for bit
        own = new.env._get_observations(force_update=True)["object-state"]
        np.testing.assert_array_equal(obs_new["object"], own)

        truth = _truth(new)
        for layout, obs in ((ObjectLayout.LEGACY, obs_legacy), (ObjectLayout.ROBOSUITE_1_5, obs_new)):
            fields = _split(obs["object"], new.env_name, layout)
            assert set(fields) == set(truth), f"{layout.value}: fields {sorted(fields)} vs {sorted(truth)}"
            for name, (got, sign) in fields.items():
                _assert_field(f"{layout.value}:{name}", got, sign * truth[name])

        # the eef the relative poses refer to is the sim's grip site
        np.testing.assert_allclose(obs_new["robot0_eef_pos"], _eef(new, 0)[0], atol=1e-9)
        # converting between layouts gives the other layout's array exactly
        np.testing.assert_allclose(
            convert_object(obs_legacy["object"], new.env_name, ObjectLayout.LEGACY, ObjectLayout.ROBOSUITE_1_5),
            obs_new["object"],
            atol=1e-12,
        )
        np.testing.assert_allclose(
            convert_object(obs_new["object"], new.env_name, ObjectLayout.ROBOSUITE_1_5, ObjectLayout.LEGACY),
            obs_legacy["object"],
            atol=1e-12,
        )
    finally:
        legacy.close()
        new.close()


def test_lift_relative_position_sign_per_layout() -> None:
    """robosuite <= 1.4: gripper_to_cube_pos = eef - cube; robosuite 1.5: cube - eef."""
    legacy, new = _env("lift", ObjectLayout.LEGACY), _env("lift", ObjectLayout.ROBOSUITE_1_5)
    try:
        legacy.seed(1)
        obs = legacy.reset()
        obs15 = new.reset_to(legacy.get_state(), legacy.model_xml())
        np.testing.assert_allclose(obs["object"][7:10], obs["robot0_eef_pos"] - obs["object"][:3], atol=1e-9)
        np.testing.assert_allclose(obs15["object"][7:10], obs15["object"][:3] - obs15["robot0_eef_pos"], atol=1e-9)
    finally:
        legacy.close()
        new.close()


def test_layout_is_read_from_env_args() -> None:
    assert layout_of({"env_name": "Lift"}) is ObjectLayout.LEGACY  # no version: the paper's files
    assert layout_of({"env_name": "Lift", "env_version": "1.2.0"}) is ObjectLayout.LEGACY
    assert layout_of({"env_name": "Lift", "env_version": "1.4.1"}) is ObjectLayout.LEGACY
    assert layout_of({"env_name": "Lift", "env_version": "1.5.2"}) is ObjectLayout.ROBOSUITE_1_5
    assert layout_of({"env_name": "Lift", "env_version": "unknown"}) is ObjectLayout.LEGACY
    # the explicit field wins over the version stamp
    assert layout_of({"env_name": "Lift", "env_version": "1.5.2", LAYOUT_FIELD: "legacy"}) is ObjectLayout.LEGACY
    assert make_env_args("can")[LAYOUT_FIELD] == ObjectLayout.ROBOSUITE_1_5.value
