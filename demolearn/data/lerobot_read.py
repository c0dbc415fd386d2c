"""Reading an untrusted LeRobot v3.0 folder: only files inside it, only as much as their size allows.

`inside` refuses a path that leaves the folder (absolute, `..`, or a symlink out, checked against
`root.resolve()`); `dataset_path` fills meta/info.json's path templates, which may use only their
own fields; `read_parquet` refuses a file whose footer claims more decoded bytes than its size
allows (`lerobot_format.decode_budget`); `Frames` reads one episode's rows, columns (numbers of
one shape, no nulls), video frames and images, each error one line naming the file and the key.
"""

from __future__ import annotations

import itertools
import json
import string
from pathlib import Path
from typing import Any

import numpy as np

from demolearn.data.lerobot_format import (
    ACTION,
    EPISODES_PATH,
    INFO_FIELDS,
    INFO_PATH,
    TASKS_PATH,
    VideoReader,
    decode_budget,
    decode_image,
)
from demolearn.errors import DemolearnError

_TEMPLATE_FIELDS = {
    "data_path": ("chunk_index", "file_index"),
    "video_path": ("video_key", "chunk_index", "file_index"),
}


def inside(root: Path, rel: str, *, source: Path, key: str) -> Path:
    """`root / rel`, refused unless it lies inside `root`: not absolute, no `..`, and with every
    symlink resolved still under `root.resolve()` (`source` and `key` name where `rel` came from)."""
    parts = Path(rel).parts
    if not rel or Path(rel).is_absolute() or ".." in parts or "\0" in rel:
        raise DemolearnError(
            f"names {rel!r}, a path outside the dataset folder",
            "restore the dataset: it may name only files under its own folder",
            path=source,
            key=key,
        )
    base = root.resolve()
    try:
        real = (base / rel).resolve()
    except (OSError, RuntimeError) as exc:  # a symlink loop
        raise DemolearnError(f"cannot be resolved ({exc})", "restore the file", path=root / rel) from exc
    if not real.is_relative_to(base):
        raise DemolearnError(
            f"leads through a symlink to {real}, outside the dataset folder",
            "copy the dataset with its links resolved (`cp -rL`, or `huggingface-cli download --local-dir DIR`)",
            path=root / rel,
        )
    return root / rel


def is_index(value: Any) -> bool:
    """An int >= 0 (not a bool): what an index read from a file must be."""
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def dataset_path(root: Path, info: dict[str, Any], field: str, **values: Any) -> Path:
    """The file `info[field]` (`data_path` / `video_path`) names for `values`, inside `root`."""
    where, template = root / INFO_PATH, info.get(field)
    allowed = _TEMPLATE_FIELDS[field]
    if not isinstance(template, str):
        raise DemolearnError(
            f"{field} is {template!r}, expected a path template", "restore meta/info.json", path=where, key=field
        )
    try:
        names = [name for _, name, _, _ in string.Formatter().parse(template) if name is not None]
    except ValueError as exc:
        raise DemolearnError(
            f"{field} {template!r} is not a path template ({exc})", "restore meta/info.json", path=where, key=field
        ) from exc
    odd = [name for name in names if name not in allowed]
    if odd:
        raise DemolearnError(
            f"{field} {template!r} uses {{{odd[0]}}}; a template may use only {', '.join(allowed)}",
            "restore meta/info.json",
            path=where,
            key=field,
        )
    for name, value in values.items():
        if name != "video_key" and not is_index(value):
            raise DemolearnError(
                f"{name} is {value!r}, expected an index >= 0",
                "restore meta/episodes/",
                path=root / "meta" / "episodes",
                key=name,
            )
    try:
        rel = template.format(**values)
    except (ValueError, TypeError) as exc:
        raise DemolearnError(
            f"{field} {template!r} is not a path template ({exc})", "restore meta/info.json", path=where, key=field
        ) from exc
    return inside(root, rel, source=where, key=field)


def read_parquet(path: Path, columns: list[str] | None = None) -> Any:
    import pyarrow as pa
    import pyarrow.parquet as pq

    if not path.is_file():
        raise DemolearnError("is missing", "restore the file from the dataset", path=path)
    try:
        meta = pq.read_metadata(path)
        claimed = sum(
            max(8 * c.num_values, c.total_uncompressed_size)
            for rg in (meta.row_group(i) for i in range(meta.num_row_groups))
            for c in (rg.column(j) for j in range(rg.num_columns))
        )
        if claimed > decode_budget(path.stat().st_size):
            raise DemolearnError(
                f"its footer claims {meta.num_rows} rows, about {claimed} bytes decoded, in a "
                f"{path.stat().st_size}-byte file",
                "restore the file from the dataset",
                path=path,
            )
        return pq.read_table(path, columns=columns)
    except (pa.ArrowException, OSError, KeyError) as exc:
        raise DemolearnError(
            f"cannot be read as parquet ({exc})", "restore the file from the dataset", path=path
        ) from exc


def _numbers(column: Any, n: int) -> np.ndarray:
    """An arrow column of n scalars, or of n lists of one length, as a (n,) or (n, D) array of numbers;
    ValueError (saying why) when it is not that."""
    import pyarrow as pa
    import pyarrow.compute as pc

    arr = column.combine_chunks()
    if len(arr) != n:
        raise ValueError(f"it has {len(arr)} rows, expected {n}")
    if pa.types.is_list(arr.type) or pa.types.is_fixed_size_list(arr.type) or pa.types.is_large_list(arr.type):
        flat = arr.flatten()
        lengths = np.asarray(pc.list_value_length(arr).to_numpy(zero_copy_only=False), dtype=float)
        if arr.null_count or flat.null_count or (lengths != lengths[0]).any():
            raise ValueError("its lists are null, hold nulls or differ in length")
        values = np.asarray(flat.to_numpy(zero_copy_only=False)).reshape(n, -1)
    else:
        if arr.null_count:
            raise ValueError(f"{arr.null_count} of its values are null")
        values = np.asarray(arr.to_numpy(zero_copy_only=False))
    if values.dtype.kind not in "biuf":
        raise ValueError(f"it holds {arr.type}, not numbers")
    return values


class Frames:
    """One episode's rows of the data parquet files (one file held open at a time) and its video frames."""

    def __init__(self, root: Path, info: dict[str, Any]) -> None:
        self.root, self.info = root, info
        self._path: Path | None = None
        self._table: Any = None
        self._videos: dict[Path, VideoReader] = {}

    def rows(self, ep: dict[str, Any]) -> Any:
        import pyarrow as pa
        import pyarrow.compute as pc

        path = dataset_path(
            self.root, self.info, "data_path", chunk_index=ep["data/chunk_index"], file_index=ep["data/file_index"]
        )
        if path != self._path:
            self._table, self._path = read_parquet(path), path
        table = self._table
        if "episode_index" not in table.column_names:
            raise DemolearnError("has no column 'episode_index'", "restore the file", path=path)
        try:
            rows = table.filter(pc.equal(table["episode_index"], ep["episode_index"]))
            if "frame_index" in rows.column_names:
                rows = rows.sort_by("frame_index")
        except pa.ArrowException as exc:
            raise DemolearnError(
                f"cannot select episode {ep['episode_index']} ({exc})",
                "restore the file",
                path=path,
                key="episode_index",
            ) from exc
        if rows.num_rows != ep["length"]:
            raise DemolearnError(
                f"holds {rows.num_rows} frames of episode {ep['episode_index']}, its metadata says {ep['length']}",
                "restore the dataset",
                path=path,
            )
        return rows

    def column(self, rows: Any, name: str, n: int, *, scalar: bool = False) -> np.ndarray:
        """Column `name` of an episode's rows: (n,) numbers if `scalar`, else (n, D)."""
        if name not in rows.column_names:
            raise DemolearnError(
                f"has no column '{name}'", "restore the file from the dataset", path=self._path, key=name
            )
        try:
            values = _numbers(rows[name], n)
            if scalar and values.size != n:
                raise ValueError(f"it holds {values.size // max(n, 1)} values per frame, expected 1")
        except ValueError as exc:
            raise DemolearnError(
                f"column '{name}' is not {n} frames of numbers: {exc}",
                "restore the file from the dataset",
                path=self._path,
                key=name,
            ) from exc
        return values.reshape(n) if scalar else values.reshape(n, -1)

    def video(self, feature: str, ep: dict[str, Any]) -> np.ndarray:
        p = f"videos/{feature}/"
        start_s = ep.get(p + "from_timestamp")
        if start_s is None or not self.info.get("video_path"):
            raise DemolearnError(
                f"has no video of '{feature}' for episode {ep['episode_index']}",
                "restore the dataset",
                path=self.root / "meta" / "episodes",
                key=p + "from_timestamp",
            )
        if not isinstance(start_s, int | float) or isinstance(start_s, bool) or not 0 <= start_s < 1e9:
            raise DemolearnError(
                f"episode {ep['episode_index']} starts at {start_s!r} s, expected a time >= 0",
                "restore meta/episodes/",
                path=self.root / "meta" / "episodes",
                key=p + "from_timestamp",
            )
        path = dataset_path(
            self.root,
            self.info,
            "video_path",
            video_key=feature,
            chunk_index=ep.get(p + "chunk_index"),
            file_index=ep.get(p + "file_index"),
        )
        if not path.is_file():
            raise DemolearnError("is missing", "restore the dataset's videos", path=path)
        reader = self._videos.setdefault(path, VideoReader(path))
        start = round(start_s * self.info["fps"])
        try:
            return reader.frames(start, start + ep["length"])
        except (ValueError, OSError, RuntimeError) as exc:
            raise DemolearnError(
                f"cannot be decoded for episode {ep['episode_index']} ({exc})",
                "restore the video, or check that this ffmpeg decodes its codec",
                path=path,
            ) from exc

    def images(self, rows: Any, feature: str) -> np.ndarray:
        if feature not in rows.column_names:
            raise DemolearnError(
                f"has no column '{feature}'", "restore the file from the dataset", path=self._path, key=feature
            )
        data: list[Any] = [v.get("bytes") if isinstance(v, dict) else v for v in rows[feature].to_pylist()]
        try:
            return np.stack([decode_image(b) for b in data])
        except (OSError, ValueError, TypeError) as exc:
            raise DemolearnError(
                f"holds an image that cannot be decoded ({exc})", "restore the dataset", path=self._path, key=feature
            ) from exc

    def camera(self, rows: Any, feature: str, ep: dict[str, Any]) -> np.ndarray:
        return (
            self.video(feature, ep)
            if self.info["features"][feature]["dtype"] == "video"
            else self.images(rows, feature)
        )

    def close(self) -> None:
        for r in self._videos.values():
            r.close()


NOT_LEROBOT = "pass the root folder of a LeRobot v3.0 dataset (the one holding meta/ and data/)"


def read_info(root: Path) -> dict[str, Any]:
    """meta/info.json of a LeRobot v3.0 dataset, checked for the fields the import reads."""
    if not root.exists():
        raise DemolearnError("dataset folder not found", "check the path", path=root)
    if not root.is_dir():
        raise DemolearnError("is a file, not a LeRobot dataset folder", NOT_LEROBOT, path=root)
    if not (root / INFO_PATH).is_file():
        raise DemolearnError(f"has no {INFO_PATH}: not a LeRobot dataset", NOT_LEROBOT, path=root)
    path = inside(root, INFO_PATH, source=root, key=INFO_PATH)
    try:
        info = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DemolearnError(f"is not valid JSON ({exc})", "restore the dataset's meta/info.json", path=path) from exc
    if not isinstance(info, dict):
        raise DemolearnError("is not a JSON object", "restore the dataset's meta/info.json", path=path)
    version = info.get("codebase_version")
    if not isinstance(version, str) or not version.startswith("v3."):
        raise DemolearnError(
            f"is a LeRobot {version} dataset, not v3.0",
            "convert it first with lerobot's `python -m lerobot.datasets.v30.convert_dataset_v21_to_v30`",
            path=path,
            key="codebase_version",
        )
    for field in INFO_FIELDS:
        if field not in info:
            raise DemolearnError(
                f"lacks '{field}', a v3.0 field", "restore the dataset's meta/info.json", path=path, key=field
            )
    features = info["features"]
    if not isinstance(features, dict) or not all(isinstance(v, dict) and "dtype" in v for v in features.values()):
        raise DemolearnError(
            "is not an object of {name: {dtype, shape, ...}}",
            "restore the dataset's meta/info.json",
            path=path,
            key="features",
        )
    for name in (ACTION, "episode_index", "frame_index"):
        if name not in features:
            raise DemolearnError(
                f"has no feature '{name}': demolearn needs one to make demos",
                "import a dataset with actions",
                path=path,
                key=f"features/{name}",
            )
    if not isinstance(info["fps"], int | float) or isinstance(info["fps"], bool) or info["fps"] <= 0:
        raise DemolearnError(f"fps is {info['fps']!r}", "restore the dataset's meta/info.json", path=path, key="fps")
    return info


def read_episodes(root: Path, info: dict[str, Any]) -> list[dict[str, Any]]:
    import pyarrow as pa

    found = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    if not found:
        raise DemolearnError(
            f"has no episode metadata ({EPISODES_PATH.format(chunk_index=0, file_index=0)})", NOT_LEROBOT, path=root
        )
    files = [inside(root, str(p.relative_to(root)), source=root, key="meta/episodes") for p in found]
    tables = [read_parquet(p) for p in files]
    cols = [c for c in tables[0].column_names if not c.startswith("stats/")]
    try:
        rows = pa.concat_tables([t.select(cols) for t in tables]).to_pylist()
    except (pa.ArrowException, KeyError) as exc:
        raise DemolearnError(
            f"episode files disagree on their columns ({exc})", "restore meta/episodes/", path=files[0]
        ) from exc
    for need in ("episode_index", "length", "data/chunk_index", "data/file_index"):
        if need not in cols:
            raise DemolearnError(f"has no column '{need}'", "restore meta/episodes/", path=files[0], key=need)
        for i, r in enumerate(rows):
            if not is_index(r[need]) or (need == "length" and r[need] < 1):
                raise DemolearnError(
                    f"row {i} has {need}={r[need]!r}, expected an integer >= {1 if need == 'length' else 0}",
                    "restore meta/episodes/",
                    path=files[0],
                    key=need,
                )
    rows.sort(key=lambda r: r["episode_index"])
    for a, b in itertools.pairwise(rows):
        if a["episode_index"] == b["episode_index"]:
            raise DemolearnError(
                f"lists episode_index {a['episode_index']} twice",
                "restore meta/episodes/",
                path=files[0],
                key="episode_index",
            )
    if len(rows) != info["total_episodes"]:
        raise DemolearnError(
            f"lists {len(rows)} episodes, info.json total_episodes={info['total_episodes']}",
            "restore the dataset",
            path=root / "meta" / "episodes",
        )
    return rows


def read_tasks(root: Path) -> dict[int, str]:
    table = read_parquet(inside(root, TASKS_PATH, source=root, key=TASKS_PATH))
    names = table.column_names
    text = next((c for c in ("task", "__index_level_0__") if c in names), None)
    if text is None or "task_index" not in names:
        raise DemolearnError(
            f"has columns {names}, expected task_index and the task text",
            "restore meta/tasks.parquet",
            path=root / TASKS_PATH,
        )
    return dict(zip(table["task_index"].to_pylist(), table[text].to_pylist()))
