"""`demolearn multiply` on the real simulator: cuts, poses, the controller's inverse, workers, files."""

from __future__ import annotations

import argparse
import itertools
import json
import shutil
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest

from demolearn.demos.multiply.attempt import sample_ends
from demolearn.demos.multiply.controller import ArmController, Kinematics
from demolearn.demos.multiply.load import Sources, load_sources
from demolearn.demos.multiply.poses import (
    interpolate,
    make_pose,
    pose_inv,
    rotation,
    transform_segment,
)
from demolearn.demos.multiply.run import MultiplyOptions, multiply
from demolearn.envs.robosuite_env import RobosuiteEnv
from demolearn.errors import DemolearnError


@pytest.fixture(scope="module")
def lift_source(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """4 scripted proficient Lift demos."""
    from demolearn.demos.cli import build_dataset

    out = tmp_path_factory.mktemp("multiply") / "lift_src.hdf5"
    build_dataset(task="lift", recipe="ph", num_demos=4, out=out, seed=5, workers=1, show_progress=False)
    return out


@pytest.fixture(scope="module")
def sources(lift_source: Path) -> Sources:
    return load_sources(lift_source)


@pytest.fixture(scope="module")
def multiplied(lift_source: Path) -> dict[int, MultiplyOptions]:
    """The same 3-demo multiply of the Lift source with 1 and with 2 workers (the second keeps failures)."""
    runs = {}
    for workers in (1, 2):
        d = lift_source.parent / f"w{workers}"
        opts = MultiplyOptions(
            source=lift_source,
            out=d / "lift_x.hdf5",
            num_demos=3,
            workers=workers,
            seed=7,
            keep_failed=d / "failed.hdf5" if workers == 2 else None,
            show_progress=False,
        )
        multiply(opts)
        runs[workers] = opts
    return runs


def _env(source: Path) -> RobosuiteEnv:
    from demolearn.data.hdf5_io import open_dataset, read_env_args
    from demolearn.data.playback import playback_env_args

    with open_dataset(source) as f:
        env_args = read_env_args(f)
    assert env_args is not None
    return RobosuiteEnv(playback_env_args(env_args))


def test_segmentation_cuts_each_lift_demo_after_its_grasp(lift_source: Path, sources: Sources) -> None:
    env = _env(lift_source)
    with h5py.File(lift_source) as f:
        for demo in sources.demos:
            d = f["data"][demo.name]
            states, actions = d["states"][()], d["actions"][()]
            env.reset_to(states[0], str(d.attrs["model_file"]))
            grasped, eef, cube = [], [], []
            for s in states:  # robosuite's own grasp check and poses on every restored state
                env.sim.set_state_from_flattened(s)
                env.sim.forward()
                grasped.append(bool(env.env._check_grasp(gripper=env.env.robots[0].gripper, object_geoms=env.env.cube)))
                eef.append(env.sim.data.get_site_xpos("gripper0_right_grip_site").copy())
                cube.append(env.sim.data.get_body_xpos(env.env.cube.root_body).copy())
            first = grasped.index(True)
            assert demo.ends.tolist() == [first + 1, len(states)]  # MimicGen's slice end: the rise + 1
            closing = np.flatnonzero(actions[:, -1] > 0)
            assert 0 < closing[0] < first and (actions[: closing[0], -1] < 0).all()  # closed, then touched
            cube_z = d["obs"]["object"][:, 2]
            rest = cube_z[closing[0]]  # on the table when the fingers start closing
            assert abs(cube_z[first] - rest) < 2e-3 < cube_z[-1] - rest  # not yet lifted at the cut; lifted later
            # the eef pose is the controller site's, the object pose the cube body's, in each state
            np.testing.assert_allclose(demo.info.eef_pose[:, :3, 3], eef, atol=1e-12)
            np.testing.assert_allclose(demo.info.object_poses["cube"][:, :3, 3], cube, atol=1e-12)
    env.close()


def test_offsets_move_signal_cuts_and_leave_given_cuts(lift_source: Path, sources: Sources, tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        ends = sample_ends(sources.demos, sources.task, rng)
        delta = ends - np.stack([d.ends for d in sources.demos])
        assert ((delta[:, 0] >= 1) & (delta[:, 0] <= 3)).all() and (delta[:, 1] == 0).all()
    cuts = {d.name: [int(d.ends[0]) - 2] for d in sources.demos}
    (tmp_path / "cuts.json").write_text(json.dumps(cuts))
    given = load_sources(lift_source, boundaries=tmp_path / "cuts.json")
    assert all(d.ends.tolist() == [cuts[d.name][0], d.length] and not d.offsets for d in given.demos)
    assert (sample_ends(given.demos, given.task, rng) == np.stack([d.ends for d in given.demos])).all()
    (tmp_path / "bad.json").write_text(json.dumps({sources.demos[0].name: [1.5]}))
    with pytest.raises(DemolearnError, match="bad.json: key 'demo_0'"):
        load_sources(lift_source, boundaries=tmp_path / "bad.json")


def test_pose_transform_identity_and_a_known_rigid_motion(sources: Sources) -> None:
    info = sources.demos[0].info
    segment, obj = info.target_pose[10:40], info.object_poses["cube"][10]
    np.testing.assert_allclose(transform_segment(segment, obj, obj), segment, atol=1e-12)
    motion = make_pose(np.array([0.1, -0.05, 0.02]), rotation(np.array([0.0, 0.0, np.pi / 6])))
    moved = transform_segment(segment, obj, motion @ obj)
    np.testing.assert_allclose(moved, motion @ segment, atol=1e-12)
    np.testing.assert_allclose(pose_inv(motion @ obj) @ moved, pose_inv(obj) @ segment, atol=1e-12)  # kept relative
    a, b = segment[0], segment[-1]
    joins = interpolate(a, b, 4)
    np.testing.assert_allclose(joins[:, :3, 3], a[:3, 3] + np.arange(1, 5)[:, None] / 5 * (b[:3, 3] - a[:3, 3]))
    steps = np.concatenate([a[None], joins, b[None]])
    angles = [
        np.arccos(np.clip((np.trace(q[:3, :3] @ p[:3, :3].T) - 1) / 2, -1, 1)) for p, q in itertools.pairwise(steps)
    ]
    np.testing.assert_allclose(angles, angles[0], atol=1e-9)  # evenly spaced on the geodesic


def test_target_pose_and_action_round_trip_through_the_controller(lift_source: Path) -> None:
    env = _env(lift_source)
    arm, kin = ArmController.of(env), Kinematics()
    with h5py.File(lift_source) as f:
        d = f["data"]["demo_1"]
        actions = d["actions"][()]
        env.reset_to(d["states"][0], str(d.attrs["model_file"]))
    for t, action in enumerate(actions):
        kin.update(env.sim)
        ref, frame = arm.reference(env, kin), arm.frame(kin)
        target = arm.target(action, ref, frame)
        np.testing.assert_allclose(arm.action(target, ref, frame), np.clip(action[:6], -1, 1), atol=1e-6)
        env.step(action)  # robosuite's own goal from this action (a reset builds new controllers: look it up)
        controller = env.env.robots[0].part_controllers["right"]
        goal = frame @ make_pose(controller.goal_pos, controller.goal_ori)
        np.testing.assert_allclose(goal, target, atol=1e-6, err_msg=f"step {t}")
    env.close()


def test_output_is_the_same_for_one_and_two_workers(multiplied: dict[int, MultiplyOptions]) -> None:
    stats = [json.loads(o.stats_path.read_text()) for o in (multiplied[1], multiplied[2])]
    assert stats[0]["attempts"] == stats[1]["attempts"] and stats[0]["successes"] == stats[1]["successes"] == 3
    with h5py.File(multiplied[1].out) as a, h5py.File(multiplied[2].out) as b:
        assert sorted(a["data"]) == sorted(b["data"]) == ["demo_0", "demo_1", "demo_2"]
        for name in a["data"]:
            for key in ("actions", "states", "datagen_info/target_pose", "src_demo_inds"):
                assert np.array_equal(a["data"][name][key][()], b["data"][name][key][()]), (name, key)


def test_multiplied_lift_file_is_complete_and_every_demo_replays_to_success(
    lift_source: Path, multiplied: dict[int, MultiplyOptions]
) -> None:
    from demolearn.data.validate import require_valid
    from demolearn.demos.multiply.check import replay_all

    opts = multiplied[2]
    scan = require_valid(opts.out)
    assert sorted(scan.masks["train"] + scan.masks["valid"]) == ["demo_0", "demo_1", "demo_2"]
    with h5py.File(opts.out) as f, h5py.File(lift_source) as src:
        assert f["data"].attrs["env_args"] == src["data"].attrs["env_args"]  # same env metadata, object layout
        d = f["data"]["demo_0"]
        n = d["actions"].shape[0]
        assert d["datagen_info/eef_pose"].shape == d["datagen_info/target_pose"].shape == (n, 4, 4)
        assert d["datagen_info/object_poses/cube"].shape == (n, 4, 4)
        assert d["datagen_info/subtask_term_signals/grasp"].shape == (n,)
        assert d["datagen_info/gripper_action"].shape == (n, 1) and d["src_demo_labels"].shape == (n, 1)
        assert json.loads(d.attrs["src_demos"])[0] in src["data"]
        assert sorted(d["obs"]) == sorted(src["data"]["demo_0"]["obs"])
    stats = json.loads(opts.stats_path.read_text())
    assert stats["success_rate"] == pytest.approx(3 / stats["attempts"], abs=1e-4)
    failures = stats["attempts"] - 3
    assert sum(stats["failures_per_subtask"].values()) == failures
    if failures:
        with h5py.File(opts.keep_failed) as f:  # type: ignore[arg-type]
            assert len(f["data"]) == failures
    else:
        assert not opts.keep_failed.exists()  # type: ignore[union-attr]
    replay = replay_all(opts.out, workers=1)
    assert replay["successes"] == 3 and replay["max_drift"] == 0.0


# ------------------------------------------------------------------------------------------ bad input
def _run_command(argv: list[str]) -> DemolearnError:
    from demolearn.demos.multiply.cli import add_multiply_command

    parser = argparse.ArgumentParser()
    add_multiply_command(parser.add_subparsers())
    args = parser.parse_args(["multiply", *argv])
    with pytest.raises(DemolearnError) as info:
        args.func(args)
    assert info.value.exit_code == 2 and "\n" not in str(info.value)
    return info.value


def _edited(lift_source: Path, tmp_path: Path, edit: Callable[[h5py.File], None]) -> Path:
    path = tmp_path / "edited.hdf5"
    shutil.copyfile(lift_source, path)
    with h5py.File(path, "a") as f:
        edit(f)
    return path


def test_a_source_without_states_is_one_line(lift_source: Path, tmp_path: Path) -> None:
    def drop(f: h5py.File) -> None:
        del f["data/demo_1/states"]

    src = _edited(lift_source, tmp_path, drop)
    err = _run_command([str(src), "--num-demos", "2", "--out", str(tmp_path / "o.hdf5")])
    assert str(src) in str(err) and "key 'data/demo_1/states'" in str(err) and "missing" in str(err)


def test_an_unknown_task_is_one_line(lift_source: Path, tmp_path: Path) -> None:
    def rename(f: h5py.File) -> None:
        args = json.loads(f["data"].attrs["env_args"])
        args["env_name"] = "Stack"
        f["data"].attrs["env_args"] = json.dumps(args)

    src = _edited(lift_source, tmp_path, rename)
    err = _run_command([str(src), "--num-demos", "2", "--out", str(tmp_path / "o.hdf5")])
    assert "key 'data/env_args/env_name'" in str(err) and "'Stack'" in str(err) and "fix: use a source of" in str(err)


def test_a_source_without_a_successful_demo_is_one_line(lift_source: Path, tmp_path: Path) -> None:
    def truncate(f: h5py.File) -> None:  # every demo stops long before the cube is lifted
        for name in f["data"]:
            d = f["data"][name]
            for key in list(d):
                if key in ("obs", "next_obs", "rewards", "dones"):
                    del d[key]
                else:
                    arr = d[key][:10]
                    del d[key]
                    d[key] = arr
            d.attrs["num_samples"] = 10
        f["data"].attrs["total"] = 10 * len(f["data"])

    src = _edited(lift_source, tmp_path, truncate)
    err = _run_command([str(src), "--num-demos", "2", "--out", str(tmp_path / "o.hdf5")])
    assert str(src) in str(err) and "none of its 4 demos succeeds" in str(err) and "key 'data'" in str(err)
    assert not (tmp_path / "o.hdf5").exists()


def test_an_existing_output_needs_force(lift_source: Path, tmp_path: Path) -> None:
    (tmp_path / "o.hdf5").write_bytes(b"x")
    err = _run_command([str(lift_source), "--num-demos", "2", "--out", str(tmp_path / "o.hdf5")])
    assert "already exists" in str(err) and "--force" in str(err)


def test_init_scale_widens_the_placement_ranges_across_model_loads(lift_source: Path) -> None:
    from demolearn.demos.multiply.placement import WidenedPlacement

    env = _env(lift_source)
    widened = WidenedPlacement(env.env, 3.0)
    for _ in range(2):  # Lift recompiles its model at every reset: the ranges must stay 3x, not grow
        env.reset()
        assert widened.ranges()["ObjectSampler"]["x_range"] == pytest.approx([-0.09, 0.09])
    xs = []
    for seed in range(12):
        env.seed(seed)
        env.reset()
        xs.append(env.env.sim.data.get_body_xpos(env.env.cube.root_body)[0])
    assert np.ptp(xs) > 0.06  # beyond the task's own +-3 cm
    env.close()
