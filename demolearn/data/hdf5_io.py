"""Read and write robomimic's HDF5 layout exactly.

Layout::

    data/                      attrs: total (samples), env_args (JSON string)
      demo_<i>/                attrs: num_samples, model_file (MuJoCo xml)
        actions (T, A)  rewards (T,)  dones (T,)  states (T, S)
        obs/<key> (T, ...)     next_obs/<key> (T, ...)
    mask/<filter_key>          array of demo names (bytes)

Files are written to a temporary sibling and renamed into place on success, so an interrupted
write never leaves a half-written dataset behind.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any, Self

import h5py
import numpy as np

from demolearn.errors import DemolearnError
from demolearn.fileio import fsync_path

DONE_MODES = (0, 1, 2)
"""robomimic's done modes: 0 = task success, 1 = end of trajectory, 2 = either (the paper's)."""


def as_text(value: Any) -> str:
    """An attribute or array element as text: bytes (h5py's fixed-length strings) decoded."""
    return value.decode() if isinstance(value, bytes) else str(value)


def is_image_key(key: str, shape: tuple[int, ...]) -> bool:
    """Whether an observation key of a stored array of `shape` (T, ...) holds images: its name
    ends in `_image` (robomimic's convention) or it holds (T, H, W, C) arrays. The validator holds
    every such key to uint8 HWC (`data.validate`); the writer stores them compressed by frame."""
    return key.endswith("_image") or len(shape) == 4


def demo_sort_key(name: str) -> tuple[int, str]:
    m = re.search(r"(\d+)$", name)
    return (int(m.group(1)) if m else 1 << 30, name)


def compute_dones(success: np.ndarray, mode: int = 2) -> np.ndarray:
    """Dones as in the paper's appendix: success in s' (mode 0), last step (1), or both (2)."""
    if mode not in DONE_MODES:
        raise DemolearnError(f"done mode {mode} is not one of {DONE_MODES}", "use 0, 1 or 2")
    dones = np.zeros(len(success), dtype=np.int64)
    if mode in (0, 2):
        dones |= np.asarray(success, dtype=np.int64)
    if mode in (1, 2) and len(dones):
        dones[-1] = 1
    return dones


def remove_stale_temps(path: Path) -> None:
    """Delete temp siblings left by writers that were killed (their process no longer exists)."""
    for tmp in path.parent.glob(f".{path.name}.tmp-*"):
        pid = tmp.name.rsplit("-", 1)[-1]
        if not pid.isdigit():
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            tmp.unlink(missing_ok=True)
        except PermissionError:
            pass


class DatasetWriter:
    """Writes demos one at a time into a temp file; `commit` renames it into place."""

    def __init__(
        self, path: str | os.PathLike[str], env_args: Mapping[str, Any], attrs: Mapping[str, Any] | None = None
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        remove_stale_temps(self.path)
        self.tmp = self.path.with_name(f".{self.path.name}.tmp-{os.getpid()}")
        self.file = h5py.File(self.tmp, "w")
        self.data = self.file.create_group("data")
        self.data.attrs["env_args"] = json.dumps(env_args)
        for key, value in (attrs or {}).items():
            self.data.attrs[key] = value
        self.total = 0
        self.names: list[str] = []
        self.masks: dict[str, list[str]] = {}

    def add(
        self,
        *,
        actions: np.ndarray,
        states: np.ndarray,
        obs: Mapping[str, np.ndarray],
        next_obs: Mapping[str, np.ndarray],
        rewards: np.ndarray,
        dones: np.ndarray,
        model_xml: str,
        attrs: Mapping[str, Any] | None = None,
        extra: Mapping[str, np.ndarray] | None = None,
        name: str | None = None,
    ) -> str:
        """Add one demo, named `name` (default `demo_<i>`, i counting from 0)."""
        name = name or f"demo_{len(self.names)}"
        grp = self.data.create_group(name)
        n = int(actions.shape[0])
        grp.attrs["num_samples"] = n
        grp.attrs["model_file"] = model_xml
        for key, value in (attrs or {}).items():
            grp.attrs[key] = value
        grp.create_dataset("actions", data=np.asarray(actions, dtype=np.float64))
        grp.create_dataset("states", data=np.asarray(states, dtype=np.float64))
        grp.create_dataset("rewards", data=np.asarray(rewards, dtype=np.float64))
        grp.create_dataset("dones", data=np.asarray(dones, dtype=np.int64))
        for key, value in (extra or {}).items():
            grp.create_dataset(key, data=value)
        for group_name, arrays in (("obs", obs), ("next_obs", next_obs)):
            g = grp.create_group(group_name)
            for key, value in arrays.items():
                value = np.asarray(value)
                if is_image_key(key, value.shape):
                    g.create_dataset(
                        key, data=value, chunks=(1, *value.shape[1:]), compression="gzip", compression_opts=1
                    )
                else:
                    g.create_dataset(key, data=value)
        self.total += n
        self.names.append(name)
        return name

    def set_mask(self, key: str, demos: Iterable[str]) -> None:
        self.masks[key] = sorted(demos, key=demo_sort_key)

    def commit(self, check: Callable[[Path], object] | None = None) -> Path:
        """Close the temp file, call `check(temp_path)` on it, and rename it onto `path`.

        A failure (in `check`, or anywhere here) removes the temp file and leaves `path` as it was.
        """
        self.data.attrs["total"] = self.total
        if self.masks:
            mask = self.file.create_group("mask")
            for key, demos in self.masks.items():
                mask.create_dataset(key, data=np.array(demos, dtype="S"))
        self.file.close()
        try:
            if check is not None:
                check(self.tmp)
            fsync_path(self.tmp)
            os.replace(self.tmp, self.path)
        except BaseException:
            self.tmp.unlink(missing_ok=True)
            raise
        fsync_path(self.path.parent)
        return self.path

    def abort(self) -> None:
        try:
            self.file.close()
        finally:
            self.tmp.unlink(missing_ok=True)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is not None:
            self.abort()
        elif self.file.id.valid:
            self.commit()


def write_masks(path: str | os.PathLike[str], masks: Mapping[str, Iterable[str]]) -> None:
    """Add or replace filter keys in an existing file (rewritten atomically through a copy)."""
    import shutil

    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    shutil.copyfile(path, tmp)
    try:
        with h5py.File(tmp, "a") as f:
            demos = set(f["data"].keys())
            grp = f.require_group("mask")
            for key, names in masks.items():
                names = sorted(names, key=demo_sort_key)
                missing = [n for n in names if n not in demos]
                if missing:
                    raise DemolearnError(
                        f"filter key names missing demo '{missing[0]}'",
                        "only name demos under data/",
                        path=path,
                        key=f"mask/{key}",
                    )
                if key in grp:
                    del grp[key]
                grp.create_dataset(key, data=np.array(names, dtype="S"))
        fsync_path(tmp)
        os.replace(tmp, path)
        fsync_path(path.parent)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def open_dataset(path: str | os.PathLike[str], *, chunk_cache: bool = True) -> h5py.File:
    """Open a dataset read-only, turning every way it can be unreadable into one clear error.

    `chunk_cache=False` for reading everything once: HDF5 keeps a chunk cache (1 MB) per open
    dataset, which for a loader holding hundreds of per-demo image datasets adds up to more RAM
    than the images themselves (measured: 200 Lift demos, 356 MB of images, +480 MB).
    """
    p = Path(path)
    if not p.exists():
        raise DemolearnError("dataset file not found", "check the path or run `demolearn generate`", path=p)
    if p.is_dir():
        raise DemolearnError("is a directory, not an HDF5 file", "pass the .hdf5 file", path=p)
    if not h5py.is_hdf5(p):
        raise DemolearnError("not an HDF5 file (or truncated)", "regenerate or re-download it", path=p)
    try:
        f = h5py.File(p, "r") if chunk_cache else h5py.File(p, "r", rdcc_nbytes=0, rdcc_nslots=1)
    except OSError as exc:
        raise DemolearnError(f"cannot be opened as HDF5 ({exc})", "regenerate or re-download it", path=p) from exc
    try:
        if not isinstance(f.get("data", getlink=True), h5py.HardLink) or not isinstance(f["data"], h5py.Group):
            what = "has no 'data' group" if "data" not in f else "has 'data' but it is not a group in this file"
            raise DemolearnError(
                f"{what}: not a robomimic-layout dataset",
                "pass a robomimic / robosuite demonstration file",
                path=p,
                key="data",
            )
        refuse_outside_storage(f, p)
    except BaseException:
        f.close()
        raise
    return f


def refuse_outside_storage(f: h5py.File, path: Path) -> None:
    """Refuse external links, external storage and virtual datasets anywhere in the file.

    Each makes reading the file read other files, named by the file itself: a dataset would not
    be the self-contained thing its hash and checks describe, and a crafted one could make a
    command read (or, with links followed by writers, copy) arbitrary files.
    """
    fix = "copy the data into the file (h5py: read it and write it as a plain dataset), or pass a plain file"
    groups: list[h5py.Group] = [f]
    try:
        while groups:
            grp = groups.pop()
            for name in grp:
                where = f"{grp.name.rstrip('/')}/{name}".lstrip("/")
                link = grp.get(name, getlink=True)
                if isinstance(link, h5py.ExternalLink):
                    raise DemolearnError(
                        f"is an external link to {link.filename}:{link.path}", fix, path=path, key=where
                    )
                if isinstance(link, h5py.SoftLink):
                    raise DemolearnError(f"is a soft link to {link.path}", fix, path=path, key=where)
                obj = grp.get(name)
                if isinstance(obj, h5py.Group):
                    groups.append(obj)
                elif isinstance(obj, h5py.Dataset):
                    if obj.is_virtual:
                        raise DemolearnError(
                            "is a virtual dataset (its data lives in other files)", fix, path=path, key=where
                        )
                    if obj.external:
                        raise DemolearnError(
                            f"keeps its data in external file(s) {obj.external[0][0]!r}", fix, path=path, key=where
                        )
    except (OSError, RuntimeError, KeyError, ValueError) as exc:
        raise DemolearnError(
            f"cannot be read: the file is corrupt ({exc})", "regenerate or re-download it", path=path
        ) from exc


def json_object_attr(f: h5py.File, name: str) -> dict[str, Any] | None:
    """`data.attrs[name]` parsed as a JSON object (None when absent); one line if it is not one."""
    raw = f["data"].attrs.get(name)
    if raw is None:
        return None
    if isinstance(raw, bytes):
        raw = raw.decode()
    try:
        value = json.loads(raw)
    except json.JSONDecodeError as exc:
        raise DemolearnError(
            f"{name} is not valid JSON ({exc})", f"rewrite data.attrs['{name}']", path=f.filename, key=f"data/{name}"
        ) from exc
    if not isinstance(value, dict):
        raise DemolearnError(
            f"{name} is not a JSON object", f"rewrite data.attrs['{name}']", path=f.filename, key=f"data/{name}"
        )
    return value


def read_env_args(f: h5py.File) -> dict[str, Any] | None:
    """The env metadata, or None when the dataset has none (e.g. a real-robot dataset)."""
    value = json_object_attr(f, "env_args")
    if value is None:
        return None
    for field, types, what in (
        ("env_name", (str,), "a string"),
        ("type", (int,), "an integer"),
        ("env_kwargs", (dict,), "a JSON object"),
        ("env_version", (str,), "a string"),
    ):
        if field in value and (not isinstance(value[field], types) or isinstance(value[field], bool)):
            raise DemolearnError(
                f"env_args '{field}' is {value[field]!r}, expected {what}",
                "rewrite data.attrs['env_args']",
                path=f.filename,
                key=f"data/env_args/{field}",
            )
    robots = value.get("env_kwargs", {}).get("robots")
    if robots is not None and not (
        isinstance(robots, str) or isinstance(robots, list) and all(isinstance(r, str) for r in robots)
    ):
        raise DemolearnError(
            f"env_args robots is {robots!r}, expected a robot name or a list of names",
            "rewrite data.attrs['env_args']",
            path=f.filename,
            key="data/env_args/env_kwargs/robots",
        )
    return value


def list_demos(f: h5py.File, filter_key: str | None = None) -> list[str]:
    """Demo names in order, optionally restricted to a filter key."""
    demos = sorted(f["data"].keys(), key=demo_sort_key)
    if filter_key is None:
        if not demos:
            raise DemolearnError("has no demos under data/", "regenerate the dataset", path=f.filename, key="data")
        return demos
    masks = _mask_group(f)
    if filter_key not in masks:
        raise DemolearnError(
            f"no filter key '{filter_key}'",
            f"use one of {sorted(masks) or '(none)'} or `demolearn dataset split`",
            path=f.filename,
            key=f"mask/{filter_key}",
        )
    if not isinstance(masks[filter_key], h5py.Dataset):
        raise DemolearnError(
            "is a group, expected an array of demo names",
            "rebuild it with `demolearn dataset split`",
            path=f.filename,
            key=f"mask/{filter_key}",
        )
    names = [as_text(n) for n in np.atleast_1d(masks[filter_key][()])]
    if not names:
        raise DemolearnError(
            f"filter key '{filter_key}' selects no demos",
            "use a larger filter key or dataset",
            path=f.filename,
            key=f"mask/{filter_key}",
        )
    present, seen = set(demos), set()
    for n in names:
        if n not in present:
            raise DemolearnError(
                f"filter key names missing demo '{n}'",
                "rebuild the filter keys",
                path=f.filename,
                key=f"mask/{filter_key}",
            )
        if n in seen:
            raise DemolearnError(
                f"filter key names demo '{n}' twice",
                "rebuild the filter keys (`demolearn dataset split --force`)",
                path=f.filename,
                key=f"mask/{filter_key}",
            )
        seen.add(n)
    return sorted(names, key=demo_sort_key)


def _mask_group(f: h5py.File) -> h5py.Group | dict[str, Any]:
    masks = f.get("mask", {})
    if not isinstance(masks, (h5py.Group, dict)):
        raise DemolearnError(
            "'mask' is an array, expected a group of filter keys",
            "rebuild the filter keys with `demolearn dataset split`",
            path=f.filename,
            key="mask",
        )
    return masks


def list_filter_keys(f: h5py.File) -> list[str]:
    return sorted(_mask_group(f).keys())
