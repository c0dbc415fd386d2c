"""LeRobot v3.0 export and import: the schema LeRobot's own code defines, round trips (low-dim and
cameras, video and image columns), a plain LeRobot dataset without demolearn's side file (an
env-less import), a policy trained from an imported file, and bad input as one line, exit 2."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pyarrow.parquet as pq
import pytest

from demolearn.cli import main
from demolearn.data.lerobot_format import SIDE_PATH
from tests.data.test_bad_input import _tiny

# LeRobot's v3.0 field list, read from its sources (huggingface/lerobot, src/lerobot/datasets/utils.py
# and lerobot_dataset.py): `create_empty_dataset_info`, DEFAULT_FEATURES, the path templates, and the
# columns `LeRobotDatasetMetadata` / `_save_episode_metadata` / `_save_episode_video` write per episode.
LEROBOT_INFO_KEYS = {
    "codebase_version",
    "robot_type",
    "total_episodes",
    "total_frames",
    "total_tasks",
    "chunks_size",
    "data_files_size_in_mb",
    "video_files_size_in_mb",
    "fps",
    "splits",
    "data_path",
    "video_path",
    "features",
}
LEROBOT_DEFAULT_FEATURES = {
    "timestamp": "float32",
    "frame_index": "int64",
    "episode_index": "int64",
    "index": "int64",
    "task_index": "int64",
}
LEROBOT_DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
LEROBOT_VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
LEROBOT_EPISODE_COLUMNS = {
    "episode_index",
    "tasks",
    "length",
    "data/chunk_index",
    "data/file_index",
    "dataset_from_index",
    "dataset_to_index",
    "meta/episodes/chunk_index",
    "meta/episodes/file_index",
}
LEROBOT_VIDEO_COLUMNS = ("chunk_index", "file_index", "from_timestamp", "to_timestamp")
LEROBOT_STATS = {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"}
LEROBOT_VIDEO_INFO = {
    "video.height",
    "video.width",
    "video.codec",
    "video.pix_fmt",
    "video.is_depth_map",
    "video.fps",
    "video.channels",
    "has_audio",
}


def _cli(capsys: pytest.CaptureFixture[str], *argv: object) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def _export(capsys: pytest.CaptureFixture[str], src: Path, out: Path, *flags: str) -> Path:
    code, _, err = _cli(capsys, "dataset", "export-lerobot", src, out, "--quiet", *flags)
    assert code == 0, err
    return out


def _import(capsys: pytest.CaptureFixture[str], folder: Path, out: Path) -> tuple[Path, str]:
    code, text, err = _cli(capsys, "dataset", "import-lerobot", folder, out, "--quiet")
    assert code == 0, err
    return out, text + err


@pytest.fixture(scope="module")
def camera_dataset(tmp_path_factory: pytest.TempPathFactory, lift_dataset: Path) -> Path:
    """2 Lift demos with rendered agentview and wrist images (24x32)."""
    out = tmp_path_factory.mktemp("cams") / "lift_cams.hdf5"
    assert (
        main(
            [
                "dataset",
                "extract-obs",
                str(lift_dataset),
                str(out),
                "--demos",
                "2",
                "--quiet",
                "--cameras",
                "agentview,robot0_eye_in_hand",
                "--image-size",
                "24x32",
            ]
        )
        == 0
    )
    return out


def _attrs(a: h5py.AttributeManager) -> dict[str, Any]:
    return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in a.items()}


def _datasets(group: h5py.Group) -> list[str]:
    found: list[str] = []
    group.visititems(lambda p, obj: found.append(p) if isinstance(obj, h5py.Dataset) else None)
    return found


def _assert_same(a_path: Path, b_path: Path, *, float_tol: bool, image_err: float | None = None) -> None:
    """Same demos, arrays, attributes and filter keys; floats within float32 rounding if `float_tol`;
    images within `image_err` mean absolute error (None: exact)."""
    with h5py.File(a_path) as a, h5py.File(b_path) as b:
        assert _attrs(a["data"].attrs) == _attrs(b["data"].attrs)
        assert list(a["data"]) == list(b["data"])
        assert sorted(a.get("mask", {})) == sorted(b.get("mask", {}))
        for key in a.get("mask", {}):
            assert list(a["mask"][key][()]) == list(b["mask"][key][()])
        for name in a["data"]:
            da, db = a["data"][name], b["data"][name]
            assert _attrs(da.attrs) == _attrs(db.attrs)
            paths, other = _datasets(da), _datasets(db)
            assert sorted(paths) == sorted(other)
            for p in paths:
                x, y = da[p][()], db[p][()]
                assert x.shape == y.shape and x.dtype == y.dtype, p
                if x.dtype == np.uint8 and x.ndim == 4 and image_err is not None:
                    err = np.abs(x.astype(int) - y.astype(int)).mean()
                    assert err <= image_err, f"{name}/{p}: mean abs error {err:.2f}"
                elif float_tol and x.dtype.kind == "f":  # exact (side file) or rounded to float32
                    ok = (y == x) | (y == x.astype(np.float32).astype(x.dtype))
                    assert ok.all(), p
                else:
                    np.testing.assert_array_equal(x, y, err_msg=p)


def test_schema_is_lerobots_v3(capsys: pytest.CaptureFixture[str], camera_dataset: Path, tmp_path: Path) -> None:
    out = _export(capsys, camera_dataset, tmp_path / "lr")
    info = json.loads((out / "meta/info.json").read_text())
    assert set(info) == LEROBOT_INFO_KEYS and info["codebase_version"] == "v3.0"
    assert info["data_path"] == LEROBOT_DATA_PATH and info["video_path"] == LEROBOT_VIDEO_PATH
    feats = info["features"]
    for name, dtype in LEROBOT_DEFAULT_FEATURES.items():
        assert feats[name]["dtype"] == dtype and feats[name]["shape"] == [1]
    assert feats["action"]["shape"] == [7] and feats["action"]["names"][-1] == "gripper"
    state = feats["observation.state"]
    assert state["dtype"] == "float32" and len(state["names"]) == state["shape"][0]
    assert "object_0" in state["names"] and "robot0_eef_pos_2" in state["names"]
    for cam in ("agentview", "robot0_eye_in_hand"):
        ft = feats[f"observation.images.{cam}"]
        assert ft["dtype"] == "video" and ft["shape"] == [24, 32, 3] and ft["names"] == ["height", "width", "channels"]
        assert set(ft["info"]) == LEROBOT_VIDEO_INFO and ft["info"]["video.codec"] == "h264"
    assert feats["next.reward"]["dtype"] == "float32" and feats["next.done"]["dtype"] == "bool"
    assert info["fps"] == 20 and info["robot_type"] == "panda" and info["total_tasks"] == 1

    data = pq.read_table(out / LEROBOT_DATA_PATH.format(chunk_index=0, file_index=0))
    assert set(data.column_names) == {k for k, f in feats.items() if f["dtype"] != "video"}
    assert data.schema.field("observation.state").type.list_size == state["shape"][0]
    assert data.num_rows == info["total_frames"] and data["index"].to_pylist() == list(range(data.num_rows))
    ts, fi = np.asarray(data["timestamp"]), np.asarray(data["frame_index"])
    np.testing.assert_allclose(ts, fi / 20, atol=1e-6)
    tasks = pq.read_table(out / "meta/tasks.parquet")
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]
    assert tasks["task"].to_pylist() == ["lift the cube"] and tasks["task_index"].to_pylist() == [0]

    eps = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert len(eps) == info["total_episodes"] == 2
    frames = 0
    for i, ep in enumerate(eps):
        assert LEROBOT_EPISODE_COLUMNS <= set(ep) and ep["episode_index"] == i and ep["tasks"] == ["lift the cube"]
        assert (ep["dataset_from_index"], ep["dataset_to_index"]) == (frames, frames + ep["length"])
        for cam in ("agentview", "robot0_eye_in_hand"):
            p = f"videos/observation.images.{cam}/"
            assert all(p + c in ep for c in LEROBOT_VIDEO_COLUMNS)
            assert ep[p + "from_timestamp"] == pytest.approx(frames / 20)
            assert ep[p + "to_timestamp"] == pytest.approx((frames + ep["length"]) / 20)
            assert (
                out / LEROBOT_VIDEO_PATH.format(video_key=f"observation.images.{cam}", chunk_index=0, file_index=0)
            ).is_file()
        frames += ep["length"]
        assert {k.rsplit("/", 1)[1] for k in ep if k.startswith("stats/action/")} == LEROBOT_STATS
    stats = json.loads((out / "meta/stats.json").read_text())
    assert set(stats) == set(feats) and all(set(s) == LEROBOT_STATS for s in stats.values())
    assert np.asarray(stats["observation.images.agentview"]["mean"]).shape == (3, 1, 1)
    assert stats["action"]["count"] == [info["total_frames"]]
    assert (out / SIDE_PATH).is_file()


@pytest.mark.parametrize("precision", ["float32", "float64"])
def test_low_dim_round_trip(
    capsys: pytest.CaptureFixture[str], lift_dataset: Path, tmp_path: Path, precision: str
) -> None:
    flags = ("--float64",) if precision == "float64" else ()
    folder = _export(capsys, lift_dataset, tmp_path / "lr", *flags)
    info = json.loads((folder / "meta/info.json").read_text())
    assert info["video_path"] is None and info["features"]["action"]["dtype"] == precision
    with h5py.File(lift_dataset) as f:
        order = sorted(f["data"], key=lambda n: int(n.split("_")[1]))
        for key, span in info["splits"].items():  # filter keys that are episode ranges, exactly
            a, b = (int(x) for x in span.split(":"))
            assert sorted(n.decode() for n in f["mask"][key][()]) == sorted(order[a:b])
        assert "train" not in info["splits"], "lift_dataset's train key is a random pick, not a range"
    back, text = _import(capsys, folder, tmp_path / "back.hdf5")
    assert "side file" in text
    _assert_same(lift_dataset, back, float_tol=precision == "float32")
    assert main(["dataset", "validate", str(back), "--quiet"]) == 0


def test_camera_round_trips(capsys: pytest.CaptureFixture[str], camera_dataset: Path, tmp_path: Path) -> None:
    png = _export(capsys, camera_dataset, tmp_path / "png", "--images", "--float64")
    assert (
        json.loads((png / "meta/info.json").read_text())["features"]["observation.images.agentview"]["dtype"] == "image"
    )
    assert not (png / "videos").exists()
    _assert_same(camera_dataset, _import(capsys, png, tmp_path / "png.hdf5")[0], float_tol=False)
    video = _export(capsys, camera_dataset, tmp_path / "video", "--video", "--float64")
    _assert_same(camera_dataset, _import(capsys, video, tmp_path / "video.hdf5")[0], float_tol=False, image_err=4.0)


def test_rollover_to_new_files_and_force(
    capsys: pytest.CaptureFixture[str], camera_dataset: Path, tmp_path: Path
) -> None:
    """File limits of 0 MB: every episode in its own data file and mp4; the import follows the indices."""
    from demolearn.data.lerobot_export import ExportOptions, export_lerobot
    from demolearn.data.lerobot_format import ImageStorage

    out = tmp_path / "lr"
    export_lerobot(
        camera_dataset,
        out,
        ExportOptions(images=ImageStorage.VIDEO, float64=True, data_file_mb=0, video_file_mb=0),
        show_progress=False,
    )
    assert len(list((out / "data/chunk-000").glob("*.parquet"))) == 2
    assert len(list((out / "videos/observation.images.agentview/chunk-000").glob("*.mp4"))) == 2
    eps = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [e["data/file_index"] for e in eps] == [0, 1] and all(
        e["videos/observation.images.agentview/from_timestamp"] == 0 for e in eps
    )
    _assert_same(camera_dataset, _import(capsys, out, tmp_path / "back.hdf5")[0], float_tol=False, image_err=4.0)
    marker = out / "data/chunk-000/file-001.parquet"
    _export(capsys, camera_dataset, out, "--force", "--images")
    assert not marker.exists() and not list(tmp_path.glob(".lr.*")), "replaced whole, no temp folders left"


def test_plain_lerobot_dataset_imports_env_less_and_trains(
    capsys: pytest.CaptureFixture[str], camera_dataset: Path, tmp_path: Path
) -> None:
    """A LeRobot dataset without demolearn's side file: obs/state, obs/<camera>_image, no env_args,
    splits as filter keys; BC trains on it with rollouts off."""
    import pyarrow as pa

    from demolearn.train.config import ObsConfig, resolve_config
    from demolearn.train.loop import train

    folder = _export(capsys, camera_dataset, tmp_path / "lr")
    (folder / SIDE_PATH).unlink()
    info_path = folder / "meta/info.json"
    info = json.loads(info_path.read_text())
    info["splits"] = {"train": "0:1", "valid": "1:2"}
    info["features"]["next.success"] = {"dtype": "bool", "shape": [1], "names": None}
    info_path.write_text(json.dumps(info))
    data_path = folder / "data/chunk-000/file-000.parquet"  # a column demolearn does not import
    data = pq.read_table(data_path)
    pq.write_table(data.append_column("next.success", data["next.done"]), data_path)
    tasks = pq.read_table(folder / "meta/tasks.parquet")  # the task text as LeRobot writes it: an unnamed index
    pq.write_table(
        pa.table({"task_index": tasks["task_index"], "__index_level_0__": tasks["task"]}), folder / "meta/tasks.parquet"
    )
    out, text = _import(capsys, folder, tmp_path / "plain.hdf5")
    assert "plain LeRobot dataset" in text and "features not imported: next.success" in text
    with h5py.File(out) as f, h5py.File(camera_dataset) as src:
        assert "env_args" not in f["data"].attrs and json.loads(f["data"].attrs["lerobot_info"])["fps"] == 20
        assert list(f["data"]) == ["demo_0", "demo_1"]
        assert [n.decode() for n in f["mask/train"][()]] == ["demo_0"]
        assert [n.decode() for n in f["mask/valid"][()]] == ["demo_1"]
        d, s = f["data/demo_1"], src["data/demo_1"]
        assert set(d["obs"]) == {"state", "agentview_image", "robot0_eye_in_hand_image"}
        assert "states" not in d and "model_file" not in d.attrs
        assert json.loads(d.attrs["lerobot_tasks"]) == ["lift the cube"]
        n = s["actions"].shape[0]
        np.testing.assert_array_equal(d["actions"][()], s["actions"][()].astype(np.float32))
        np.testing.assert_array_equal(d["obs/state"][:, :10], s["obs/object"][()].astype(np.float32))
        np.testing.assert_array_equal(d["next_obs/state"][:-1], d["obs/state"][1:])
        np.testing.assert_array_equal(d["next_obs/state"][-1], d["obs/state"][-1])
        np.testing.assert_array_equal(d["dones"][()], s["dones"][()])
        assert d["obs/agentview_image"].shape == (n, 24, 32, 3)
    cfg = resolve_config(
        algo="bc",
        dataset=str(out),
        out_dir=str(tmp_path / "run"),
        obs=ObsConfig(low_dim=("state",)),
        overrides=[
            ("train.num_epochs", "3"),
            ("train.steps_per_epoch", "30"),
            ("train.batch_size", "32"),
            ("train.num_threads", "1"),
            ("eval.every_epochs", "0"),
        ],
    )
    result = train(cfg, show_progress=False)
    losses = result.summary["train_loss_by_epoch"]
    assert result.summary["rollouts_disabled_reason"] is not None
    assert all(np.isfinite(v) for v in losses.values()) and losses["3"] < losses["1"], losses
    assert result.best_checkpoint.is_file()


def _bad(capsys: pytest.CaptureFixture[str], argv: list[object], *expect: str) -> None:
    code, _, err = _cli(capsys, *argv)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("demolearn: error: ") and "(fix: " in lines[0], err
    for e in expect:
        assert e in lines[0], lines[0]


def test_bad_input_is_one_line(capsys: pytest.CaptureFixture[str], lift_dataset: Path, tmp_path: Path) -> None:
    folder = _export(capsys, lift_dataset, tmp_path / "lr")
    new = tmp_path / "new.hdf5"
    _bad(capsys, ["dataset", "import-lerobot", tmp_path / "none", new], "not found")
    _bad(capsys, ["dataset", "import-lerobot", lift_dataset, new], "is a file")
    _bad(capsys, ["dataset", "import-lerobot", folder / "meta", new], "not a LeRobot dataset")
    bad = tmp_path / "bad"
    shutil.copytree(folder, bad)
    info = json.loads((bad / "meta/info.json").read_text())
    (bad / "meta/info.json").write_text(json.dumps({**info, "codebase_version": "v2.1"}))
    _bad(capsys, ["dataset", "import-lerobot", bad, new], "v2.1", "convert_dataset_v21_to_v30")
    feats = {k: v for k, v in info["features"].items() if k != "action"}
    (bad / "meta/info.json").write_text(json.dumps({**info, "features": feats}))
    _bad(capsys, ["dataset", "import-lerobot", bad, new], "features/action")
    (bad / "meta/info.json").write_text(json.dumps(info))
    (bad / "data/chunk-000/file-000.parquet").write_bytes(b"not parquet")
    _bad(capsys, ["dataset", "import-lerobot", bad, new], "cannot be read as parquet")
    assert not new.exists()
    _bad(capsys, ["dataset", "export-lerobot", lift_dataset, folder], "already exists", "--force")
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    _bad(capsys, ["dataset", "export-lerobot", lift_dataset, tmp_path / "mine", "--force"], "not empty")
    assert (tmp_path / "mine" / "notes.txt").read_text() == "keep"
    odd = _tiny(tmp_path / "odd.hdf5", images=True)
    with h5py.File(odd, "a") as f:
        for name in f["data"]:
            for g in ("obs", "next_obs"):
                img = f["data"][name][g]["agentview_image"][()]
                del f["data"][name][g]["agentview_image"]
                f["data"][name][g]["agentview_image"] = img[:, :15]
    _bad(capsys, ["dataset", "export-lerobot", odd, tmp_path / "odd"], "15x16", "--images")
    assert not (tmp_path / "odd").exists() and not list(tmp_path.glob(".odd.*"))


def test_kill_mid_export_keeps_the_old_folder(
    capsys: pytest.CaptureFixture[str], lift_dataset: Path, tmp_path: Path
) -> None:
    """SIGKILL while export-lerobot --force writes its temp folder: OUT_DIR keeps the old export, and
    the next export clears the dead process's temp folder."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = _export(capsys, lift_dataset, tmp_path / "lr")
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    env = {**os.environ, "DEMOLEARN_NO_PROGRESS": "1"}
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "demolearn.cli",
            "dataset",
            "export-lerobot",
            str(lift_dataset),
            str(out),
            "--force",
            "--float64",
        ],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline, caught = time.time() + 300, False
    while time.time() < deadline and p.poll() is None:
        if list(tmp_path.glob(".lr.tmp-*/data")):
            os.kill(p.pid, signal.SIGKILL)
            caught = True
            break
        time.sleep(0.01)
    p.wait()
    assert caught, "the export finished before it could be killed mid-write"
    assert {q.relative_to(out): q.read_bytes() for q in out.rglob("*") if q.is_file()} == before
    assert list(tmp_path.glob(".lr.tmp-*")), "the killed export left its temp folder"
    _export(capsys, lift_dataset, out, "--force")
    assert not list(tmp_path.glob(".lr.*"))


# ------------------------------------------------------------------------------- hostile folders
# A LeRobot folder is untrusted input (a download, a clone): every file the import reads must lie
# inside it, the side file gets the checks of every HDF5 open, and a header cannot make the
# import allocate more than the file's size allows. Each case is one line, exit 2, nothing written.


@pytest.fixture(scope="module")
def hostile_base(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Exports of a synthetic 3-demo file with 16x16 images (no simulator): with the side file and
    a video, without it ("plain"), and with PNG image columns ("images")."""
    root = tmp_path_factory.mktemp("hostile")
    src = _tiny(root / "img.hdf5", images=True)
    for name, flags in (("side", []), ("images", ["--images"])):
        assert main(["dataset", "export-lerobot", str(src), str(root / name), "--quiet", *flags]) == 0
    shutil.copytree(root / "side", root / "plain")
    (root / "plain" / SIDE_PATH).unlink()
    (root / "images" / SIDE_PATH).unlink()
    return {"side": root / "side", "plain": root / "plain", "images": root / "images"}


DATA_FILE = "data/chunk-000/file-000.parquet"
EPISODES_FILE = "meta/episodes/chunk-000/file-000.parquet"
VIDEO_FILE = "videos/observation.images.agentview/chunk-000/file-000.mp4"


def _info(folder: Path, edit: Any) -> None:
    info = json.loads((folder / "meta/info.json").read_text())
    edit(info)
    (folder / "meta/info.json").write_text(json.dumps(info))


def _table(folder: Path, rel: str, edit: Any) -> None:
    pq.write_table(edit(pq.read_table(folder / rel)), folder / rel)


def _set_column(table: Any, name: str, values: list[Any], kind: Any = None) -> Any:
    import pyarrow as pa

    return table.set_column(table.column_names.index(name), name, pa.array(values, kind))


def _with_row(table: Any, name: str, row: int, value: Any) -> Any:
    values = table[name].to_pylist()
    values[row] = value
    return _set_column(table, name, values, table[name].type)


def _absolute_template(f: Path, out: Path) -> None:
    shutil.copyfile(f / DATA_FILE, out / "x.parquet")
    _info(f, lambda i: i.update(data_path=str(out / "x.parquet")))


def _dots_in_feature(f: Path, out: Path) -> None:
    """A camera named `observation.images/../../../outside/v`: its video path climbs out, to a real video."""
    shutil.copytree(f / "videos" / "observation.images.agentview", out / "v")
    bad = "observation.images/../../../outside/v"
    _info(f, lambda i: i["features"].update({bad: i["features"].pop("observation.images.agentview")}))
    _table(
        f,
        EPISODES_FILE,
        lambda t: t.rename_columns([c.replace("observation.images.agentview", bad) for c in t.column_names]),
    )


def _symlink_out(f: Path, out: Path) -> None:
    (f / DATA_FILE).rename(out / "y.parquet")
    (f / DATA_FILE).symlink_to(out / "y.parquet")


def _meta_symlink_out(f: Path, out: Path) -> None:
    (f / "meta").rename(out / "meta")
    (f / "meta").symlink_to(out / "meta")


def _template_attribute(f: Path, out: Path) -> None:
    _info(f, lambda i: i.update(data_path="data/{chunk_index.__class__}/x.parquet"))


def _side_external_storage(f: Path, out: Path) -> None:
    with h5py.File(f / SIDE_PATH, "a") as s:
        s["data/demo_0"].create_dataset("stolen", shape=(16,), dtype="u1", external=[(str(out / "secret.bin"), 0, 16)])


def _side_external_link(f: Path, out: Path) -> None:
    with h5py.File(f / SIDE_PATH, "a") as s:
        s["data/demo_0/stolen"] = h5py.ExternalLink(str(out / "other.hdf5"), "/data")


def _side_bad_layout(f: Path, out: Path) -> None:
    with h5py.File(f / SIDE_PATH, "a") as s:
        s.attrs["obs_layout"] = json.dumps(
            [
                {
                    "key": "object",
                    "feature": "observation.state",
                    "start": 0,
                    "stop": 99,
                    "shape": [3],
                    "dtype": "float64",
                }
            ]
        )


def _side_truncated(f: Path, out: Path) -> None:
    data = (f / SIDE_PATH).read_bytes()
    (f / SIDE_PATH).write_bytes(data[: len(data) // 2])


def _huge_frames(f: Path, out: Path) -> None:
    """A 4 kB video of 1024x1024 black frames: 15 MB decoded for its first episode."""
    from demolearn.data.lerobot_format import VideoWriter

    (f / VIDEO_FILE).unlink()
    w = VideoWriter(f / VIDEO_FILE, 1024, 1024, 20)
    w.write(np.zeros((15, 1024, 1024, 3), np.uint8))
    w.close()


def _png_bomb(f: Path, out: Path) -> None:
    """A PNG whose header says 20000x20000 (1.2 GB of RGB) in 100 bytes."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    png = (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", struct.pack(">IIBBBBB", 20000, 20000, 8, 2, 0, 0, 0))
        + chunk(b"IDAT", zlib.compress(b"\0" * 100))
        + chunk(b"IEND", b"")
    )
    _table(f, DATA_FILE, lambda t: _with_row(t, "observation.images.agentview", 0, {"bytes": png, "path": None}))


def _negative_start(f: Path, out: Path) -> None:
    _table(f, EPISODES_FILE, lambda t: _with_row(t, "videos/observation.images.agentview/from_timestamp", 0, -1.0))


def _no_action(f: Path, out: Path) -> None:
    _table(f, DATA_FILE, lambda t: t.drop(["action"]))


def _ragged_action(f: Path, out: Path) -> None:
    _table(
        f,
        DATA_FILE,
        lambda t: _set_column(t, "action", [a if i != 1 else a[:3] for i, a in enumerate(t["action"].to_pylist())]),
    )


def _text_action(f: Path, out: Path) -> None:
    _table(f, DATA_FILE, lambda t: _set_column(t, "action", [str(a) for a in t["action"].to_pylist()]))


def _none_episode_index(f: Path, out: Path) -> None:
    _table(f, EPISODES_FILE, lambda t: _with_row(t, "episode_index", 1, None))


def _duplicate_episode_index(f: Path, out: Path) -> None:
    _table(f, EPISODES_FILE, lambda t: _with_row(t, "episode_index", 1, 0))


HOSTILE: dict[str, tuple[str, Any, str]] = {
    # name: (base export, how it is made hostile, what the one line says)
    "absolute data_path": ("plain", _absolute_template, "a path outside the dataset folder"),
    "'..' in a feature name": ("plain", _dots_in_feature, "a path outside the dataset folder"),
    "data file symlinked out": ("plain", _symlink_out, "through a symlink to"),
    "meta/ symlinked out": ("plain", _meta_symlink_out, "through a symlink to"),
    "template reads an attribute": ("plain", _template_attribute, "a template may use only"),
    "side file: external storage": ("side", _side_external_storage, "keeps its data in external file(s)"),
    "side file: ExternalLink": ("side", _side_external_link, "is an external link"),
    "side file: bad obs_layout": ("side", _side_bad_layout, "obs_layout entry 0"),
    "side file: truncated": ("side", _side_truncated, "cannot be opened as HDF5"),
    "huge frame header": ("plain", _huge_frames, "1024x1024 from a"),
    "PNG decompression bomb": ("images", _png_bomb, "holds an image that cannot be decoded"),
    "negative from_timestamp": ("plain", _negative_start, "expected a time >= 0"),
    "no action column": ("plain", _no_action, "has no column 'action'"),
    "ragged action lists": ("plain", _ragged_action, "differ in length"),
    "action as text": ("plain", _text_action, "not numbers"),
    "None episode_index": ("plain", _none_episode_index, "episode_index=None"),
    "duplicate episode_index": ("plain", _duplicate_episode_index, "episode_index 0 twice"),
}


@pytest.mark.parametrize("case", sorted(HOSTILE))
def test_hostile_folder_is_one_line_and_reads_nothing_outside(
    case: str, capsys: pytest.CaptureFixture[str], hostile_base: dict[str, Path], tmp_path: Path
) -> None:
    base, make, expect = HOSTILE[case]
    folder, outside = tmp_path / "lr", tmp_path / "outside"
    shutil.copytree(hostile_base[base], folder)
    outside.mkdir()
    (outside / "secret.bin").write_bytes(b"secret bytes outside the dataset folder")
    make(folder, outside)
    out = tmp_path / "out.hdf5"
    _bad(capsys, ["dataset", "import-lerobot", folder, out, "--quiet"], expect)
    assert not out.exists() and not list(tmp_path.glob(".out.hdf5.tmp-*"))


def test_splits_far_past_the_episodes_end_at_once(
    capsys: pytest.CaptureFixture[str], hostile_base: dict[str, Path], tmp_path: Path
) -> None:
    """A split "0:10**15" used to loop over 10**15 episode indices; it is bounded by the episodes there are."""
    folder = tmp_path / "lr"
    shutil.copytree(hostile_base["plain"], folder)
    _info(folder, lambda i: i.update(splits={"train": "0:1000000000000000", "none": "7:9"}))
    out, _ = _import(capsys, folder, tmp_path / "out.hdf5")
    with h5py.File(out) as f:
        assert sorted(f["mask"]) == ["train"] and len(f["mask/train"]) == 3


def test_force_keeps_the_old_file_when_the_import_fails_validation(
    capsys: pytest.CaptureFixture[str], hostile_base: dict[str, Path], tmp_path: Path
) -> None:
    """A NaN action passes the reading and fails the validator: OUT keeps its old bytes, no temp is left."""
    folder = tmp_path / "lr"
    shutil.copytree(hostile_base["plain"], folder)
    _table(folder, DATA_FILE, lambda t: _with_row(t, "action", 0, [float("nan")] * 7))
    out = tmp_path / "kept.hdf5"
    out.write_bytes(b"the old file")
    _bad(
        capsys,
        ["dataset", "import-lerobot", folder, out, "--force", "--quiet"],
        "is left as it was",
        "data/demo_0/actions",
        "NaN",
    )
    assert out.read_bytes() == b"the old file" and not list(tmp_path.glob(".kept.hdf5.tmp-*"))
