"""`dataset convert-layout` and the layout in `dataset info` / `extract-obs` (real files)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from demolearn.cli import main
from demolearn.data.hdf5_io import DatasetWriter, compute_dones
from demolearn.envs.object_layout import LAYOUT_FIELD

CAN_ARGS = {
    "env_name": "PickPlaceCan",
    "type": 1,
    "env_version": "1.5.2",
    "env_kwargs": {"robots": ["Panda"], "control_freq": 20, "use_camera_obs": False},
}


def _run(capsys: pytest.CaptureFixture[str], *argv: object) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _env_args(path: Path) -> dict[str, object]:
    with h5py.File(path) as f:
        return dict(json.loads(f["data"].attrs["env_args"]))


def _objects(path: Path, group: str = "obs") -> np.ndarray:
    with h5py.File(path) as f:
        return np.concatenate([f["data"][n][group]["object"][()] for n in sorted(f["data"])])


def _can_file(path: Path, env_args: dict[str, object], object_dim: int = 14) -> Path:
    """A synthetic Can-env file (conversion needs no simulator): fields numbered so moves show."""
    rng = np.random.default_rng(0)
    with DatasetWriter(path, env_args) as w:
        for _ in range(2):
            obj = rng.normal(size=(7, object_dim))
            success = np.arange(6) == 5
            w.add(
                actions=rng.uniform(-1, 1, (6, 7)),
                states=rng.normal(size=(6, 20)),
                obs={"object": obj[:-1]},
                next_obs={"object": obj[1:]},
                rewards=success.astype(float),
                dones=compute_dones(success),
                model_xml="<mujoco/>",
            )
    return path


def test_lift_to_legacy_and_back(capsys: pytest.CaptureFixture[str], lift_dataset: Path, tmp_path: Path) -> None:
    before = _digest(lift_dataset)
    code, out, _ = _run(capsys, "dataset", "info", lift_dataset)
    assert code == 0 and "layout:   object in the robosuite_1_5 layout (recorded" in out
    legacy = tmp_path / "legacy.hdf5"
    code, out, err = _run(capsys, "dataset", "convert-layout", lift_dataset, legacy, "--to", "legacy")
    assert code == 0, err
    assert "robosuite_1_5 -> legacy" in out
    new, old = _objects(lift_dataset), _objects(legacy)
    np.testing.assert_array_equal(old[:, :7], new[:, :7])  # cube pose unchanged
    np.testing.assert_array_equal(old[:, 7:10], -new[:, 7:10])  # eef - cube instead of cube - eef
    np.testing.assert_array_equal(_objects(legacy, "next_obs")[:, 7:10], -_objects(lift_dataset, "next_obs")[:, 7:10])
    assert _env_args(legacy)[LAYOUT_FIELD] == "legacy"
    code, out, _ = _run(capsys, "dataset", "info", legacy)
    assert "object in the legacy layout" in out
    back = tmp_path / "back.hdf5"
    assert _run(capsys, "dataset", "convert-layout", legacy, back, "--to", "robosuite_1_5")[0] == 0
    np.testing.assert_array_equal(_objects(back), new)
    assert _digest(lift_dataset) == before  # the input is never touched


def test_can_permutation_and_wrong_stamp(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    src = _can_file(tmp_path / "can.hdf5", CAN_ARGS)  # stamped 1.5.2, no explicit field: robosuite_1_5
    code, out, _ = _run(capsys, "dataset", "info", src, "--quick")
    assert "robosuite_1_5 layout (from env_version" in out
    out_path = tmp_path / "legacy.hdf5"
    assert _run(capsys, "dataset", "convert-layout", src, out_path, "--to", "legacy")[0] == 0
    new, old = _objects(src), _objects(out_path)
    # 1.5: to_eef pos, quat, pos, quat -> legacy: pos, quat, to_eef pos, quat
    np.testing.assert_array_equal(old[:, 0:7], new[:, 7:14])
    np.testing.assert_array_equal(old[:, 7:14], new[:, 0:7])
    # a file stamped 1.5.2 whose object really is legacy-ordered: --from says so, and it becomes 1.5
    fixed = tmp_path / "fixed.hdf5"
    code, out, err = _run(capsys, "dataset", "convert-layout", src, fixed, "--from", "legacy", "--to", "robosuite_1_5")
    assert code == 0, err
    assert "legacy -> robosuite_1_5" in out and "stamped robosuite_1_5" in out
    np.testing.assert_array_equal(_objects(fixed)[:, 7:14], new[:, 0:7])
    assert _env_args(fixed)[LAYOUT_FIELD] == "robosuite_1_5"
    # a 1.4 stamp without the explicit field reads as legacy
    old_stamp = _can_file(tmp_path / "v14.hdf5", {**CAN_ARGS, "env_version": "1.4.1"})
    assert "legacy layout (from env_version" in _run(capsys, "dataset", "info", old_stamp, "--quick")[1]


def test_bad_conversions_are_one_line(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    src = _can_file(tmp_path / "can.hdf5", CAN_ARGS)
    before = _digest(src)
    exists = tmp_path / "exists.hdf5"
    exists.write_bytes(b"keep me")
    cases = [
        (("--to", "bogus"), "--to"),
        (("--to", "legacy", "--from", "nope"), "--from"),
    ]
    for extra, key in cases:
        code, _, err = _run(capsys, "dataset", "convert-layout", src, tmp_path / "o.hdf5", *extra)
        assert code == 2 and len(err.strip().splitlines()) == 1 and key in err, err
    code, _, err = _run(capsys, "dataset", "convert-layout", src, exists, "--to", "legacy")
    assert code == 2 and "already exists" in err and exists.read_bytes() == b"keep me"
    wrong = _can_file(tmp_path / "wrong.hdf5", CAN_ARGS, object_dim=10)
    code, _, err = _run(capsys, "dataset", "convert-layout", wrong, tmp_path / "w.hdf5", "--to", "legacy")
    assert code == 2 and "data/demo_0/obs/object" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "w.hdf5").exists() and not list(tmp_path.glob(".w.hdf5.tmp-*"))
    assert _digest(src) == before
