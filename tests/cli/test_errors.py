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
    code, line = _run(
        capsys,
        "train",
        "--dataset",
        str(lift_dataset),
        "--out",
        str(tmp_path / "r"),
        "--set",
        "obs.low_dim=robot0_eef_pos,cube_color",
    )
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


# ------------------------------------------------------------------------------- one line, always
def _one_line(capsys: pytest.CaptureFixture[str], code: int, argv: list[str]) -> str:
    got = main(argv)
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert got == code and len(lines) == 1 and lines[0].startswith("demolearn: error: "), (got, cap.err)
    assert "Traceback" not in cap.out + cap.err
    return lines[0]


def test_an_internal_error_is_one_line_with_its_traceback_in_a_file(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """A bug (here: the dataset summary raising a plain RuntimeError) is exit 1 and one line naming a
    file that holds the full traceback."""
    import tempfile

    import demolearn.data.info
    from tests.data.test_bad_input import _tiny

    def broken(*args: object, **kwargs: object) -> None:
        raise RuntimeError("an unexpected bug\nwith a second line")

    monkeypatch.setattr(demolearn.data.info, "dataset_info", broken)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    line = _one_line(capsys, 1, ["dataset", "info", str(_tiny(tmp_path / "d.hdf5"))])
    assert "internal error: RuntimeError: an unexpected bug with a second line (traceback in " in line, line
    saved = Path(line.split("traceback in ")[1].split(";")[0])
    assert saved.parent == tmp_path and saved.name.startswith("demolearn-traceback-")
    text = saved.read_text()
    assert "Traceback (most recent call last)" in text and "in broken" in text and "dataset info" in text


@pytest.mark.parametrize(
    ("error", "code", "expect"),
    [
        (PermissionError(13, "Permission denied", "/data/locked.hdf5"), 2, "/data/locked.hdf5: permission denied"),
        (OSError(28, "No space left on device", "/data/runs"), 1, "/data/runs: no space left on the device"),
        (
            OSError("Can't write data (file write failed: errno = 28, error message = 'No space left on device')"),
            1,
            "no space left on the device",
        ),
    ],
)
def test_a_file_system_error_is_one_line_naming_the_path(
    error: OSError,
    code: int,
    expect: str,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    tmp_path: Path,
) -> None:
    import demolearn.data.info
    from tests.data.test_bad_input import _tiny

    def failing(*args: object, **kwargs: object) -> None:
        raise error

    monkeypatch.setattr(demolearn.data.info, "dataset_info", failing)
    line = _one_line(capsys, code, ["dataset", "info", str(_tiny(tmp_path / "d.hdf5"))])
    assert expect in line and "(fix: " in line, line


def test_a_full_disk_while_training_is_one_line(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """torch.save reports a failed write as a RuntimeError ("unexpected pos"); on a full disk it is ENOSPC."""
    import shutil as sh

    import torch

    from tests.data.test_bad_input import _tiny

    def full(*args: object, **kwargs: object) -> None:
        raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 64 vs 0")

    monkeypatch.setattr(torch, "save", full)
    monkeypatch.setattr(sh, "disk_usage", lambda p: sh._ntuple_diskusage(10**9, 10**9, 0))  # type: ignore[attr-defined]
    line = _one_line(
        capsys,
        1,
        [
            "train",
            "--dataset",
            str(_tiny(tmp_path / "d.hdf5")),
            "--out",
            str(tmp_path / "run"),
            "--algo",
            "bc",
            "--quiet",
            *SMALL,
        ],
    )
    assert "no space left on the device" in line and "checkpoints" in line, line


SMALL = [
    "--set",
    "obs.low_dim=object,robot0_eef_pos",
    "--set",
    "train.num_epochs=1",
    "--set",
    "train.steps_per_epoch=2",
    "--set",
    "eval.every_epochs=0",
    "--set",
    "train.num_threads=1",
]


def test_a_run_that_fails_before_its_first_epoch_leaves_no_folder(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """The next `train` into the same --out starts, instead of refusing a half-made run folder."""
    import demolearn.train.loop
    from tests.data.test_bad_input import _tiny

    ds, out = _tiny(tmp_path / "d.hdf5"), tmp_path / "runs" / "r"
    argv = ["train", "--dataset", str(ds), "--out", str(out), "--algo", "bc", "--quiet", *SMALL]
    real = demolearn.train.loop._setup

    def fails(*args: object, **kwargs: object) -> None:
        raise MemoryError

    monkeypatch.setattr(demolearn.train.loop, "_setup", fails)
    assert "out of memory" in _one_line(capsys, 1, argv)
    assert not out.exists() and (tmp_path / "runs").is_dir()
    monkeypatch.setattr(demolearn.train.loop, "_setup", real)
    assert main(argv) == 0, capsys.readouterr().err
    assert (out / "checkpoints" / "last.pt").is_file()


def _checkpoint(path: Path, **changes: object) -> Path:
    import json

    import torch

    payload: dict[str, object] = {
        "format": "demolearn.checkpoint",
        "version": 1,
        "algo_state": {"nets": {}},
        "metadata": json.dumps(
            {
                "algo": "bc",
                "config": {},
                "obs_specs": [],
                "obs_stats": {},
                "action_dim": 7,
                "epoch": 1,
                "env_args": None,
            }
        ),
    }
    payload.update(changes)
    payload = {k: v for k, v in payload.items() if v is not None}
    torch.save(payload, path)
    return path


@pytest.mark.parametrize(
    ("changes", "expect"),
    [
        ({"metadata": None}, "has no metadata string"),
        ({"metadata": "{not json"}, "metadata is not valid JSON"),
        ({"metadata": "[1, 2]"}, "metadata is not a JSON object"),
        ({"metadata": '{"algo": "bc"}'}, "key 'metadata/config'"),
        ({"version": "one"}, "checkpoint version is 'one', not an integer"),
        ({"version": 99}, "newer than this demolearn"),
        ({"algo_state": None}, "has no algo_state"),
    ],
)
def test_bad_checkpoint_metadata_is_one_line(
    changes: dict[str, object], expect: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    ck = _checkpoint(tmp_path / "ck.pt", **changes)
    line = _one_line(capsys, 2, ["eval", str(ck), "--episodes", "1"])
    assert expect in line and str(ck) in line and "(fix: " in line, line


@pytest.mark.parametrize("text", ["[1, 2]", '"a string"', '{"algo": "bc", "algo_config": [1]}'])
def test_config_that_is_not_a_json_object_is_one_line(
    text: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    cfg = tmp_path / "config.json"
    cfg.write_text(text)
    line = _one_line(capsys, 2, ["train", "--config", str(cfg), "--out", str(tmp_path / "r")])
    assert "not a JSON object" in line and str(cfg) in line, line
    assert not (tmp_path / "r").exists()
