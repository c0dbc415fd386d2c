"""`dataset import-lerobot`: a LeRobot v3.0 dataset folder as a robomimic-layout HDF5 file.

With demolearn's side file (`meta/demolearn.hdf5`, which `export-lerobot` writes) the exported
file comes back: demo names, data and demo attributes (env_args, model_file, ...), states and the
other per-demo arrays, every filter key, next_obs, and each observation key split back out of
observation.state in its own shape and dtype.

Without it (any LeRobot v3.0 dataset; `data.lerobot_format` has the layout):

    observation.state, observation.<name>  -> obs/state, obs/<name> ('.' -> '_'), numeric features
    observation.images.<camera>            -> obs/<camera>_image (decoded video, or the image column)
    observation.image                      -> obs/image
    action                                 -> actions
    next.reward / next.done                -> rewards / dones (absent: 0, and done at the last step)
    (none)                                 -> next_obs: obs one step on, the last step repeated
                                              (LeRobot keeps no observation after the last action)
    splits ("start:stop")                  -> filter keys of those episodes
    the episode's tasks                    -> demo attribute `lerobot_tasks` (a JSON list)
    fps, robot_type, codebase_version      -> data.attrs["lerobot_info"] (JSON)

and no env_args: such a file trains with rollouts off, as any dataset without env metadata.
Other features (strings, `next.success`, ...) are listed in the result and not imported.
The output goes through `DatasetWriter` (a temp file renamed into place) and is then checked by
the dataset validator; a file that fails it is removed.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from demolearn.data.hdf5_io import DatasetWriter, compute_dones
from demolearn.data.lerobot_format import (
    ACTION,
    DONE,
    EPISODES_PATH,
    IMAGES,
    INFO_FIELDS,
    INFO_PATH,
    REWARD,
    SIDE_FORMAT,
    SIDE_PATH,
    SIDE_VERSION,
    STATE,
    TASKS_PATH,
    VideoReader,
    decode_image,
)
from demolearn.data.validate import require_valid
from demolearn.errors import DemolearnError
from demolearn.fileio import check_output
from demolearn.progress import progress

_NOT_LEROBOT = "pass the root folder of a LeRobot v3.0 dataset (the one holding meta/ and data/)"


def read_info(root: Path) -> dict[str, Any]:
    """meta/info.json of a LeRobot v3.0 dataset, checked for the fields the import reads."""
    if not root.exists():
        raise DemolearnError("dataset folder not found", "check the path", path=root)
    if not root.is_dir():
        raise DemolearnError("is a file, not a LeRobot dataset folder", _NOT_LEROBOT, path=root)
    path = root / INFO_PATH
    if not path.is_file():
        raise DemolearnError(f"has no {INFO_PATH}: not a LeRobot dataset", _NOT_LEROBOT, path=root)
    try:
        info = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DemolearnError(f"is not valid JSON ({exc})", "restore the dataset's meta/info.json", path=path) from exc
    if not isinstance(info, dict):
        raise DemolearnError("is not a JSON object", "restore the dataset's meta/info.json", path=path)
    version = info.get("codebase_version")
    if not isinstance(version, str) or not version.startswith("v3."):
        raise DemolearnError(f"is a LeRobot {version} dataset, not v3.0",
                             "convert it first with lerobot's `python -m lerobot.datasets.v30.convert_dataset_v21_to_v30`",
                             path=path, key="codebase_version")
    for field in INFO_FIELDS:
        if field not in info:
            raise DemolearnError(f"lacks '{field}', a v3.0 field", "restore the dataset's meta/info.json", path=path,
                                 key=field)
    features = info["features"]
    if not isinstance(features, dict) or not all(isinstance(v, dict) and "dtype" in v for v in features.values()):
        raise DemolearnError("is not an object of {name: {dtype, shape, ...}}", "restore the dataset's meta/info.json",
                             path=path, key="features")
    for name in (ACTION, "episode_index", "frame_index"):
        if name not in features:
            raise DemolearnError(f"has no feature '{name}': demolearn needs one to make demos",
                                 "import a dataset with actions", path=path, key=f"features/{name}")
    if not isinstance(info["fps"], int | float) or isinstance(info["fps"], bool) or info["fps"] <= 0:
        raise DemolearnError(f"fps is {info['fps']!r}", "restore the dataset's meta/info.json", path=path, key="fps")
    return info


def _read_parquet(path: Path, columns: list[str] | None = None) -> Any:
    import pyarrow as pa
    import pyarrow.parquet as pq

    if not path.is_file():
        raise DemolearnError("is missing", "restore the file from the dataset", path=path)
    try:
        return pq.read_table(path, columns=columns)
    except (pa.ArrowException, OSError, KeyError) as exc:
        raise DemolearnError(f"cannot be read as parquet ({exc})", "restore the file from the dataset",
                             path=path) from exc


def _episodes(root: Path, info: dict[str, Any]) -> list[dict[str, Any]]:
    import pyarrow as pa

    files = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    if not files:
        raise DemolearnError(f"has no episode metadata ({EPISODES_PATH.format(chunk_index=0, file_index=0)})",
                             _NOT_LEROBOT, path=root)
    tables = [_read_parquet(p) for p in files]
    cols = [c for c in tables[0].column_names if not c.startswith("stats/")]
    try:
        rows = pa.concat_tables([t.select(cols) for t in tables]).to_pylist()
    except (pa.ArrowException, KeyError) as exc:
        raise DemolearnError(f"episode files disagree on their columns ({exc})", "restore meta/episodes/",
                             path=files[0]) from exc
    for need in ("episode_index", "length", "data/chunk_index", "data/file_index"):
        if need not in cols:
            raise DemolearnError(f"has no column '{need}'", "restore meta/episodes/", path=files[0], key=need)
    rows.sort(key=lambda r: r["episode_index"])
    if len(rows) != info["total_episodes"]:
        raise DemolearnError(f"lists {len(rows)} episodes, info.json total_episodes={info['total_episodes']}",
                             "restore the dataset", path=root / "meta" / "episodes")
    return rows


def _tasks(root: Path) -> dict[int, str]:
    table = _read_parquet(root / TASKS_PATH)
    names = table.column_names
    text = next((c for c in ("task", "__index_level_0__") if c in names), None)
    if text is None or "task_index" not in names:
        raise DemolearnError(f"has columns {names}, expected task_index and the task text",
                             "restore meta/tasks.parquet", path=root / TASKS_PATH)
    return dict(zip(table["task_index"].to_pylist(), table[text].to_pylist()))


def _numpy(column: Any, n: int) -> np.ndarray:
    """An arrow column of scalars, or of lists of one length, as a (n,) or (n, D) array."""
    import pyarrow as pa

    arr = column.combine_chunks()
    if pa.types.is_list(arr.type) or pa.types.is_fixed_size_list(arr.type) or pa.types.is_large_list(arr.type):
        return np.asarray(arr.flatten().to_numpy(zero_copy_only=False)).reshape(n, -1)
    return np.asarray(arr.to_numpy(zero_copy_only=False))


class _Frames:
    """One episode's rows of the data parquet files (one file held open at a time) and its video frames."""

    def __init__(self, root: Path, info: dict[str, Any]) -> None:
        self.root, self.info = root, info
        self._path: Path | None = None
        self._table: Any = None
        self._videos: dict[Path, VideoReader] = {}

    def rows(self, ep: dict[str, Any]) -> Any:
        import pyarrow.compute as pc

        try:
            rel = self.info["data_path"].format(chunk_index=ep["data/chunk_index"], file_index=ep["data/file_index"])
        except (KeyError, IndexError, ValueError, AttributeError) as exc:
            raise DemolearnError(f"data_path {self.info['data_path']!r} is not a chunk/file template ({exc})",
                                 "restore meta/info.json", path=self.root / INFO_PATH, key="data_path") from exc
        path = self.root / rel
        if path != self._path:
            self._table, self._path = _read_parquet(path), path
        table = self._table
        if "episode_index" not in table.column_names:
            raise DemolearnError("has no column 'episode_index'", "restore the file", path=path)
        rows = table.filter(pc.equal(table["episode_index"], ep["episode_index"]))
        if "frame_index" in rows.column_names:
            rows = rows.sort_by("frame_index")
        if rows.num_rows != ep["length"]:
            raise DemolearnError(f"holds {rows.num_rows} frames of episode {ep['episode_index']}, its metadata says "
                                 f"{ep['length']}", "restore the dataset", path=path)
        return rows

    def video(self, feature: str, ep: dict[str, Any]) -> np.ndarray:
        p = f"videos/{feature}/"
        if p + "from_timestamp" not in ep or not self.info.get("video_path"):
            raise DemolearnError(f"has no video of '{feature}' for episode {ep['episode_index']}", "restore the dataset",
                                 path=self.root / "meta" / "episodes", key=p + "from_timestamp")
        rel = self.info["video_path"].format(video_key=feature, chunk_index=ep[p + "chunk_index"],
                                             file_index=ep[p + "file_index"])
        path = self.root / rel
        if not path.is_file():
            raise DemolearnError("is missing", "restore the dataset's videos", path=path)
        reader = self._videos.setdefault(path, VideoReader(path))
        start = round(ep[p + "from_timestamp"] * self.info["fps"])
        try:
            return reader.frames(start, start + ep["length"])
        except (ValueError, OSError, RuntimeError) as exc:
            raise DemolearnError(f"cannot be decoded for episode {ep['episode_index']} ({exc})",
                                 "restore the video, or check that this ffmpeg decodes its codec", path=path) from exc

    def images(self, rows: Any, feature: str) -> np.ndarray:
        data = [v["bytes"] if isinstance(v, dict) else v for v in rows[feature].to_pylist()]
        try:
            return np.stack([decode_image(b) for b in data])
        except (OSError, ValueError, TypeError) as exc:
            raise DemolearnError(f"holds an image that cannot be decoded ({exc})", "restore the dataset",
                                 path=self._path, key=feature) from exc

    def camera(self, rows: Any, feature: str, ep: dict[str, Any]) -> np.ndarray:
        return self.video(feature, ep) if self.info["features"][feature]["dtype"] == "video" else self.images(rows, feature)

    def close(self) -> None:
        for r in self._videos.values():
            r.close()


def _plain_key(feature: str) -> str:
    if feature.startswith(IMAGES):
        return feature[len(IMAGES):] + "_image"
    return feature.removeprefix("observation.").replace(".", "_")


def import_lerobot(root: str | Path, out: str | Path, *, force: bool = False,
                   show_progress: bool = True) -> dict[str, Any]:
    """Write `out`, a robomimic-layout dataset of the LeRobot v3.0 dataset at `root`."""
    root, out = Path(root), Path(out)
    info = read_info(root)
    check_output(out, force=force)
    episodes = _episodes(root, info)
    tasks = _tasks(root)
    side_path = root / SIDE_PATH
    side = h5py.File(side_path, "r") if side_path.is_file() else None
    frames = _Frames(root, info)
    try:
        plan: _SidePlan | _PlainPlan = (_SidePlan(side, side_path, episodes) if side is not None
                                        else _PlainPlan(root, info, episodes, tasks))
        writer = plan.writer(out)
        bar = progress(total=len(episodes), desc="import-lerobot", enabled=show_progress)
        try:
            for i, ep in enumerate(episodes):
                rows = frames.rows(ep)
                plan.add(writer, i, ep, rows, frames)
                bar.update(1)
            writer.commit()
        except BaseException:
            writer.abort()
            raise
        finally:
            bar.close()
    finally:
        frames.close()
        if side is not None:
            side.close()
    try:
        sc = require_valid(out)
    except DemolearnError:
        out.unlink(missing_ok=True)
        raise
    return {"path": out, "num_demos": len(sc.demos), "frames": sum(d.length for d in sc.demos),
            "side_file": side is not None, "env_args": sc.env_args is not None,
            "obs": {k: list(s) for k, (s, _) in sc.obs.items()}, "filter_keys": sorted(sc.masks),
            "ignored": plan.ignored}


def _column(rows: Any, name: str, n: int) -> np.ndarray:
    return _numpy(rows[name], n)


class _PlainPlan:
    """A LeRobot dataset without demolearn's side file: names by convention, no env metadata."""

    def __init__(self, root: Path, info: dict[str, Any], episodes: list[dict[str, Any]], tasks: dict[int, str]) -> None:
        self.info, self.tasks = info, tasks
        feats = info["features"]
        self.obs: dict[str, str] = {}
        self.ignored: list[str] = []
        for name, ft in feats.items():
            if name.startswith("observation.") and ft["dtype"] not in ("string", "audio"):
                key = _plain_key(name)
                if key in self.obs.values():
                    raise DemolearnError(f"features '{name}' and another both map to obs key '{key}'",
                                         "rename one of them in meta/info.json", path=root / INFO_PATH,
                                         key=f"features/{name}")
                self.obs[name] = key
            elif name not in (ACTION, REWARD, DONE, "timestamp", "frame_index", "episode_index", "index",
                              "task_index"):
                self.ignored.append(name)
        self.names = {ep["episode_index"]: f"demo_{i}" for i, ep in enumerate(episodes)}
        self.masks: dict[str, list[str]] = {}
        for key, span in (info.get("splits") or {}).items():
            try:
                a, b = (int(x) for x in str(span).split(":"))
            except ValueError:
                raise DemolearnError(f"split '{key}' is {span!r}, expected \"start:stop\"", "fix meta/info.json",
                                     path=root / INFO_PATH, key=f"splits/{key}") from None
            picked = [self.names[e] for e in range(a, b) if e in self.names]
            if picked:
                self.masks[key] = picked

    def writer(self, out: Path) -> DatasetWriter:
        keep = ("codebase_version", "robot_type", "fps", "total_episodes", "total_frames")
        w = DatasetWriter(out, {}, attrs={"lerobot_info": json.dumps({k: self.info.get(k) for k in keep})})
        del w.data.attrs["env_args"]
        for key, names in self.masks.items():
            w.set_mask(key, names)
        return w

    def add(self, w: DatasetWriter, i: int, ep: dict[str, Any], rows: Any, frames: _Frames) -> None:
        n = int(ep["length"])
        feats = self.info["features"]
        obs = {}
        for name, key in self.obs.items():
            if feats[name]["dtype"] in ("image", "video"):
                obs[key] = frames.camera(rows, name, ep)
            else:
                obs[key] = _column(rows, name, n).reshape(n, -1)
        nxt = {k: np.concatenate([v[1:], v[-1:]]) for k, v in obs.items()}
        rewards = _column(rows, REWARD, n).reshape(n) if REWARD in rows.column_names else np.zeros(n)
        dones = (_column(rows, DONE, n).reshape(n).astype(np.int64) if DONE in rows.column_names
                 else compute_dones(np.zeros(n, dtype=bool), 1))
        task_names = ep.get("tasks") or sorted({self.tasks.get(t, str(t)) for t in _column(rows, "task_index", n)})
        name = w.add(actions=_column(rows, ACTION, n).reshape(n, -1), states=np.zeros((n, 0)), obs=obs, next_obs=nxt,
                     rewards=rewards, dones=dones, model_xml="", attrs={"lerobot_tasks": json.dumps(list(task_names))},
                     name=self.names[ep["episode_index"]])
        del w.data[name]["states"]
        del w.data[name].attrs["model_file"]


class _SidePlan:
    """A dataset `export-lerobot` wrote: the side file restores what LeRobot's layout has no place for."""

    def __init__(self, side: h5py.File, path: Path, episodes: list[dict[str, Any]]) -> None:
        if side.attrs.get("format") != SIDE_FORMAT or int(side.attrs.get("version", -1)) != SIDE_VERSION:
            raise DemolearnError(f"is not a version-{SIDE_VERSION} demolearn side file",
                                 "remove it to import the folder as a plain LeRobot dataset", path=path)
        self.side, self.path = side, path
        self.demos: list[str] = json.loads(side.attrs["demos"])
        self.layout: list[dict[str, Any]] = json.loads(side.attrs["obs_layout"])
        self.has_next = bool(side.attrs["has_next_obs"])
        self.ignored: list[str] = []
        if len(self.demos) != len(episodes):
            raise DemolearnError(f"describes {len(self.demos)} demos, the dataset has {len(episodes)} episodes",
                                 "remove the side file to import the folder as a plain LeRobot dataset", path=path)
        for ep, name in zip(episodes, self.demos):
            want = int(side["data"][name].attrs.get("num_samples", ep["length"]))
            if want != ep["length"]:
                raise DemolearnError(f"says {name} has {want} steps, episode {ep['episode_index']} has {ep['length']}",
                                     "remove the side file to import the folder as a plain LeRobot dataset", path=path)

    def writer(self, out: Path) -> DatasetWriter:
        w = DatasetWriter(out, {})
        del w.data.attrs["env_args"]
        for k, v in self.side["data"].attrs.items():
            w.data.attrs[k] = v
        for key in self.side.get("mask", {}):
            w.set_mask(key, [n.decode() if isinstance(n, bytes) else str(n)
                             for n in np.atleast_1d(self.side["mask"][key][()])])
        return w

    def add(self, w: DatasetWriter, i: int, ep: dict[str, Any], rows: Any, frames: _Frames) -> None:
        n = int(ep["length"])
        g = self.side["data"][self.demos[i]]
        state = _column(rows, STATE, n) if any(e["feature"] == STATE for e in self.layout) else None
        obs: dict[str, np.ndarray] = {}
        for e in self.layout:
            if e["feature"] == STATE:
                assert state is not None
                values = state[:, e["start"]:e["stop"]].reshape(n, *e["shape"])
            else:
                values = frames.camera(rows, e["feature"], ep)
            obs[e["key"]] = values.astype(e["dtype"])
        nxt: dict[str, np.ndarray] = {}
        if self.has_next:
            for k, v in obs.items():
                nxt[k] = g[f"next_obs/{k}"][()] if f"next_obs/{k}" in g else np.concatenate([v[1:], g[f"next_obs_tail/{k}"][()]])
        extra = {k: g[k][()] for k in g if k not in ("states", "next_obs", "next_obs_tail") and isinstance(g[k], h5py.Dataset)}
        attrs = {k: v for k, v in g.attrs.items() if k not in ("num_samples", "model_file", "__absent__")}
        name = w.add(actions=_column(rows, ACTION, n).reshape(n, -1), states=g["states"][()] if "states" in g else np.zeros((n, 0)),
                     obs=obs, next_obs=nxt, rewards=_column(rows, REWARD, n).reshape(n),
                     dones=_column(rows, DONE, n).reshape(n).astype(np.int64),
                     model_xml=g.attrs.get("model_file", ""), attrs=attrs, extra=extra, name=self.demos[i])
        grp = w.data[name]
        if "model_file" not in g.attrs:
            del grp.attrs["model_file"]
        if "states" not in g:
            del grp["states"]
        if not self.has_next:
            del grp["next_obs"]
        for k in json.loads(g.attrs.get("__absent__", "[]")):
            del grp[k]
