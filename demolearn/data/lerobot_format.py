"""LeRobot dataset v3.0: the layout, statistics and video codec both bridge directions share.

The layout (LeRobot's `datasets/utils.py` and `lerobot_dataset.py`, `CODEBASE_VERSION = "v3.0"`)::

    meta/info.json                                  codebase_version, fps, totals, features, splits,
                                                    path templates, file-size limits
    meta/stats.json                                 per feature: min, max, mean, std, count, q01..q99
    meta/tasks.parquet                              index `task` (the text) -> column `task_index`
    meta/episodes/chunk-XXX/file-XXX.parquet        one row per episode: length, tasks, where its frames
                                                    are (data/..., videos/<key>/...), per-episode stats
    data/chunk-XXX/file-XXX.parquet                 one row per frame
    videos/<key>/chunk-XXX/file-XXX.mp4             episodes back to back; an episode is the time span
                                                    [from_timestamp, to_timestamp) of its file
    meta/demolearn.hdf5                             demolearn's side file (not LeRobot's; it ignores it)

Statistics follow LeRobot's `compute_stats.py`: per episode over all frames (images: per channel
on [0, 1], shape (3, 1, 1), from at most 100 evenly spaced frames), and over the dataset as the
count-weighted combination of the episodes' (mean and variance exactly; quantiles, as LeRobot
does, as the weighted mean of the episodes' quantiles).

Video: H.264 (`libx264`) in yuv420p, GOP 2 and no B-frames (any frame decodes after at most one
other, as LeRobot's own `-g 2`), CRF 18, through the ffmpeg binary of `imageio-ffmpeg`. LeRobot's
default is AV1; H.264 / yuv420p is what both of its decoders (torchcodec and PyAV) read
everywhere. yuv420p needs even image sides; `--images` (PNG, lossless) takes any size.
"""

from __future__ import annotations

import io
from collections.abc import Iterator, Sequence
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000
"""Files per chunk folder (LeRobot's DEFAULT_CHUNK_SIZE)."""
DATA_FILE_MB = 100
VIDEO_FILE_MB = 200
CHUNK_FILE = "chunk-{chunk_index:03d}/file-{file_index:03d}"
DATA_PATH = "data/" + CHUNK_FILE + ".parquet"
VIDEO_PATH = "videos/{video_key}/" + CHUNK_FILE + ".mp4"
EPISODES_PATH = "meta/episodes/" + CHUNK_FILE + ".parquet"
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
SIDE_PATH = "meta/demolearn.hdf5"
SIDE_FORMAT = "demolearn-lerobot-side"
SIDE_VERSION = 1

INFO_FIELDS = (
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
)
"""The keys of LeRobot's `create_empty_dataset_info` (v3.0)."""

DEFAULT_FEATURES: dict[str, dict[str, Any]] = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
"""The columns every LeRobot frame has (LeRobot's DEFAULT_FEATURES)."""

STATE = "observation.state"
ACTION = "action"
REWARD = "next.reward"
DONE = "next.done"
IMAGES = "observation.images."
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
IMAGE_STAT_FRAMES = 100

MAX_EXPANSION = 1000
"""Decoded bytes an imported file may produce per byte it stores (video frames, PNG / JPEG images,
parquet columns), above `MIN_DECODE_BUDGET`: a header that claims more is refused before anything
is allocated. Real data sits far below (H.264 / AV1 camera streams: about 10-300; zlib cannot
pass about 1030)."""
MIN_DECODE_BUDGET = 8 * 2**20
"""Bytes any file may decode to, whatever its size."""


def decode_budget(stored_bytes: int) -> int:
    """The most bytes a file of `stored_bytes` may decode to (`MAX_EXPANSION`, `MIN_DECODE_BUDGET`)."""
    return max(MIN_DECODE_BUDGET, MAX_EXPANSION * stored_bytes)


VIDEO_CODEC = "libx264"
VIDEO_PIX_FMT = "yuv420p"
VIDEO_CRF = 18
VIDEO_GOP = 2


class ImageStorage(str, Enum):
    """How camera streams are stored."""

    VIDEO = "video"
    """One mp4 per camera and file (lossy, small)."""
    IMAGE = "image"
    """PNG bytes in an image column of the data parquet (lossless)."""


def camera_feature(key: str) -> str:
    """robomimic `<camera>_image` -> LeRobot `observation.images.<camera>`."""
    return IMAGES + key.removesuffix("_image")


def next_file(chunk_index: int, file_index: int) -> tuple[int, int]:
    """The next (chunk, file) slot, `CHUNKS_SIZE` files per chunk (LeRobot's update_chunk_file_indices)."""
    return (chunk_index + 1, 0) if file_index == CHUNKS_SIZE - 1 else (chunk_index, file_index + 1)


# ------------------------------------------------------------------------------------- statistics
def _image_sample(frames: np.ndarray) -> np.ndarray:
    """At most `IMAGE_STAT_FRAMES` evenly spaced frames, large ones strided down to about 150 px."""
    n = len(frames)
    idx = np.unique(np.round(np.linspace(0, n - 1, min(n, IMAGE_STAT_FRAMES))).astype(int))
    sample = frames[idx]
    side = max(sample.shape[1], sample.shape[2])
    if side >= 300:
        step = side // 150
        sample = sample[:, ::step, ::step]
    return sample


def episode_stats(values: np.ndarray, *, image: bool = False) -> dict[str, np.ndarray]:
    """min, max, mean, std, count and q01..q99 per dimension of one episode's values (T, ...).

    Images (T, H, W, C uint8) give per-channel statistics on [0, 1] of shape (C, 1, 1).
    """
    shape: tuple[int, ...]
    if image:
        sample = _image_sample(values)
        x = sample.reshape(-1, sample.shape[-1]).astype(np.float64) / 255.0
        count, shape = len(sample), (sample.shape[-1], 1, 1)
    else:
        x = np.asarray(values, dtype=np.float64).reshape(len(values), -1)
        count, shape = len(values), (x.shape[1],)
    stats = {"min": x.min(axis=0), "max": x.max(axis=0), "mean": x.mean(axis=0), "std": x.std(axis=0)}
    for q, v in zip(QUANTILES, np.quantile(x, QUANTILES, axis=0)):
        stats[f"q{round(q * 100):02d}"] = v
    out = {k: v.reshape(shape) for k, v in stats.items()}
    out["count"] = np.array([count], dtype=np.int64)
    return out


def aggregate_stats(parts: Sequence[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Dataset statistics from per-episode ones, weighted by their counts."""
    counts = np.array([int(p["count"][0]) for p in parts], dtype=np.float64)
    w = counts / counts.sum()
    shape = (-1,) + (1,) * parts[0]["mean"].ndim
    w = w.reshape(shape)
    means = np.stack([p["mean"] for p in parts])
    mean = (w * means).sum(axis=0)
    var = (w * (np.stack([p["std"] for p in parts]) ** 2 + (means - mean) ** 2)).sum(axis=0)
    out = {
        "min": np.min([p["min"] for p in parts], axis=0),
        "max": np.max([p["max"] for p in parts], axis=0),
        "mean": mean,
        "std": np.sqrt(np.maximum(var, 0.0)),
    }
    for q in QUANTILES:
        key = f"q{round(q * 100):02d}"
        out[key] = (w * np.stack([p[key] for p in parts])).sum(axis=0)
    out["count"] = np.array([int(counts.sum())], dtype=np.int64)
    return out


def stats_json(stats: dict[str, dict[str, np.ndarray]]) -> dict[str, dict[str, Any]]:
    return {feature: {k: v.tolist() for k, v in s.items()} for feature, s in stats.items()}


# ------------------------------------------------------------------------------------- images
def encode_png(frame: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(frame).save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def decode_image(data: bytes) -> np.ndarray:
    """An encoded image (PNG, JPEG, ...) as an RGB (H, W, 3) uint8 array.

    ValueError when its header claims more pixels than `decode_budget` allows for its bytes (a
    decompression bomb), checked before anything is decoded; PIL's own bomb check is an error too.
    """
    import warnings

    from PIL import Image

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            with Image.open(io.BytesIO(data)) as img:
                width, height = img.size
                if width * height * 3 > decode_budget(len(data)):
                    raise ValueError(
                        f"a {width}x{height} image in {len(data)} bytes: more than {MAX_EXPANSION}x its size decoded"
                    )
                return np.asarray(img.convert("RGB"))
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as exc:
        raise ValueError(str(exc)) from None


class VideoWriter:
    """Streams RGB frames of one size into an H.264 / yuv420p mp4 (ffmpeg through imageio-ffmpeg)."""

    def __init__(self, path: Path, height: int, width: int, fps: int) -> None:
        import imageio_ffmpeg

        self.path = path
        self.frames = 0
        path.parent.mkdir(parents=True, exist_ok=True)
        self._gen = imageio_ffmpeg.write_frames(
            str(path),
            (width, height),
            fps=fps,
            codec=VIDEO_CODEC,
            pix_fmt_in="rgb24",
            pix_fmt_out=VIDEO_PIX_FMT,
            quality=None,
            macro_block_size=1,
            ffmpeg_log_level="error",
            output_params=["-crf", str(VIDEO_CRF), "-g", str(VIDEO_GOP), "-bf", "0"],
        )
        self._gen.send(None)

    def write(self, frames: np.ndarray) -> None:
        for frame in frames:
            self._gen.send(np.ascontiguousarray(frame, dtype=np.uint8))
        self.frames += len(frames)

    def close(self) -> None:
        self._gen.close()

    def size_mb(self) -> float:
        return self.path.stat().st_size / 2**20 if self.path.exists() else 0.0


class VideoReader:
    """Frames of one mp4 in order, read forward as episodes ask for them (reopened to go back).

    ffmpeg reads the file only: the input is a `file:` URL demuxed as mp4 (`-f mov`, not probed by
    content, so a playlist or concat list named `.mp4` is refused), with `-protocol_whitelist file`.
    A request for more frames than the file's size can hold (`decode_budget`) is an error before
    anything is allocated.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._budget = decode_budget(path.stat().st_size)
        self._gen: Iterator[bytes] | None = None
        self._pos = 0
        self._hw = (0, 0)

    def _open(self) -> None:
        import imageio_ffmpeg

        if self._gen is not None:
            self._gen.close()  # type: ignore[attr-defined]
        self._gen = imageio_ffmpeg.read_frames(
            f"file:{self.path.resolve()}",
            pix_fmt="rgb24",
            input_params=["-protocol_whitelist", "file", "-f", "mov"],
            output_params=["-fps_mode", "passthrough"],
        )
        try:
            meta: Any = next(self._gen)
        except (OSError, RuntimeError) as exc:  # imageio-ffmpeg appends ffmpeg's whole log: keep its last line
            self._gen = None
            head, _, log = str(exc).partition("=== stderr ===")
            lines = log.strip().splitlines()
            raise OSError(f"ffmpeg cannot read it as mp4: {lines[-1].strip() if lines else head[:200]}") from None
        width, height = meta["size"]
        self._hw, self._pos = (int(height), int(width)), 0

    def frames(self, start: int, stop: int) -> np.ndarray:
        """Frames [start, stop) as (n, H, W, 3) uint8; ValueError when the file ends before `stop`,
        when `start` is negative, or when `stop` frames of its size would outgrow `decode_budget`."""
        if start < 0 or stop < start:
            raise ValueError(f"frames [{start}, {stop}) is not a span of the file")
        if self._gen is None or start < self._pos:
            self._open()
        assert self._gen is not None
        h, w = self._hw
        if stop * h * w * 3 > self._budget:
            raise ValueError(
                f"{stop} frames of {w}x{h} from a {self.path.stat().st_size}-byte file: more than "
                f"{MAX_EXPANSION}x its size decoded"
            )
        out = np.empty((stop - start, h, w, 3), dtype=np.uint8)
        while self._pos < stop:
            try:
                raw = next(self._gen)
            except StopIteration:
                raise ValueError(f"has {self._pos} frames, the episode needs frames up to {stop}") from None
            if self._pos >= start:
                out[self._pos - start] = np.frombuffer(raw, dtype=np.uint8).reshape(h, w, 3)
            self._pos += 1
        return out

    def close(self) -> None:
        if self._gen is not None:
            self._gen.close()  # type: ignore[attr-defined]
            self._gen = None


class RollingParquet:
    """Frames into data/chunk-XXX/file-XXX.parquet, a new file past the size limit."""

    def __init__(self, root: Path, limit_mb: float, schema: Any) -> None:
        self.root, self.limit, self.schema = root, limit_mb * 2**20, schema
        self.chunk, self.file, self.bytes = 0, 0, 0
        self.writer: Any = None

    def write(self, table: Any) -> tuple[int, int]:
        import pyarrow.parquet as pq

        if self.writer is not None and self.bytes >= self.limit:
            self.close()
            self.chunk, self.file = next_file(self.chunk, self.file)
        if self.writer is None:
            path = self.root / DATA_PATH.format(chunk_index=self.chunk, file_index=self.file)
            path.parent.mkdir(parents=True, exist_ok=True)
            self.writer, self.bytes = pq.ParquetWriter(path, self.schema, compression="snappy"), 0
        self.writer.write_table(table)
        self.bytes += table.nbytes
        return self.chunk, self.file

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


class RollingVideo:
    """One camera's episodes back to back in videos/<feature>/chunk-XXX/file-XXX.mp4."""

    def __init__(self, root: Path, feature: str, hw: tuple[int, int], fps: int, limit_mb: float) -> None:
        self.root, self.feature, self.hw, self.fps, self.limit = root, feature, hw, fps, limit_mb
        self.chunk, self.file = 0, 0
        self.writer: VideoWriter | None = None

    def write(self, frames: np.ndarray) -> dict[str, Any]:
        if self.writer is not None and self.writer.size_mb() >= self.limit:
            self.close()
            self.chunk, self.file = next_file(self.chunk, self.file)
        if self.writer is None:
            path = self.root / VIDEO_PATH.format(video_key=self.feature, chunk_index=self.chunk, file_index=self.file)
            self.writer = VideoWriter(path, *self.hw, self.fps)
        start = self.writer.frames
        self.writer.write(frames)
        p = f"videos/{self.feature}/"
        return {
            p + "chunk_index": self.chunk,
            p + "file_index": self.file,
            p + "from_timestamp": start / self.fps,
            p + "to_timestamp": (start + len(frames)) / self.fps,
        }

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None
