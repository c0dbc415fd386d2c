"""Bad input: one clear line naming file / key / fix, exit code 2."""

from __future__ import annotations

import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from demolearn.cli import main


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str]:
    code = main(list(argv))
    err = capsys.readouterr().err.strip().splitlines()
    return code, err[-1] if err else ""


def test_missing_dataset(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code, line = _run(capsys, "train", "--dataset", str(tmp_path / "nope.hdf5"))
    assert code == 2
    assert "nope.hdf5" in line and "not found" in line and "fix:" in line


def test_unknown_task(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code, line = _run(capsys, "generate", "--task", "stack", "--out", str(tmp_path / "x.hdf5"))
    assert code == 2 and "unknown task 'stack'" in line and "lift" in line
    assert not (tmp_path / "x.hdf5").exists()


def test_missing_observation_key(capsys: pytest.CaptureFixture[str], lift_dataset: Path, tmp_path: Path) -> None:
    code, line = _run(capsys, "train", "--dataset", str(lift_dataset), "--out", str(tmp_path / "r"),
                      "--set", "obs.low_dim=robot0_eef_pos,cube_color")
    assert code == 2 and "cube_color" in line and "lift_small.hdf5" in line and "fix:" in line


def test_action_dimension_mismatch(capsys: pytest.CaptureFixture[str], lift_dataset: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad.hdf5"
    shutil.copyfile(lift_dataset, bad)
    with h5py.File(bad, "a") as f:  # a Transport-sized (14-dim) action stream on a Lift env
        for name in f["data"]:
            acts = f["data"][name]["actions"][()]
            del f["data"][name]["actions"]
            f["data"][name]["actions"] = np.concatenate([acts, acts], axis=1)
    before = bad.read_bytes()
    code, line = _run(capsys, "train", "--dataset", str(bad), "--out", str(tmp_path / "r"))
    assert code == 2 and "14" in line and "7" in line and "actions" in line
    assert bad.read_bytes() == before  # input never modified
