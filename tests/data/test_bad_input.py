"""Bad input through the CLI: one line naming file, demo, key and fix; exit code 2; input unchanged."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest

from demolearn.cli import main
from demolearn.data.hdf5_io import DatasetWriter, compute_dones

ENV_ARGS = {
    "env_name": "Lift",
    "type": 1,
    "env_version": "1.5.2",
    "env_kwargs": {"robots": ["Panda"], "control_freq": 20, "use_camera_obs": False},
}


def _tiny(path: Path, *, images: bool = False, n_demos: int = 3, steps: int = 5) -> Path:
    """A small synthetic dataset in robomimic's layout (no simulator needed)."""
    rng = np.random.default_rng(0)
    with DatasetWriter(path, ENV_ARGS, attrs={"task": "lift"}) as w:
        for i in range(n_demos):
            obs = {"object": rng.normal(size=(steps + 1, 10)), "robot0_eef_pos": rng.normal(size=(steps + 1, 3))}
            if images:
                obs["agentview_image"] = rng.integers(0, 255, (steps + 1, 16, 16, 3), dtype=np.uint8)
            success = np.arange(steps) == steps - 1
            w.add(
                actions=rng.uniform(-1, 1, (steps, 7)),
                states=rng.normal(size=(steps, 32)),
                obs={k: v[:-1] for k, v in obs.items()},
                next_obs={k: v[1:] for k, v in obs.items()},
                rewards=success.astype(float),
                dones=compute_dones(success),
                model_xml="<mujoco/>",
                attrs={"operator_id": f"op_{i % 2}"},
            )
        w.set_mask("train", ["demo_0", "demo_1"])
        w.set_mask("valid", ["demo_2"])
    return path


def _replace(f: h5py.File, key: str, value: np.ndarray) -> None:
    del f[key]
    f[key] = value


def _cli(capsys: pytest.CaptureFixture[str], *argv: object) -> tuple[int, str]:
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err.strip().splitlines()
    return code, err[-1] if err else ""


def _check(capsys: pytest.CaptureFixture[str], path: Path, argv: list[object], *expect: str) -> str:
    before = path.read_bytes() if path.is_file() else None
    code, line = _cli(capsys, *argv)
    assert code == 2, line
    assert line.startswith("demolearn: error: ") and str(path) in line and "(fix: " in line, line
    for e in expect:
        assert e in line, f"{e!r} not in {line!r}"
    if before is not None:
        assert path.read_bytes() == before, "the input file must not be modified"
    assert not list(path.parent.glob(".*.tmp-*")), "no temp files left behind"
    return line


def _edit(fn: Callable[[h5py.File], None]) -> Callable[[Path], None]:
    def mutate(path: Path) -> None:
        with h5py.File(path, "a") as f:
            fn(f)

    return mutate


def _nan_actions(f: h5py.File) -> None:
    a = f["data/demo_1/actions"][()]
    a[3, 2] = np.nan
    _replace(f, "data/demo_1/actions", a)


def _inf_obs(f: h5py.File) -> None:
    a = f["data/demo_2/obs/object"][()]
    a[1, 0] = np.inf
    _replace(f, "data/demo_2/obs/object", a)


def _short_obs(f: h5py.File) -> None:
    _replace(f, "data/demo_1/obs/robot0_eef_pos", f["data/demo_1/obs/robot0_eef_pos"][:-1])


def _wide_actions(f: h5py.File) -> None:
    _replace(f, "data/demo_0/actions", np.zeros((5, 14)))


def _set_env(name: str) -> Callable[[h5py.File], None]:
    def fn(f: h5py.File) -> None:
        f["data"].attrs["env_args"] = json.dumps({**ENV_ARGS, "env_name": name})

    return fn


def _float_images(f: h5py.File) -> None:
    _replace(f, "data/demo_0/obs/agentview_image", f["data/demo_0/obs/agentview_image"][()].astype(np.float32))


def _chw_images(f: h5py.File) -> None:
    _replace(
        f,
        "data/demo_0/next_obs/agentview_image",
        np.ascontiguousarray(f["data/demo_0/next_obs/agentview_image"][()].transpose(0, 3, 1, 2)),
    )


CASES = {
    # name: (mutation, images?, expected substrings)
    "missing_actions": (
        _edit(lambda f: f.__delitem__("data/demo_1/actions")),
        False,
        ("data/demo_1/actions", "is missing"),
    ),
    "missing_demos": (_edit(lambda f: [f.__delitem__(f"data/demo_{i}") for i in range(3)]), False, ("has no demos",)),
    "missing_data_group": (_edit(lambda f: f.move("data", "stuff")), False, ("key 'data'", "no 'data' group")),
    "obs_length_mismatch": (_edit(_short_obs), False, ("data/demo_1/obs/robot0_eef_pos", "4 steps", "5")),
    "num_samples_mismatch": (
        _edit(lambda f: f["data/demo_2"].attrs.__setitem__("num_samples", 9)),
        False,
        ("data/demo_2/num_samples", "num_samples=9", "5 rows"),
    ),
    "nan_actions": (_edit(_nan_actions), False, ("data/demo_1/actions", "NaN or inf", "step 3")),
    "inf_obs": (_edit(_inf_obs), False, ("data/demo_2/obs/object", "NaN or inf")),
    "unknown_env": (
        _edit(_set_env("StackNine")),
        False,
        ("data/env_args/env_name", "unknown robosuite env 'StackNine'"),
    ),
    "mask_missing_demo": (
        _edit(lambda f: _replace(f, "mask/valid", np.array([b"demo_7"]))),
        False,
        ("mask/valid", "missing demo 'demo_7'"),
    ),
    "mask_names_a_demo_twice": (
        _edit(lambda f: _replace(f, "mask/train", np.array([b"demo_0", b"demo_1", b"demo_0"]))),
        False,
        ("mask/train", "names demo 'demo_0' twice"),
    ),
    "wrong_action_dim": (_edit(_wide_actions), False, ("data/demo_0/actions", "14-dim", "takes 7")),
    "float_images": (_edit(_float_images), True, ("data/demo_0/obs/agentview_image", "uint8 HWC", "float32")),
    "chw_images": (_edit(_chw_images), True, ("data/demo_0/next_obs/agentview_image", "uint8 HWC", "(5, 3, 16, 16)")),
    "bad_env_json": (
        _edit(lambda f: f["data"].attrs.__setitem__("env_args", "{not json")),
        False,
        ("data/env_args", "not valid JSON"),
    ),
    "total_mismatch": (
        _edit(lambda f: f["data"].attrs.__setitem__("total", 99)),
        False,
        ("data/total", "total=99", "15 samples"),
    ),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_info_rejects(case: str, capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    mutate, images, expect = CASES[case]
    path = _tiny(tmp_path / f"{case}.hdf5", images=images)
    mutate(path)
    _check(capsys, path, ["dataset", "info", path], *expect)
    code, _ = _cli(capsys, "dataset", "validate", path)
    assert code == 2


def test_validate_lists_every_problem(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = _tiny(tmp_path / "many.hdf5")
    _edit(_nan_actions)(path)
    _edit(_short_obs)(path)
    _edit(lambda f: f["data/demo_2"].attrs.__setitem__("num_samples", 9))(path)
    code = main(["dataset", "validate", str(path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 3
    assert all(str(path) in line and "fix:" in line for line in err)


def test_not_hdf5_truncated_and_corrupt(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    text = tmp_path / "notes.hdf5"
    text.write_text("these are not the demos you are looking for\n")
    _check(capsys, text, ["dataset", "info", text], "not an HDF5 file")
    _check(capsys, tmp_path / "absent.hdf5", ["dataset", "info", tmp_path / "absent.hdf5"], "not found")

    good = _tiny(tmp_path / "good.hdf5", images=True)
    truncated = tmp_path / "truncated.hdf5"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    _check(capsys, truncated, ["dataset", "info", truncated], "HDF5")

    corrupt = tmp_path / "corrupt.hdf5"  # garbage inside one compressed image chunk
    shutil.copyfile(good, corrupt)
    with h5py.File(corrupt) as f:
        chunk = f["data/demo_1/obs/agentview_image"].id.get_chunk_info(2)
    raw = bytearray(corrupt.read_bytes())
    raw[chunk.byte_offset : chunk.byte_offset + chunk.size] = bytes(chunk.size)
    corrupt.write_bytes(bytes(raw))
    _check(capsys, corrupt, ["dataset", "validate", corrupt], "data/demo_1/obs/agentview_image", "corrupt")
    _check(capsys, corrupt, ["dataset", "info", corrupt], "data/demo_1/obs/agentview_image", "corrupt")


def test_replay_commands_need_env_metadata_states_and_model(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = _tiny(tmp_path / "noenv.hdf5")
    _edit(lambda f: f["data"].attrs.__delitem__("env_args"))(path)
    out = tmp_path / "out.hdf5"
    _check(capsys, path, ["dataset", "extract-obs", path, out], "data/env_args", "no env metadata")
    _check(capsys, path, ["dataset", "playback", path], "data/env_args", "no env metadata")
    assert not out.exists()

    path = _tiny(tmp_path / "nostates.hdf5")
    _edit(lambda f: f.__delitem__("data/demo_0/states"))(path)
    _check(capsys, path, ["dataset", "extract-obs", path, out], "data/demo_0/states", "is missing")

    path = _tiny(tmp_path / "nomodel.hdf5")
    _edit(lambda f: f["data/demo_2"].attrs.__delitem__("model_file"))(path)
    _check(capsys, path, ["dataset", "playback", path], "data/demo_2/model_file")

    path = _tiny(tmp_path / "wide.hdf5")
    _edit(_wide_actions)(path)
    _check(capsys, path, ["dataset", "extract-obs", path, out], "data/demo_0/actions", "14-dim")

    path = _tiny(tmp_path / "unknown.hdf5")
    _edit(_set_env("StackNine"))(path)
    _check(capsys, path, ["dataset", "playback", path], "unknown robosuite env 'StackNine'")
    assert not out.exists()


def test_edit_commands_reject_bad_input(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = _tiny(tmp_path / "d.hdf5")
    _check(capsys, path, ["dataset", "split", path, "--filter-key", "nope"], "mask/nope", "no filter key")
    _check(capsys, path, ["dataset", "split", path, "--filter-key", "valid"], "mask/valid", "cannot split")
    code, line = _cli(capsys, "dataset", "split", path, "--ratio", "1.5")
    assert code == 2 and "--ratio 1.5" in line and "fix:" in line
    _check(capsys, path, ["dataset", "subset", path, "--tier", "okay"], "no 'tier' attribute")
    bad = _tiny(tmp_path / "nan.hdf5")
    _edit(_nan_actions)(bad)
    merged = tmp_path / "merged.hdf5"
    _check(capsys, bad, ["dataset", "merge", merged, path, bad], "data/demo_1/actions", "NaN")
    other = _tiny(tmp_path / "imgs.hdf5", images=True)
    _check(capsys, other, ["dataset", "merge", merged, path, other], "observation keys differ", "agentview_image")
    assert not merged.exists()


def test_train_rejects_bad_images(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """The training loader (data/arrays.py) gives the same one-line errors."""
    from demolearn.data.arrays import load_demo_arrays
    from demolearn.errors import DemolearnError

    path = _tiny(tmp_path / "img.hdf5", images=True)
    _edit(_float_images)(path)
    with pytest.raises(DemolearnError, match=r"data/demo_0/obs/agentview_image.*uint8 HWC"):
        load_demo_arrays(path, ["agentview_image"])


@pytest.mark.parametrize(
    ("masks", "sets", "expect"),
    [
        ({"train": [b"demo_0", b"demo_1"], "valid": [b"demo_1", b"demo_2"]}, [], ("demo 'demo_1'", "mask/valid")),
        (
            {"train": [b"demo_0", b"demo_1"], "valid": [b"demo_2"]},
            ["train.filter_key=null"],
            ("demo 'demo_2'", "all of them", "mask/valid"),
        ),
    ],
)
def test_train_refuses_validation_demos_it_trains_on(
    masks: dict[str, list[bytes]],
    sets: list[str],
    expect: tuple[str, ...],
    capsys: pytest.CaptureFixture[str],
    tmp_path: Path,
) -> None:
    """A demo in both the train and the validation filter keys (or validation keys on a run that
    trains on every demo): one line, exit 2, before the run folder is made."""
    path = _tiny(tmp_path / "d.hdf5")
    with h5py.File(path, "a") as f:
        for key, names in masks.items():
            _replace(f, f"mask/{key}", np.array(names))
    argv: list[object] = [
        "train",
        "--dataset",
        path,
        "--out",
        tmp_path / "run",
        "--quiet",
        "--set",
        "obs.low_dim=object,robot0_eef_pos",
    ]
    for s in sets:
        argv += ["--set", s]
    _check(capsys, path, argv, "its validation loss would be a training loss", *expect)
    assert not (tmp_path / "run").exists()


def test_a_filter_key_naming_a_demo_twice_is_refused_where_it_is_read(tmp_path: Path) -> None:
    from demolearn.data.hdf5_io import list_demos, open_dataset
    from demolearn.errors import DemolearnError

    path = _tiny(tmp_path / "d.hdf5")
    with h5py.File(path, "a") as f:
        _replace(f, "mask/train", np.array([b"demo_1", b"demo_1"]))
    with open_dataset(path) as f, pytest.raises(DemolearnError, match=r"mask/train.*names demo 'demo_1' twice"):
        list_demos(f, "train")
