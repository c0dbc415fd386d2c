"""`dataset extract-obs` on real demos, raw robosuite / robomimic conversion inputs, and a file laid
out exactly as robomimic 0.3's `dataset_states_to_obs.py` writes it (robosuite 1.4 metadata)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import numpy as np
import pytest

from demolearn.cli import main
from demolearn.envs.object_layout import LAYOUT_FIELD, ObjectLayout, convert_object

OLD_OSC_POSE = {  # robosuite 1.4's controllers/config/osc_pose.json, as robomimic 0.3 files store it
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
OLD_OBS_KEYS = (
    "object",
    "robot0_eef_pos",
    "robot0_eef_quat",
    "robot0_eef_vel_ang",
    "robot0_eef_vel_lin",
    "robot0_gripper_qpos",
    "robot0_gripper_qvel",
    "robot0_joint_pos",
    "robot0_joint_pos_cos",
    "robot0_joint_pos_sin",
    "robot0_joint_vel",
)


def _cli(capsys: pytest.CaptureFixture[str], *argv: object) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def _elsewhere(xml: str) -> str:
    """The model xml as recorded on another machine (absolute asset paths of its robosuite)."""
    import robosuite

    here = os.path.join(os.path.dirname(robosuite.__file__), "models", "assets")
    assert here in xml
    return xml.replace(here, "/home/someone/code/robosuite/robosuite/models/assets")


def _demo(src: h5py.File, i: int, steps: int | None = None) -> tuple[np.ndarray, np.ndarray, str]:
    d = src[f"data/demo_{i}"]
    return d["states"][:steps], d["actions"][:steps], d.attrs["model_file"]


def test_extract_reproduces_recorded_obs(
    capsys: pytest.CaptureFixture[str], lift_dataset: Path, tmp_path: Path
) -> None:
    out = tmp_path / "re.hdf5"
    before = lift_dataset.read_bytes()
    code, text, _ = _cli(
        capsys, "dataset", "extract-obs", lift_dataset, out, "--demos", "2", "--workers", "2", "--done-mode", "1"
    )
    assert code == 0 and "2 demos" in text
    assert lift_dataset.read_bytes() == before
    with h5py.File(lift_dataset) as f, h5py.File(out) as g:
        assert set(g["data"]) == {"demo_0", "demo_1"} and g["data"].attrs["total"] == sum(
            f[f"data/demo_{i}/actions"].shape[0] for i in range(2)
        )
        for name in ("demo_0", "demo_1"):
            a, b = f["data"][name], g["data"][name]
            assert set(b["obs"]) == set(a["obs"]) and set(b["next_obs"]) == set(a["obs"])
            for key in ("object", "robot0_eef_pos", "robot0_gripper_qpos"):  # restore matches recording
                np.testing.assert_allclose(b["obs"][key][()], a["obs"][key][()], atol=5e-3)
                np.testing.assert_allclose(b["next_obs"][key][:-1], a["next_obs"][key][:-1], atol=5e-3)
            np.testing.assert_array_equal(b["rewards"][()], a["rewards"][()])
            dones = b["dones"][()]
            assert dones[-1] == 1 and not dones[:-1].any()  # done mode 1: end of demo only
            np.testing.assert_array_equal(b["actions"][()], a["actions"][()])
            np.testing.assert_array_equal(b["states"][()], a["states"][()])
            assert b.attrs["model_file"] == a.attrs["model_file"] and b.attrs["operator_id"] == "proficient"
        train = {n.decode() for n in f["mask/train"][()]} & {"demo_0", "demo_1"}
        assert {n.decode() for n in g["mask/train"][()]} == train
        env_args = json.loads(g["data"].attrs["env_args"])
        assert env_args["env_kwargs"]["use_camera_obs"] is False and g["data"].attrs["done_mode"] == 1
    code, _, _ = _cli(capsys, "dataset", "info", out)
    assert code == 0


def test_convert_raw_robosuite_demos_with_images(
    capsys: pytest.CaptureFixture[str], lift_dataset: Path, tmp_path: Path
) -> None:
    """robosuite's collect_human_demonstrations.py layout: env + env_info attrs, demo_1.., no obs."""
    raw = tmp_path / "demo.hdf5"
    with h5py.File(lift_dataset) as src, h5py.File(raw, "w") as f:
        grp = f.create_group("data")
        grp.attrs["date"], grp.attrs["time"], grp.attrs["repository_version"] = "7-1-2023", "12:00:00", "1.4.1"
        grp.attrs["env"] = "Lift"
        grp.attrs["env_info"] = json.dumps({"env_name": "Lift", "robots": "Panda", "controller_configs": OLD_OSC_POSE})
        states, actions, xml = _demo(src, 0, steps=6)
        ep = grp.create_group("demo_1")
        ep.attrs["model_file"] = _elsewhere(xml)
        ep.create_dataset("states", data=states)
        ep.create_dataset("actions", data=actions)
    code, out, _ = _cli(capsys, "dataset", "info", raw)
    assert code == 0 and "observations: none" in out
    out_path = tmp_path / "image.hdf5"
    code, text, err = _cli(
        capsys,
        "dataset",
        "extract-obs",
        raw,
        out_path,
        "--cameras",
        "agentview,robot0_eye_in_hand",
        "--image-size",
        "24x32",
    )
    assert code == 0, err
    with h5py.File(out_path) as g:
        d = g["data/demo_0"]
        assert d.attrs["source_demo"] == "demo_1" and d.attrs["num_samples"] == 6
        for group in ("obs", "next_obs"):
            for cam in ("agentview_image", "robot0_eye_in_hand_image"):
                img = d[group][cam][()]
                assert img.dtype == np.uint8 and img.shape == (6, 24, 32, 3) and img.std() > 1
            for key in ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "robot0_joint_pos", "object"):
                assert d[group][key].shape[0] == 6
        np.testing.assert_array_equal(d["obs/agentview_image"][1:], d["next_obs/agentview_image"][:-1])
        np.testing.assert_array_equal(d["dones"][()], [0, 0, 0, 0, 0, 1])
        kw = json.loads(g["data"].attrs["env_args"])["env_kwargs"]
        assert kw["camera_names"] == ["agentview", "robot0_eye_in_hand"]
        assert (kw["camera_heights"], kw["camera_widths"]) == (24, 32) and kw["use_camera_obs"] is True
        assert "env" not in g["data"].attrs and g["data"].attrs["repository_version"] == "1.4.1"
    code, text, _ = _cli(capsys, "dataset", "info", out_path, "--json")
    assert code == 0 and json.loads(text)["obs"]["agentview_image"] == {"shape": [24, 32, 3], "dtype": "uint8"}


def test_convert_robomimic_converted_file(
    capsys: pytest.CaptureFixture[str], lift_dataset: Path, tmp_path: Path
) -> None:
    """robomimic's convert_robosuite.py output: env_args (env_kwargs = env_info), masks, no obs."""
    raw = tmp_path / "converted.hdf5"
    with h5py.File(lift_dataset) as src, h5py.File(raw, "w") as f:
        grp = f.create_group("data")
        env_info = {"env_name": "Lift", "robots": ["Panda"], "controller_configs": OLD_OSC_POSE}
        grp.attrs["env_args"] = json.dumps({"type": 1, "env_name": "Lift", "env_kwargs": env_info}, indent=4)
        total = 0
        for i in (1, 2, 3):
            states, actions, xml = _demo(src, i - 1, steps=5)
            ep = grp.create_group(f"demo_{i}")
            ep.attrs["model_file"], ep.attrs["num_samples"] = xml, 5
            ep.create_dataset("states", data=states)
            ep.create_dataset("actions", data=actions)
            total += 5
        grp.attrs["total"] = total
        f.create_dataset("mask/train", data=np.array(["demo_1", "demo_3"], dtype="S"))
        f.create_dataset("mask/valid", data=np.array(["demo_2"], dtype="S"))
    out = tmp_path / "low_dim.hdf5"
    code, _, err = _cli(capsys, "dataset", "extract-obs", raw, out, "--low-dim-extra")
    assert code == 0, err
    with h5py.File(out) as g:
        assert [n.decode() for n in g["mask/train"][()]] == ["demo_0", "demo_2"]
        assert [n.decode() for n in g["mask/valid"][()]] == ["demo_1"]
        assert g["data/demo_2"].attrs["source_demo"] == "demo_3"
        obs = g["data/demo_1/obs"]
        assert {"cube_pos", "gripper_to_cube_pos", "object", "robot0_eef_vel_lin"} <= set(obs)
        assert not any(k.endswith("proprio-state") for k in obs)
        assert g["data/demo_1/rewards"].shape == (5,) and not g["data/demo_1/rewards"][()].any()


def _robomimic_v03_file(path: Path, src_path: Path, n_demos: int = 3) -> None:
    """Exactly what robomimic 0.3's dataset_states_to_obs.py writes (robosuite 1.4.1 env, 84x84 cameras)."""
    env_meta = {
        "env_name": "Lift",
        "env_version": "1.4.1",
        "type": 1,
        "env_kwargs": {
            "has_renderer": False,
            "has_offscreen_renderer": True,
            "ignore_done": True,
            "use_object_obs": True,
            "use_camera_obs": True,
            "control_freq": 20,
            "controller_configs": OLD_OSC_POSE,
            "robots": ["Panda"],
            "camera_depths": False,
            "camera_heights": 84,
            "camera_widths": 84,
            "reward_shaping": False,
            "camera_names": ["agentview", "robot0_eye_in_hand"],
            "render_gpu_device_id": 0,
        },
    }
    rng = np.random.default_rng(0)
    with h5py.File(src_path) as src, h5py.File(path, "w") as f:
        data_grp = f.create_group("data")
        total = 0
        for i in range(n_demos):
            d = src[f"data/demo_{i}"]
            ep = data_grp.create_group(f"demo_{i}")
            n = d["actions"].shape[0]
            ep.create_dataset("actions", data=np.array(d["actions"][()]))
            ep.create_dataset("states", data=np.array(d["states"][()]))
            ep.create_dataset("rewards", data=np.array(d["rewards"][()]))
            ep.create_dataset("dones", data=np.array(d["dones"][()]))
            for group in ("obs", "next_obs"):
                for k in OLD_OBS_KEYS:
                    value = np.array(d[group][k][()])
                    if k == "object":  # robosuite 1.4 stored Lift's gripper_to_cube_pos as eef - cube
                        value = convert_object(value, "Lift", ObjectLayout.ROBOSUITE_1_5, ObjectLayout.LEGACY)
                    ep.create_dataset(f"{group}/{k}", data=value)
                for cam in ("agentview_image", "robot0_eye_in_hand_image"):
                    ep.create_dataset(f"{group}/{cam}", data=rng.integers(0, 256, (n, 84, 84, 3), dtype=np.uint8))
            ep.attrs["model_file"] = _elsewhere(d.attrs["model_file"])
            ep.attrs["num_samples"] = n
            total += n
        data_grp.attrs["total"] = total
        data_grp.attrs["env_args"] = json.dumps(env_meta, indent=4)
        names = [f"demo_{i}" for i in range(n_demos)]
        f.create_dataset("mask/train", data=np.array(names[:-1], dtype="S"))
        f.create_dataset("mask/valid", data=np.array(names[-1:], dtype="S"))


def test_robomimic_v03_file_works_unmodified(
    capsys: pytest.CaptureFixture[str], lift_dataset: Path, tmp_path: Path
) -> None:
    path = tmp_path / "image_v141.hdf5"
    _robomimic_v03_file(path, lift_dataset)
    before = path.read_bytes()
    code, out, err = _cli(capsys, "dataset", "info", path, "--json")
    assert code == 0, err
    info = json.loads(out)
    assert info["num_demos"] == 3 and info["env_version"] == "1.4.1" and info["filter_keys"] == {"train": 2, "valid": 1}
    assert info["obs"]["agentview_image"] == {"shape": [84, 84, 3], "dtype": "uint8"}
    assert info["obs"]["robot0_eef_vel_lin"]["shape"] == [3] and info["has_next_obs"]

    from demolearn.data.arrays import load_demo_arrays
    from demolearn.train.config import ObsConfig

    keys = (*ObsConfig().low_dim, "agentview_image")
    arrays = load_demo_arrays(path, keys, filter_key="train", next_obs=True, action_dim=7)
    assert len(arrays.demo_names) == 2 and arrays.obs["agentview_image"].dtype == np.uint8

    code, out, err = _cli(
        capsys,
        "train",
        "--algo",
        "bc",
        "--dataset",
        path,
        "--out",
        tmp_path / "run",
        "--quiet",
        "--set",
        "train.num_epochs=1",
        "--set",
        "train.steps_per_epoch=2",
        "--set",
        "train.batch_size=8",
        "--set",
        "eval.every_epochs=0",
    )
    assert code == 0, err
    # the robosuite 1.4 controller config and the other machine's asset paths still replay here
    code, out, err = _cli(capsys, "dataset", "playback", path, "--demos", "1", "--json")
    assert code == 0, err
    assert json.loads(out)["num_success"] == 1
    assert path.read_bytes() == before


def test_extract_keeps_the_sources_layout(
    capsys: pytest.CaptureFixture[str], lift_dataset: Path, tmp_path: Path
) -> None:
    """A robosuite 1.4 file re-extracted here keeps the legacy layout (and records it); --layout picks one."""
    src = tmp_path / "v141.hdf5"
    _robomimic_v03_file(src, lift_dataset, n_demos=1)
    kept, new = tmp_path / "kept.hdf5", tmp_path / "new.hdf5"
    assert _cli(capsys, "dataset", "extract-obs", src, kept)[0] == 0
    code, _, err = _cli(capsys, "dataset", "extract-obs", src, new, "--layout", "robosuite_1_5")
    assert code == 0, err
    with h5py.File(src) as f, h5py.File(kept) as g, h5py.File(new) as h:
        recorded = f["data/demo_0/obs/object"][()]
        np.testing.assert_allclose(g["data/demo_0/obs/object"][()], recorded, atol=5e-3)
        np.testing.assert_allclose(h["data/demo_0/obs/object"][()][:, 7:10], -recorded[:, 7:10], atol=5e-3)
        assert json.loads(g["data"].attrs["env_args"])[LAYOUT_FIELD] == "legacy"
        assert json.loads(h["data"].attrs["env_args"])[LAYOUT_FIELD] == "robosuite_1_5"
    assert "legacy layout (recorded" in _cli(capsys, "dataset", "info", kept)[1]
    code, _, err = _cli(capsys, "dataset", "extract-obs", src, tmp_path / "x.hdf5", "--layout", "v2")
    assert code == 2 and "--layout" in err and len(err.strip().splitlines()) == 1
