"""`demolearn dataset info / validate / split / subset / merge / playback` on real generated demos."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from demolearn.cli import main


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def _masks(path: Path) -> dict[str, list[str]]:
    with h5py.File(path) as f:
        return {k: [n.decode() for n in f["mask"][k][()]] for k in f["mask"]}


@pytest.fixture()
def three_operators(lift_dataset: Path, tmp_path: Path) -> Path:
    """The 12 demos relabelled as 3 operators x 4 demos of tiers worse / okay / better."""
    path = tmp_path / "mh.hdf5"
    shutil.copyfile(lift_dataset, path)
    with h5py.File(path, "a") as f:
        for i in range(12):
            op, tier = [("worse_1", "worse"), ("okay_1", "okay"), ("better_1", "better")][i // 4]
            f[f"data/demo_{i}"].attrs["operator_id"] = op
            f[f"data/demo_{i}"].attrs["tier"] = tier
    return path


def test_info_text_and_json(capsys: pytest.CaptureFixture[str], lift_dataset: Path) -> None:
    before = lift_dataset.read_bytes()
    code, out, _ = _run(capsys, "dataset", "info", lift_dataset)
    assert code == 0
    assert "demos:    12" in out and "Lift" in out and "robot0_eef_pos" in out and "(3,)" in out
    assert "train" in out and "±" in out and "by tier:" in out
    code, out, _ = _run(capsys, "dataset", "info", lift_dataset, "--json")
    assert code == 0
    info = json.loads(out)
    with h5py.File(lift_dataset) as f:
        lengths = [f["data"][n]["actions"].shape[0] for n in f["data"]]
        acts = np.concatenate([f["data"][n]["actions"][()] for n in f["data"]])
        n_train = len(f["mask/train"][()])
    assert info["num_demos"] == 12 and info["num_samples"] == sum(lengths)
    assert info["obs"]["object"] == {"shape": [10], "dtype": "float64"}
    assert info["obs"]["robot0_eef_quat"]["shape"] == [4]
    assert info["filter_keys"]["train"] == n_train and info["filter_keys"]["valid"] == 12 - n_train
    np.testing.assert_allclose(info["actions"]["min"], acts.min(axis=0))
    np.testing.assert_allclose(info["actions"]["max"], acts.max(axis=0))
    assert info["length"]["all"]["mean"] == pytest.approx(np.mean(lengths))
    assert info["length"]["all"]["std"] == pytest.approx(np.std(lengths))
    assert info["length"]["by_tier"]["better"]["count"] == 12
    assert info["length"]["by_filter_key"]["train"]["count"] == n_train
    code, out, _ = _run(capsys, "dataset", "validate", lift_dataset)
    assert code == 0 and "ok" in out
    assert lift_dataset.read_bytes() == before


def test_split_is_per_operator(capsys: pytest.CaptureFixture[str], three_operators: Path) -> None:
    old = _masks(three_operators)
    before = three_operators.read_bytes()
    code, _, err = _run(capsys, "dataset", "split", three_operators, "--ratio", "0.25", "--seed", "4")
    assert code == 2 and "filter key 'train' exists" in err and "--force" in err  # generated: it has a split
    assert three_operators.read_bytes() == before
    code, out, _ = _run(capsys, "dataset", "split", three_operators, "--ratio", "0.25", "--seed", "4", "--force")
    assert code == 0 and "train: 9 demos" in out and "valid: 3 demos" in out
    masks = _masks(three_operators)
    train, valid = set(masks["train"]), set(masks["valid"])
    assert not train & valid and len(train | valid) == 12
    assert sorted(int(n.split("_")[1]) // 4 for n in valid) == [0, 1, 2]  # one per operator
    assert masks["20_percent"] == old["20_percent"]  # other keys untouched
    # split of a filter key -> K_train / K_valid, deterministic in the seed
    code, _, _ = _run(capsys, "dataset", "split", three_operators, "--filter-key", "train", "--ratio", "0.34")
    assert code == 0
    masks2 = _masks(three_operators)
    assert set(masks2["train_train"]) | set(masks2["train_valid"]) == train
    assert len(masks2["train_valid"]) == 3
    # per-operator tiers in info
    code, out, _ = _run(capsys, "dataset", "info", three_operators, "--json")
    info = json.loads(out)
    assert set(info["length"]["by_tier"]) == {"worse", "okay", "better"}
    assert info["length"]["by_operator"]["okay_1"]["count"] == 4


def test_subset_fraction_and_tier(capsys: pytest.CaptureFixture[str], three_operators: Path) -> None:
    code, out, _ = _run(capsys, "dataset", "subset", three_operators, "--fraction", "0.5", "--name", "half")
    assert code == 0 and "'half': 6 demos" in out
    half = _masks(three_operators)["half"]
    assert sorted(int(n.split("_")[1]) // 4 for n in half) == [0, 0, 1, 1, 2, 2]
    code, out, _ = _run(capsys, "dataset", "subset", three_operators, "--tier", "okay")
    assert code == 0 and _masks(three_operators)["okay"] == ["demo_4", "demo_5", "demo_6", "demo_7"]
    code, _, err = _run(capsys, "dataset", "subset", three_operators, "--tier", "expert")
    assert code == 2 and "no demo has tier 'expert'" in err and "okay" in err
    code, out, _ = _run(capsys, "dataset", "subset", three_operators, "--exclude", "demo_3,demo_9", "--name", "clean")
    assert code == 0 and len(_masks(three_operators)["clean"]) == 10
    assert not {"demo_3", "demo_9"} & set(_masks(three_operators)["clean"])
    code, _, err = _run(capsys, "dataset", "subset", three_operators, "--exclude", "demo_99", "--name", "x")
    assert code == 2 and "data/demo_99" in err


def test_merge_renumbers_and_carries_filter_keys(
    capsys: pytest.CaptureFixture[str], lift_dataset: Path, three_operators: Path, tmp_path: Path
) -> None:
    out = tmp_path / "merged.hdf5"
    code, text, _ = _run(capsys, "dataset", "merge", out, lift_dataset, three_operators)
    assert code == 0 and "24 demos" in text
    a, m = _masks(lift_dataset), _masks(out)
    assert m["train"] == sorted(
        a["train"] + [f"demo_{int(n.split('_')[1]) + 12}" for n in a["train"]], key=lambda n: int(n.split("_")[1])
    )
    with h5py.File(out) as f, h5py.File(three_operators) as g, h5py.File(lift_dataset) as h:
        assert f["data"].attrs["total"] == 2 * h["data"].attrs["total"]
        assert json.loads(f["data"].attrs["env_args"]) == json.loads(h["data"].attrs["env_args"])
        np.testing.assert_array_equal(f["data/demo_17/actions"][()], g["data/demo_5/actions"][()])
        np.testing.assert_array_equal(f["data/demo_17/obs/object"][()], g["data/demo_5/obs/object"][()])
        assert f["data/demo_17"].attrs["operator_id"] == "okay_1"
        assert f["data/demo_17"].attrs["source_demo"] == "demo_5"
        assert f["data/demo_17"].attrs["model_file"] == g["data/demo_5"].attrs["model_file"]
    code, _, _ = _run(capsys, "dataset", "info", out)
    assert code == 0
    # env_args must match
    other = tmp_path / "other.hdf5"
    shutil.copyfile(lift_dataset, other)
    with h5py.File(other, "a") as f:
        args = json.loads(f["data"].attrs["env_args"])
        args["env_kwargs"]["control_freq"] = 10
        f["data"].attrs["env_args"] = json.dumps(args)
    before = other.read_bytes()
    code, _, err = _run(capsys, "dataset", "merge", tmp_path / "bad.hdf5", lift_dataset, other)
    line = err.strip().splitlines()[-1]
    assert code == 2 and "other.hdf5" in line and "control_freq" in line and "fix:" in line
    assert not (tmp_path / "bad.hdf5").exists() and other.read_bytes() == before
    code, _, err = _run(capsys, "dataset", "merge", lift_dataset, lift_dataset, other)
    assert code == 2 and "output is also an input" in err


def test_playback_actions_reports_zero_drift(capsys: pytest.CaptureFixture[str], lift_dataset: Path) -> None:
    code, out, _ = _run(capsys, "dataset", "playback", lift_dataset, "--use-actions", "--demos", "2", "--json")
    assert code == 0
    summary = json.loads(out)
    assert summary["num_demos"] == 2 and summary["num_success"] == 2
    assert summary["max_drift"] < 1e-9
    assert all(d["success"] and d["recorded_success"] for d in summary["demos"])


def test_playback_states_with_video(capsys: pytest.CaptureFixture[str], lift_dataset: Path, tmp_path: Path) -> None:
    short = tmp_path / "short.hdf5"  # 4 steps of one demo: rendering is slow on CPU
    with h5py.File(lift_dataset) as f, h5py.File(short, "w") as g:
        g.create_group("data").attrs["env_args"] = f["data"].attrs["env_args"]
        d = g.create_group("data/demo_0")
        d.attrs["model_file"] = f["data/demo_0"].attrs["model_file"]
        for k in ("states", "actions"):
            d[k] = f["data/demo_0"][k][:4]
    video = tmp_path / "replay.mp4"
    code, out, _ = _run(capsys, "dataset", "playback", short, "--video", video, "--video-size", "48")
    assert code == 0 and "replayed 1 demos by states" in out and "success no" in out
    assert video.stat().st_size > 1000
    import imageio

    frames = imageio.mimread(video)
    assert len(frames) == 5 and frames[0].shape == (48, 48, 3) and frames[0].std() > 0
