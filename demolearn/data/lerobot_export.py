"""`dataset export-lerobot`: a robomimic-layout dataset as a LeRobot v3.0 dataset folder.

One robomimic demo is one LeRobot episode, in demo order (`data.lerobot_format` has the layout):

    obs/<low-dim key> (all, by name)  -> observation.state, per-dimension names `<key>_<i>`
    obs/<camera>_image                -> observation.images.<camera>: video, or image with --images
    actions                           -> action (names dx, dy, dz, dax, day, daz, gripper per arm)
    rewards / dones                   -> next.reward / next.done
    the env's task                    -> meta/tasks.parquet (one task text), task_index 0
    filter keys                       -> info.json `splits` ("start:stop") where a key selects a
                                         range of episodes; every key, exactly, in the side file
    the rest                          -> meta/demolearn.hdf5, the side file: data.attrs (env_args,
                                         ...), each demo's attrs (model_file, operator_id, ...),
                                         states and its other arrays (e.g. dense_rewards), its
                                         next_obs where that is not obs one step on (always its last
                                         step, which LeRobot has no row for), all filter keys, and
                                         which slice of observation.state each key is

so that `dataset import-lerobot` restores the file: arrays equal within float32 rounding (exact
with `--float64`; LeRobot's policies read float32) and images within the codec's error with
video (exact with `--images`). The folder is written beside OUT_DIR and renamed into place.
"""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from demolearn.data.hdf5_io import compute_dones, list_filter_keys, open_dataset
from demolearn.data.lerobot_format import (
    ACTION,
    CHUNKS_SIZE,
    CODEBASE_VERSION,
    DATA_FILE_MB,
    DATA_PATH,
    DEFAULT_FEATURES,
    DONE,
    EPISODES_PATH,
    INFO_PATH,
    REWARD,
    SIDE_FORMAT,
    SIDE_PATH,
    SIDE_VERSION,
    STATE,
    STATS_PATH,
    TASKS_PATH,
    VIDEO_FILE_MB,
    VIDEO_PATH,
    VIDEO_PIX_FMT,
    ImageStorage,
    RollingParquet,
    RollingVideo,
    aggregate_stats,
    camera_feature,
    encode_png,
    episode_stats,
    stats_json,
)
from demolearn.data.validate import Scan, is_image_key, require_valid
from demolearn.envs.env_args import action_dim
from demolearn.errors import DemolearnError
from demolearn.fileio import atomic_dir, check_output_dir
from demolearn.progress import progress

ARM_ACTION_NAMES = ("dx", "dy", "dz", "dax", "day", "daz", "gripper")
"""robosuite's OSC_POSE delta action of one arm, then its gripper."""


@dataclass(frozen=True)
class ExportOptions:
    """How a dataset is written as LeRobot's."""

    images: ImageStorage = ImageStorage.VIDEO
    """Camera observations as mp4 video (LeRobot's default) or as PNG image columns (lossless)."""
    fps: int | None = None
    """Frames per second (default: the env's control_freq, else 20)."""
    task: str | None = None
    """The task text (default: the task's instruction, else the env name)."""
    float64: bool = False
    """Keep float64 state, action and reward (a bit-exact round trip); LeRobot's policies read float32."""
    data_file_mb: float = DATA_FILE_MB
    """Start a new data parquet file past this many MB (uncompressed, as LeRobot measures)."""
    video_file_mb: float = VIDEO_FILE_MB
    """Start a new mp4 file past this many MB."""


@dataclass(frozen=True)
class ObsLayout:
    """Which observation keys go where."""

    low_dim: list[tuple[str, tuple[int, ...], str]]
    """(key, per-step shape, dtype) of each low-dim key, in the order they fill observation.state."""
    images: list[tuple[str, tuple[int, ...]]]
    """(key, (H, W, 3)) of each camera."""

    @property
    def state_dim(self) -> int:
        return sum(int(np.prod(shape, dtype=np.int64)) for _, shape, _ in self.low_dim)

    def state_names(self) -> list[str]:
        names: list[str] = []
        for key, shape, _ in self.low_dim:
            size = int(np.prod(shape, dtype=np.int64))
            names += [key] if shape in ((), (1,)) else [f"{key}_{i}" for i in range(size)]
        return names

    def to_json(self) -> list[dict[str, Any]]:
        out, start = [], 0
        for key, shape, dtype in self.low_dim:
            stop = start + int(np.prod(shape, dtype=np.int64))
            out.append(
                {"key": key, "feature": STATE, "start": start, "stop": stop, "shape": list(shape), "dtype": dtype}
            )
            start = stop
        out += [
            {"key": key, "feature": camera_feature(key), "shape": list(shape), "dtype": "uint8"}
            for key, shape in self.images
        ]
        return out


def obs_layout(sc: Scan) -> ObsLayout:
    low = [(k, shape, dtype) for k, (shape, dtype) in sorted(sc.obs.items()) if not is_image_key(k, (0, *shape))]
    images = [(k, shape) for k, (shape, _) in sorted(sc.obs.items()) if is_image_key(k, (0, *shape))]
    return ObsLayout(low, images)


def task_text(env_args: dict[str, Any] | None) -> str:
    from demolearn.envs.tasks import ENV_NAME_TO_TASK, TASKS

    name = (env_args or {}).get("env_name")
    if name in ENV_NAME_TO_TASK and TASKS[ENV_NAME_TO_TASK[name]].instruction:
        return TASKS[ENV_NAME_TO_TASK[name]].instruction
    return str(name) if name else "demonstration"


def robot_type(env_args: dict[str, Any] | None) -> str | None:
    robots = (env_args or {}).get("env_kwargs", {}).get("robots")
    if robots is None:
        return None
    return "+".join(r.lower() for r in ([robots] if isinstance(robots, str) else robots))


def action_names(dim: int, env_args: dict[str, Any] | None) -> list[str]:
    if env_args is not None and action_dim(env_args) == dim and dim % len(ARM_ACTION_NAMES) == 0:
        arms = dim // len(ARM_ACTION_NAMES)
        return [f"robot{a}_{n}" if arms > 1 else n for a in range(arms) for n in ARM_ACTION_NAMES]
    return [f"action_{i}" for i in range(dim)]


def episode_splits(masks: dict[str, list[str]], order: list[str]) -> tuple[dict[str, str], list[str]]:
    """LeRobot splits ("start:stop" of episode indices) for the filter keys that are a range, and the others."""
    pos = {name: i for i, name in enumerate(order)}
    splits: dict[str, str] = {}
    others: list[str] = []
    for key, names in sorted(masks.items()):
        idx = sorted(pos[n] for n in names)
        if idx and idx == list(range(idx[0], idx[-1] + 1)):
            splits[key] = f"{idx[0]}:{idx[-1] + 1}"
        else:
            others.append(key)
    if "train" not in masks:
        splits["train"] = f"0:{len(order)}"
    return splits, others


def export_lerobot(
    src: str | Path,
    out_dir: str | Path,
    options: ExportOptions = ExportOptions(),
    *,
    force: bool = False,
    show_progress: bool = True,
) -> dict[str, Any]:
    """Write `out_dir`, a LeRobot v3.0 dataset of `src` (plus demolearn's side file)."""
    src, out = Path(src), Path(out_dir)
    check_output_dir(out, force=force, what="output folder", marker=INFO_PATH)
    sc = require_valid(src)
    if sc.raw:
        raise DemolearnError(
            "has no observations",
            "run `demolearn dataset extract-obs` on it first",
            path=src,
            key=f"data/{sc.demos[0].name}/obs",
        )
    layout = obs_layout(sc)
    if options.images is ImageStorage.VIDEO:
        for key, (h, w, _) in layout.images:
            if h % 2 or w % 2:
                raise DemolearnError(
                    f"images are {h}x{w}: H.264 in {VIDEO_PIX_FMT} needs even sides",
                    "export with --images (lossless PNG), or re-extract at an even size",
                    path=src,
                    key=f"data/{sc.demos[0].name}/obs/{key}",
                )
    fps = options.fps or int((sc.env_args or {}).get("env_kwargs", {}).get("control_freq", 20))
    summary: dict[str, Any] = {}
    atomic_dir(
        out,
        lambda root: summary.update(
            _Export(src, root, sc, layout, options, fps, options.task or task_text(sc.env_args)).run(show_progress)
        ),
    )
    return {"path": out, **summary}


class _Export:
    def __init__(
        self, src: Path, root: Path, sc: Scan, layout: ObsLayout, options: ExportOptions, fps: int, task: str
    ) -> None:
        self.src, self.root, self.sc, self.layout, self.options = src, root, sc, layout, options
        self.fps, self.task = fps, task
        self.float = np.dtype(np.float64 if options.float64 else np.float32)
        self.features = self._features()

    def _features(self) -> dict[str, dict[str, Any]]:
        fname, lay = self.float.name, self.layout
        feats: dict[str, dict[str, Any]] = {}
        if lay.low_dim:
            feats[STATE] = {"dtype": fname, "shape": [lay.state_dim], "names": lay.state_names()}
        for key, (h, w, c) in lay.images:
            ft: dict[str, Any] = {
                "dtype": self.options.images.value,
                "shape": [h, w, c],
                "names": ["height", "width", "channels"],
            }
            if self.options.images is ImageStorage.VIDEO:
                ft["info"] = {
                    "video.height": h,
                    "video.width": w,
                    "video.codec": "h264",
                    "video.pix_fmt": VIDEO_PIX_FMT,
                    "video.is_depth_map": False,
                    "video.fps": self.fps,
                    "video.channels": c,
                    "has_audio": False,
                }
            feats[camera_feature(key)] = ft
        adim = int(self.sc.action_min.shape[0]) if self.sc.action_min is not None else 0
        feats[ACTION] = {"dtype": fname, "shape": [adim], "names": action_names(adim, self.sc.env_args)}
        feats[REWARD] = {"dtype": fname, "shape": [1], "names": None}
        feats[DONE] = {"dtype": "bool", "shape": [1], "names": None}
        return {**feats, **{k: dict(v) for k, v in DEFAULT_FEATURES.items()}}

    def _schema(self) -> Any:
        import pyarrow as pa

        fields = []
        for name, ft in self.features.items():
            if ft["dtype"] == "video":
                continue
            if ft["dtype"] == "image":
                t = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
            elif ft["shape"] == [1]:
                t = pa.from_numpy_dtype(np.dtype(ft["dtype"]))
            else:
                t = pa.list_(pa.from_numpy_dtype(np.dtype(ft["dtype"])), ft["shape"][0])
            fields.append(pa.field(name, t))
        return pa.schema(fields)

    def run(self, show_progress: bool) -> dict[str, Any]:
        import pyarrow as pa

        schema = self._schema()
        data = RollingParquet(self.root, self.options.data_file_mb, schema)
        videos = (
            {
                k: RollingVideo(
                    self.root, camera_feature(k), (shape[0], shape[1]), self.fps, self.options.video_file_mb
                )
                for k, shape in self.layout.images
            }
            if self.options.images is ImageStorage.VIDEO
            else {}
        )
        stats: dict[str, list[dict[str, np.ndarray]]] = defaultdict(list)
        rows: list[dict[str, Any]] = []
        index = 0
        bar = progress(total=len(self.sc.demos), desc="export-lerobot", enabled=show_progress)
        (self.root / "meta").mkdir(parents=True, exist_ok=True)
        side = h5py.File(self.root / SIDE_PATH, "w")
        try:
            with open_dataset(self.src, chunk_cache=False) as f:
                self._side_header(side, f)
                for ep, rec in enumerate(self.sc.demos):
                    demo = f["data"][rec.name]
                    n = rec.length
                    obs = {k: np.asarray(demo["obs"][k][()]) for k in self.sc.obs}
                    cols = self._numeric_columns(demo, obs, ep, index, n)
                    row: dict[str, Any] = {"episode_index": ep, "tasks": [self.task], "length": n}
                    for key, _ in self.layout.images:
                        feature = camera_feature(key)
                        if key in videos:
                            row.update(videos[key].write(obs[key]))
                        else:
                            cols[feature] = pa.array(
                                [{"bytes": encode_png(x), "path": None} for x in obs[key]],
                                type=schema.field(feature).type,
                            )
                        stats[feature].append(episode_stats(obs[key], image=True))
                    for name, values in cols.items():
                        if isinstance(values, np.ndarray):
                            stats[name].append(episode_stats(values))
                    table = pa.Table.from_arrays([_arrow(cols[fld.name], fld.type) for fld in schema], schema=schema)
                    chunk, file = data.write(table)
                    row.update(
                        {
                            "data/chunk_index": chunk,
                            "data/file_index": file,
                            "dataset_from_index": index,
                            "dataset_to_index": index + n,
                            "meta/episodes/chunk_index": 0,
                            "meta/episodes/file_index": 0,
                        }
                    )
                    for feature, parts in stats.items():
                        row.update({f"stats/{feature}/{k}": v.tolist() for k, v in parts[-1].items()})
                    rows.append(row)
                    self._side_demo(side, demo, rec.name, obs)
                    index += n
                    bar.update(1)
        finally:
            bar.close()
            data.close()
            for v in videos.values():
                v.close()
            side.close()
        return self._write_meta(rows, {k: aggregate_stats(v) for k, v in stats.items()}, index)

    def _numeric_columns(
        self, demo: h5py.Group, obs: dict[str, np.ndarray], ep: int, index: int, n: int
    ) -> dict[str, Any]:
        cols: dict[str, Any] = {}
        if self.layout.low_dim:
            cols[STATE] = np.concatenate([obs[k].reshape(n, -1) for k, _, _ in self.layout.low_dim], axis=1).astype(
                self.float
            )
        cols[ACTION] = np.asarray(demo["actions"][()], dtype=self.float)
        rewards = np.asarray(demo["rewards"][()]) if "rewards" in demo else np.zeros(n)
        cols[REWARD] = rewards.astype(self.float)
        dones = np.asarray(demo["dones"][()]) if "dones" in demo else compute_dones(rewards >= 1.0, 1)
        cols[DONE] = dones.astype(bool)
        frame = np.arange(n, dtype=np.int64)
        cols["timestamp"] = (frame / self.fps).astype(np.float32)
        cols["frame_index"] = frame
        cols["episode_index"] = np.full(n, ep, dtype=np.int64)
        cols["index"] = index + frame
        cols["task_index"] = np.zeros(n, dtype=np.int64)
        return cols

    # --------------------------------------------------------------------------------- side file
    def _side_header(self, side: h5py.File, f: h5py.File) -> None:
        side.attrs["format"] = SIDE_FORMAT
        side.attrs["version"] = SIDE_VERSION
        side.attrs["source"] = self.src.name
        side.attrs["float64"] = self.options.float64
        side.attrs["obs_layout"] = json.dumps(self.layout.to_json())
        side.attrs["has_next_obs"] = self.sc.has_next_obs
        side.attrs["demos"] = json.dumps([d.name for d in self.sc.demos])
        data = side.create_group("data")
        for k, v in f["data"].attrs.items():
            data.attrs[k] = v
        for key in list_filter_keys(f):
            side.create_dataset(f"mask/{key}", data=f["mask"][key][()])

    def _side_demo(self, side: h5py.File, demo: h5py.Group, name: str, obs: dict[str, np.ndarray]) -> None:
        g = side["data"].create_group(name)
        for k, v in demo.attrs.items():
            g.attrs[k] = v
        absent = [k for k in ("rewards", "dones") if k not in demo]
        if absent:
            g.attrs["__absent__"] = json.dumps(absent)
        for k in demo:
            if k not in ("obs", "next_obs", "actions", "rewards", "dones") and isinstance(demo[k], h5py.Dataset):
                g.create_dataset(k, data=demo[k][()], compression="gzip", compression_opts=1)
        if "next_obs" not in demo:
            return
        for k, ob in obs.items():
            nxt = np.asarray(demo["next_obs"][k][()])
            shifted = nxt.dtype == ob.dtype and np.array_equal(nxt[:-1], ob[1:])
            where = f"next_obs_tail/{k}" if shifted else f"next_obs/{k}"
            g.create_dataset(where, data=nxt[-1:] if shifted else nxt, compression="gzip", compression_opts=1)

    # --------------------------------------------------------------------------------- meta
    def _write_meta(
        self, rows: list[dict[str, Any]], stats: dict[str, dict[str, np.ndarray]], frames: int
    ) -> dict[str, Any]:
        import pyarrow as pa
        import pyarrow.parquet as pq

        path = self.root / EPISODES_PATH.format(chunk_index=0, file_index=0)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(rows), path, compression="snappy")
        pq.write_table(_tasks_table([self.task]), self.root / TASKS_PATH)
        (self.root / STATS_PATH).write_text(json.dumps(stats_json(stats), indent=2))
        splits, others = episode_splits(self.sc.masks, [d.name for d in self.sc.demos])
        videos = self.options.images is ImageStorage.VIDEO and bool(self.layout.images)
        info = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": robot_type(self.sc.env_args),
            "total_episodes": len(rows),
            "total_frames": frames,
            "total_tasks": 1,
            "chunks_size": CHUNKS_SIZE,
            "data_files_size_in_mb": self.options.data_file_mb,
            "video_files_size_in_mb": self.options.video_file_mb,
            "fps": self.fps,
            "splits": splits,
            "data_path": DATA_PATH,
            "video_path": VIDEO_PATH if videos else None,
            "features": self.features,
        }
        (self.root / INFO_PATH).write_text(json.dumps(info, indent=4))
        return {
            "episodes": len(rows),
            "frames": frames,
            "fps": self.fps,
            "task": self.task,
            "splits": splits,
            "side_filter_keys": others,
            "features": list(self.features),
        }


def _arrow(values: Any, arrow_type: Any) -> Any:
    """A numpy column (T,) or (T, D) as an arrow array of `arrow_type` (arrow arrays pass through)."""
    import pyarrow as pa

    if not isinstance(values, np.ndarray):
        return values
    if values.ndim == 1:
        return pa.array(values, type=arrow_type)
    flat = pa.array(np.ascontiguousarray(values).ravel(), type=arrow_type.value_type)
    return pa.FixedSizeListArray.from_arrays(flat, values.shape[1])


def _tasks_table(tasks: list[str]) -> Any:
    """meta/tasks.parquet as pandas writes a frame indexed by `task` (LeRobot reads it with pandas)."""
    import pyarrow as pa

    table = pa.table({"task_index": pa.array(range(len(tasks)), type=pa.int64()), "task": pa.array(tasks)})
    pandas = {
        "index_columns": ["task"],
        "column_indexes": [],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    return table.replace_schema_metadata({"pandas": json.dumps(pandas)})
