"""Training faults: a NaN loss, a resume that changed something, a folder that holds another run."""

from __future__ import annotations

import fcntl
import json
import math
import os
import shutil
from pathlib import Path

import h5py
import pytest
import torch

from demolearn.cli import main
from demolearn.train.checkpoint import load_checkpoint
from demolearn.train.state import finite_or_none, strict_json

QUICK = [
    "--algo",
    "bc",
    "--seed",
    "0",
    "--quiet",
    "--set",
    "train.num_epochs=2",
    "--set",
    "train.steps_per_epoch=4",
    "--set",
    "train.batch_size=8",
    "--set",
    "eval.every_epochs=0",
    "--set",
    "train.num_threads=1",
    "--set",
    "algo_config.actor_layers=[16]",
]


def _train(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, list[str]]:
    code = main(["train", *args])
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    return code, err


def test_nan_loss_stops_with_one_line_and_last_pt_stays_good(
    lift_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    run = tmp_path / "run"
    monkeypatch.setenv("DEMOLEARN_FAULT_NAN_AT", "2:3")
    code, err = _train(capsys, "--dataset", str(lift_dataset), "--out", str(run), *QUICK)
    assert code == 2
    assert len(err) == 1 and "epoch 2, step 3" in err[0] and "nan" in err[0], err
    last = load_checkpoint(run / "checkpoints" / "last.pt")
    assert last.epoch == 1
    assert all(torch.isfinite(t).all() for t in last.algo_state["nets"].values() if t.is_floating_point())
    rows = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in rows] == [1]


def test_strict_json_writes_null_for_non_finite() -> None:
    text = strict_json({"a": float("nan"), "b": [1.0, float("inf")], "c": {"d": -float("inf")}, "e": 2.5})
    assert json.loads(text) == {"a": None, "b": [1.0, None], "c": {"d": None}, "e": 2.5}
    assert finite_or_none(math.nan) is None


def test_resume_refuses_a_changed_setting_and_allows_more_epochs(
    lift_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    assert _train(capsys, "--dataset", str(lift_dataset), "--out", str(run), *QUICK)[0] == 0
    code, err = _train(capsys, "--resume", str(run), "--set", "train.batch_size=4")
    assert code == 2 and len(err) == 1 and "train.batch_size" in err[0] and "8" in err[0], err
    code, err = _train(capsys, "--resume", str(run), "--set", "train.lr=0.5")
    assert code == 2 and len(err) == 1 and "lr" in err[0], err
    assert load_checkpoint(run / "checkpoints" / "last.pt").epoch == 2  # nothing trained, nothing lost
    code, err = _train(capsys, "--resume", str(run), "--set", "train.num_epochs=3")
    assert code == 0, err
    assert load_checkpoint(run / "checkpoints" / "last.pt").epoch == 3


def test_resume_refuses_a_changed_dataset(
    lift_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data, run = tmp_path / "data.hdf5", tmp_path / "run"
    shutil.copyfile(lift_dataset, data)
    assert _train(capsys, "--dataset", str(data), "--out", str(run), *QUICK)[0] == 0
    with h5py.File(data, "a") as f:  # regenerated / edited under the run
        f["data"].attrs["edited"] = 1
    code, err = _train(capsys, "--resume", str(run), "--set", "train.num_epochs=3")
    assert code == 2 and len(err) == 1 and "dataset" in err[0] and "changed" in err[0], err
    moved = tmp_path / "moved.hdf5"  # the same bytes at another path resume fine
    shutil.copyfile(lift_dataset, moved)
    shutil.copyfile(lift_dataset, data)
    code, err = _train(capsys, "--resume", str(run), "--set", f"dataset={moved}", "--set", "train.num_epochs=3")
    assert code == 0, err


def test_a_new_run_refuses_a_folder_that_holds_one(
    lift_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    assert _train(capsys, "--dataset", str(lift_dataset), "--out", str(run), *QUICK)[0] == 0
    before = (run / "checkpoints" / "last.pt").read_bytes()
    code, err = _train(capsys, "--dataset", str(lift_dataset), "--out", str(run), *QUICK)
    assert code == 2 and len(err) == 1 and "--force" in err[0] and str(run) in err[0], err
    assert (run / "checkpoints" / "last.pt").read_bytes() == before
    (run / "stray.txt").write_text("left by someone")
    assert _train(capsys, "--dataset", str(lift_dataset), "--out", str(run), "--force", *QUICK)[0] == 0
    assert not (run / "stray.txt").exists()


def test_two_trainers_cannot_share_a_folder(
    lift_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    assert _train(capsys, "--dataset", str(lift_dataset), "--out", str(run), *QUICK)[0] == 0
    with open(run / ".lock", "a+") as held:  # another trainer holds the folder
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        held.seek(0)
        held.truncate()
        held.write("424242")
        held.flush()
        code, err = _train(capsys, "--resume", str(run), "--set", "train.num_epochs=3")
        assert code == 2 and len(err) == 1 and "another trainer" in err[0] and "424242" in err[0], err
        code, err = _train(capsys, "--dataset", str(lift_dataset), "--out", str(run), "--force", *QUICK)
        assert code == 2 and "another trainer" in err[0], err
    assert (run / "checkpoints" / "last.pt").is_file()


def test_set_lr_applies_through_config(lift_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    first, second = tmp_path / "a", tmp_path / "b"
    assert _train(capsys, "--dataset", str(lift_dataset), "--out", str(first), *QUICK)[0] == 0
    code, err = _train(
        capsys, "--config", str(first / "config.json"), "--out", str(second), "--quiet", "--set", "train.lr=0.0005"
    )
    assert code == 0, err
    cfg = json.loads((second / "config.json").read_text())
    assert cfg["train"]["lr"] == cfg["algo_config"]["lr"] == 0.0005


def test_interrupted_writes_leave_no_temp_files(tmp_path: Path) -> None:
    from demolearn.fileio import atomic_save

    target = tmp_path / "x.json"
    target.write_text("old")

    def fail(tmp: Path) -> None:
        tmp.write_text("half")
        raise OSError("disk full")

    with pytest.raises(OSError):
        atomic_save(target, fail)
    assert target.read_text() == "old"
    assert os.listdir(tmp_path) == ["x.json"]
