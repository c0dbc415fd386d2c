from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from demolearn.data.arrays import load_demo_arrays
from demolearn.data.hdf5_io import (
    DatasetWriter,
    compute_dones,
    list_demos,
    open_dataset,
    read_env_args,
)
from demolearn.errors import DemolearnError

ENV_ARGS = {"env_name": "Lift", "type": 1, "env_kwargs": {"control_freq": 20}}


def _write(path: Path, lengths: list[int], seed: int = 0) -> list[dict[str, np.ndarray]]:
    rng = np.random.default_rng(seed)
    demos = []
    with DatasetWriter(path, ENV_ARGS, attrs={"task": "lift"}) as w:
        for n in lengths:
            d = {
                "actions": rng.uniform(-1, 1, (n, 7)),
                "states": rng.normal(size=(n, 32)),
                "object": rng.normal(size=(n + 1, 10)),
                "img": rng.integers(0, 255, (n + 1, 8, 8, 3), dtype=np.uint8),
                "success": np.arange(n) == n - 1,
            }
            w.add(
                actions=d["actions"],
                states=d["states"],
                obs={"object": d["object"][:-1], "agentview_image": d["img"][:-1]},
                next_obs={"object": d["object"][1:], "agentview_image": d["img"][1:]},
                rewards=d["success"].astype(float),
                dones=compute_dones(d["success"]),
                model_xml="<mujoco/>",
                attrs={"operator_id": "proficient"},
            )
            demos.append(d)
        w.set_mask("train", ["demo_0", "demo_2"])
        w.set_mask("valid", ["demo_1"])
    return demos


def test_round_trip_matches_robomimic_layout(tmp_path: Path) -> None:
    path = tmp_path / "d.hdf5"
    demos = _write(path, [5, 3, 4])
    with h5py.File(path) as f:
        assert f["data"].attrs["total"] == 12
        assert json.loads(f["data"].attrs["env_args"]) == ENV_ARGS
        g = f["data/demo_1"]
        assert g.attrs["num_samples"] == 3 and g.attrs["model_file"] == "<mujoco/>"
        assert set(g.keys()) == {"actions", "rewards", "dones", "states", "obs", "next_obs"}
        np.testing.assert_array_equal(g["dones"][()], [0, 0, 1])
        assert [n.decode() for n in f["mask/train"][()]] == ["demo_0", "demo_2"]
    with open_dataset(path) as f:
        assert read_env_args(f) == ENV_ARGS
        assert list_demos(f, "train") == ["demo_0", "demo_2"]
    arr = load_demo_arrays(path, ["object", "agentview_image"], filter_key="train", next_obs=True)
    np.testing.assert_array_equal(arr.lengths, [5, 4])
    np.testing.assert_array_equal(arr.starts, [0, 5])
    np.testing.assert_allclose(arr.actions, np.concatenate([demos[0]["actions"], demos[2]["actions"]]), rtol=1e-6)
    np.testing.assert_allclose(arr.obs["object"][5:], demos[2]["object"][:-1], rtol=1e-6)
    np.testing.assert_allclose(arr.next_obs["object"][:5], demos[0]["object"][1:], rtol=1e-6)
    assert arr.obs["agentview_image"].dtype == np.uint8
    np.testing.assert_array_equal(arr.obs["agentview_image"][:5], demos[0]["img"][:-1])
    np.testing.assert_array_equal(arr.rewards, [0, 0, 0, 0, 1, 0, 0, 0, 1])


def test_interrupted_write_leaves_nothing(tmp_path: Path) -> None:
    path = tmp_path / "d.hdf5"
    with pytest.raises(RuntimeError), DatasetWriter(path, ENV_ARGS) as w:
        w.add(
            actions=np.zeros((2, 7)),
            states=np.zeros((2, 3)),
            obs={"object": np.zeros((2, 1))},
            next_obs={"object": np.zeros((2, 1))},
            rewards=np.zeros(2),
            dones=np.zeros(2),
            model_xml="",
        )
        raise RuntimeError("killed")
    assert list(tmp_path.iterdir()) == []


def test_dones_modes() -> None:
    s = np.array([False, True, False, True])
    np.testing.assert_array_equal(compute_dones(s, 0), [0, 1, 0, 1])
    np.testing.assert_array_equal(compute_dones(s, 1), [0, 0, 0, 1])
    np.testing.assert_array_equal(compute_dones(s, 2), [0, 1, 0, 1])
    np.testing.assert_array_equal(compute_dones(np.zeros(3, bool), 2), [0, 0, 1])


def test_missing_key_names_file_demo_and_key(tmp_path: Path) -> None:
    path = tmp_path / "d.hdf5"
    _write(path, [3, 2, 4])  # three demos: its filter keys name demo_0 .. demo_2
    with pytest.raises(DemolearnError, match=r"d\.hdf5: key 'data/demo_0/obs/robot0_eef_pos'"):
        load_demo_arrays(path, ["robot0_eef_pos"])
    with pytest.raises(DemolearnError, match=r"mask/nope"):
        load_demo_arrays(path, ["object"], filter_key="nope")
