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
The output goes through `DatasetWriter`: a temp file, checked by the dataset validator before it
is renamed into place, so a file that fails the check never replaces an existing OUT.

The folder is untrusted input. Every file read lies inside it (`inside`: no absolute path, no
`..`, no symlink out), the path templates of meta/info.json may use only their own fields, the
side file is opened with `open_dataset`'s checks (no external links or storage), and what a
file's header asks to allocate (video frames, images, parquet columns, side-file arrays) is
bounded by the file's size (`lerobot_format.decode_budget`). Malformed content is one line.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from demolearn.data.hdf5_io import DatasetWriter, compute_dones, open_dataset
from demolearn.data.lerobot_format import (
    ACTION,
    DONE,
    IMAGES,
    INFO_PATH,
    REWARD,
    SIDE_FORMAT,
    SIDE_PATH,
    SIDE_VERSION,
    STATE,
    decode_budget,
)
from demolearn.data.lerobot_read import (
    Frames,
    inside,
    is_index,
    read_episodes,
    read_info,
    read_tasks,
)
from demolearn.data.validate import Scan, require_valid
from demolearn.errors import DemolearnError
from demolearn.fileio import check_output
from demolearn.progress import progress

_SIDE_FIX = "remove meta/demolearn.hdf5 to import the folder as a plain LeRobot dataset"


def _plain_key(feature: str) -> str:
    if feature.startswith(IMAGES):
        return feature[len(IMAGES) :] + "_image"
    return feature.removeprefix("observation.").replace(".", "_")


def import_lerobot(
    root: str | Path, out: str | Path, *, force: bool = False, show_progress: bool = True
) -> dict[str, Any]:
    """Write `out`, a robomimic-layout dataset of the LeRobot v3.0 dataset at `root`."""
    root, out = Path(root), Path(out)
    info = read_info(root)
    check_output(out, force=force)
    episodes = read_episodes(root, info)
    tasks = read_tasks(root)
    side_path = inside(root, SIDE_PATH, source=root, key=SIDE_PATH)
    side = open_dataset(side_path) if side_path.is_file() else None
    frames = Frames(root, info)
    try:
        plan: _SidePlan | _PlainPlan = (
            _SidePlan(side, side_path, episodes, info) if side is not None else _PlainPlan(root, info, episodes, tasks)
        )
        sc = _write(plan, frames, episodes, out, show_progress)
    finally:
        frames.close()
        if side is not None:
            side.close()
    return {
        "path": out,
        "num_demos": len(sc.demos),
        "frames": sum(d.length for d in sc.demos),
        "side_file": side is not None,
        "env_args": sc.env_args is not None,
        "obs": {k: list(s) for k, (s, _) in sc.obs.items()},
        "filter_keys": sorted(sc.masks),
        "ignored": plan.ignored,
    }


def _write(
    plan: _SidePlan | _PlainPlan, frames: Frames, episodes: list[dict[str, Any]], out: Path, show_progress: bool
) -> Scan:
    """Every episode into a temp file, validated before it replaces `out`."""
    writer = plan.writer(out)
    scans: list[Scan] = []
    bar = progress(total=len(episodes), desc="import-lerobot", enabled=show_progress)
    try:
        for i, ep in enumerate(episodes):
            rows = frames.rows(ep)
            plan.add(writer, i, ep, rows, frames)
            bar.update(1)
        writer.commit(check=lambda tmp: scans.append(_checked(tmp, out)))
    except BaseException:
        writer.abort()
        raise
    finally:
        bar.close()
    return scans[0]


def _checked(tmp: Path, out: Path) -> Scan:
    try:
        return require_valid(tmp)
    except DemolearnError as exc:
        where = f"{out} is left as it was" if out.exists() else f"{out} is not written"
        raise DemolearnError(
            f"the import is not a valid dataset ({where}): " + str(exc).replace(str(tmp), str(out))
        ) from exc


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
                    raise DemolearnError(
                        f"features '{name}' and another both map to obs key '{key}'",
                        "rename one of them in meta/info.json",
                        path=root / INFO_PATH,
                        key=f"features/{name}",
                    )
                self.obs[name] = key
            elif name not in (ACTION, REWARD, DONE, "timestamp", "frame_index", "episode_index", "index", "task_index"):
                self.ignored.append(name)
        self.names = {ep["episode_index"]: f"demo_{i}" for i, ep in enumerate(episodes)}
        self.masks = self._splits(root, info.get("splits") or {})

    def _splits(self, root: Path, splits: Any) -> dict[str, list[str]]:
        """`splits` ("start:stop" episode ranges) as filter keys of the episodes there are."""
        if not isinstance(splits, dict):
            raise DemolearnError(
                f'splits is {splits!r}, expected {{name: "start:stop"}}',
                "fix meta/info.json",
                path=root / INFO_PATH,
                key="splits",
            )
        masks: dict[str, list[str]] = {}
        for key, span in splits.items():
            try:
                a, b = (int(x) for x in str(span).split(":"))
            except ValueError:
                raise DemolearnError(
                    f"split '{key}' is {span!r}, expected \"start:stop\"",
                    "fix meta/info.json",
                    path=root / INFO_PATH,
                    key=f"splits/{key}",
                ) from None
            picked = [name for e, name in self.names.items() if a <= e < b]
            if picked:
                masks[key] = picked
        return masks

    def writer(self, out: Path) -> DatasetWriter:
        keep = ("codebase_version", "robot_type", "fps", "total_episodes", "total_frames")
        w = DatasetWriter(out, {}, attrs={"lerobot_info": json.dumps({k: self.info.get(k) for k in keep})})
        del w.data.attrs["env_args"]
        for key, names in self.masks.items():
            w.set_mask(key, names)
        return w

    def add(self, w: DatasetWriter, i: int, ep: dict[str, Any], rows: Any, frames: Frames) -> None:
        n = int(ep["length"])
        feats = self.info["features"]
        obs = {}
        for name, key in self.obs.items():
            if feats[name]["dtype"] in ("image", "video"):
                obs[key] = frames.camera(rows, name, ep)
            else:
                obs[key] = frames.column(rows, name, n)
        nxt = {k: np.concatenate([v[1:], v[-1:]]) for k, v in obs.items()}
        rewards = frames.column(rows, REWARD, n, scalar=True) if REWARD in rows.column_names else np.zeros(n)
        dones = (
            frames.column(rows, DONE, n, scalar=True).astype(np.int64)
            if DONE in rows.column_names
            else compute_dones(np.zeros(n, dtype=bool), 1)
        )
        task_names = ep.get("tasks")
        if not (isinstance(task_names, list) and task_names and all(isinstance(t, str) for t in task_names)):
            task_names = sorted(
                {str(self.tasks.get(int(t), t)) for t in frames.column(rows, "task_index", n, scalar=True)}
            )
        name = w.add(
            actions=frames.column(rows, ACTION, n),
            states=np.zeros((n, 0)),
            obs=obs,
            next_obs=nxt,
            rewards=rewards,
            dones=dones,
            model_xml="",
            attrs={"lerobot_tasks": json.dumps(task_names)},
            name=self.names[ep["episode_index"]],
        )
        del w.data[name]["states"]
        del w.data[name].attrs["model_file"]


def _side_json(side: h5py.File, path: Path, name: str, kind: type) -> Any:
    """Side-file attribute `name`, parsed as JSON of type `kind`."""
    raw = side.attrs.get(name)
    if isinstance(raw, bytes):
        raw = raw.decode(errors="replace")
    try:
        value = json.loads(raw) if isinstance(raw, str) else None
    except json.JSONDecodeError:
        value = None
    if not isinstance(value, kind):
        raise DemolearnError(f"attribute '{name}' is not a JSON {kind.__name__}", _SIDE_FIX, path=path, key=name)
    return value


def _side_read(obj: Any, path: Path, key: str) -> np.ndarray:
    """A side-file array, refused when it would decode to more than its stored size allows."""
    if not isinstance(obj, h5py.Dataset):
        raise DemolearnError("is missing or not an array", _SIDE_FIX, path=path, key=key)
    try:
        claimed = obj.size * obj.dtype.itemsize
        if claimed > decode_budget(obj.id.get_storage_size()):
            raise DemolearnError(
                f"claims {claimed} bytes from {obj.id.get_storage_size()} stored", _SIDE_FIX, path=path, key=key
            )
        return np.asarray(obj[()])
    except (OSError, RuntimeError, TypeError, ValueError) as exc:
        raise DemolearnError(f"cannot be read ({exc})", _SIDE_FIX, path=path, key=key) from exc


def _check_layout(layout: list[Any], info: dict[str, Any], path: Path) -> None:
    """Each entry of the side file's obs_layout: an obs key, a numeric dtype, a shape, and where it comes
    from (a span of observation.state, or a camera feature of info.json)."""
    seen: set[str] = set()
    for i, e in enumerate(layout):
        ok = (
            isinstance(e, dict)
            and isinstance(e.get("key"), str)
            and e["key"] not in seen
            and isinstance(e.get("feature"), str)
            and isinstance(e.get("shape"), list)
            and all(is_index(d) for d in e["shape"])
        )
        try:
            ok = ok and np.dtype(e["dtype"]).kind in "biuf"
        except (TypeError, ValueError, KeyError):
            ok = False
        if ok and e["feature"] == STATE:
            ok = (
                is_index(e.get("start"))
                and is_index(e.get("stop"))
                and e["stop"] - e["start"] == int(np.prod(e["shape"], dtype=np.int64))
            )
        elif ok:
            ok = info["features"].get(e["feature"], {}).get("dtype") in ("image", "video")
        if not ok:
            raise DemolearnError(
                f"obs_layout entry {i} is not an observation of this dataset ({e!r:.120})",
                _SIDE_FIX,
                path=path,
                key="obs_layout",
            )
        seen.add(e["key"])


class _SidePlan:
    """A dataset `export-lerobot` wrote: the side file restores what LeRobot's layout has no place for."""

    def __init__(self, side: h5py.File, path: Path, episodes: list[dict[str, Any]], info: dict[str, Any]) -> None:
        version = side.attrs.get("version", -1)
        if (
            side.attrs.get("format") != SIDE_FORMAT
            or not isinstance(version, int | np.integer)
            or int(version) != SIDE_VERSION
        ):
            raise DemolearnError(f"is not a version-{SIDE_VERSION} demolearn side file", _SIDE_FIX, path=path)
        self.side, self.path = side, path
        self.demos: list[str] = _side_json(side, path, "demos", list)
        self.layout: list[dict[str, Any]] = _side_json(side, path, "obs_layout", list)
        self.has_next = bool(side.attrs.get("has_next_obs", False))
        self.ignored: list[str] = []
        _check_layout(self.layout, info, path)
        if len(self.demos) != len(episodes):
            raise DemolearnError(
                f"describes {len(self.demos)} demos, the dataset has {len(episodes)} episodes", _SIDE_FIX, path=path
            )
        if len(set(self.demos)) != len(self.demos) or not all(isinstance(d, str) and d for d in self.demos):
            raise DemolearnError(
                "attribute 'demos' is not a list of distinct demo names", _SIDE_FIX, path=path, key="demos"
            )
        for ep, name in zip(episodes, self.demos):
            g = side["data"].get(name)
            want = g.attrs.get("num_samples", ep["length"]) if isinstance(g, h5py.Group) else None
            if not isinstance(want, int | np.integer) or int(want) != ep["length"]:
                raise DemolearnError(
                    f"says {name} has {want} steps, episode {ep['episode_index']} has {ep['length']}",
                    _SIDE_FIX,
                    path=path,
                    key=f"data/{name}",
                )

    def writer(self, out: Path) -> DatasetWriter:
        w = DatasetWriter(out, {})
        del w.data.attrs["env_args"]
        for k, v in self.side["data"].attrs.items():
            w.data.attrs[k] = v
        masks = self.side.get("mask", {})
        for key in masks:
            names = _side_read(masks[key], self.path, f"mask/{key}")
            w.set_mask(
                key, [n.decode(errors="replace") if isinstance(n, bytes) else str(n) for n in np.atleast_1d(names)]
            )
        return w

    def add(self, w: DatasetWriter, i: int, ep: dict[str, Any], rows: Any, frames: Frames) -> None:
        n, name = int(ep["length"]), self.demos[i]
        g = self.side["data"][name]
        obs = self._obs(rows, ep, frames, n)
        nxt: dict[str, np.ndarray] = {}
        if self.has_next:
            for k, v in obs.items():
                whole = f"next_obs/{k}"
                nxt[k] = (
                    _side_read(g.get(whole), self.path, f"data/{name}/{whole}")
                    if whole in g
                    else np.concatenate(
                        [v[1:], _side_read(g.get(f"next_obs_tail/{k}"), self.path, f"data/{name}/next_obs_tail/{k}")]
                    )
                )
        skip = ("states", "next_obs", "next_obs_tail")
        extra = {
            k: _side_read(g[k], self.path, f"data/{name}/{k}")
            for k in g
            if k not in skip and isinstance(g[k], h5py.Dataset)
        }
        attrs = {k: v for k, v in g.attrs.items() if k not in ("num_samples", "model_file", "__absent__")}
        states = _side_read(g["states"], self.path, f"data/{name}/states") if "states" in g else np.zeros((n, 0))
        w.add(
            actions=frames.column(rows, ACTION, n),
            states=states,
            obs=obs,
            next_obs=nxt,
            rewards=frames.column(rows, REWARD, n, scalar=True),
            dones=frames.column(rows, DONE, n, scalar=True).astype(np.int64),
            model_xml=g.attrs.get("model_file", ""),
            attrs=attrs,
            extra=extra,
            name=name,
        )
        grp = w.data[name]
        if "model_file" not in g.attrs:
            del grp.attrs["model_file"]
        if "states" not in g:
            del grp["states"]
        if not self.has_next:
            del grp["next_obs"]
        absent = g.attrs.get("__absent__", "[]")
        for k in ("rewards", "dones"):
            if isinstance(absent, str) and f'"{k}"' in absent:
                del grp[k]

    def _obs(self, rows: Any, ep: dict[str, Any], frames: Frames, n: int) -> dict[str, np.ndarray]:
        """The episode's observations: spans of observation.state and camera frames, in the layout's shapes."""
        state = frames.column(rows, STATE, n) if any(e["feature"] == STATE for e in self.layout) else None
        obs: dict[str, np.ndarray] = {}
        for e in self.layout:
            if e["feature"] == STATE:
                assert state is not None
                if state.shape[1] < e["stop"]:
                    raise DemolearnError(
                        f"has {state.shape[1]} values per frame, the side file's '{e['key']}' needs {e['stop']}",
                        _SIDE_FIX,
                        path=frames._path,
                        key=STATE,
                    )
                values = state[:, e["start"] : e["stop"]].reshape(n, *e["shape"])
            else:
                values = frames.camera(rows, e["feature"], ep)
                if values.shape[1:] != tuple(e["shape"]):
                    raise DemolearnError(
                        f"frames of '{e['feature']}' are {values.shape[1:]}, the side file says {tuple(e['shape'])}",
                        _SIDE_FIX,
                        path=self.path,
                        key="obs_layout",
                    )
            obs[e["key"]] = values.astype(e["dtype"])
        return obs
