"""Inspect and validate a dataset: one full scan, every problem as one `DemolearnError` line.

`validate` reads every demo (metadata, actions, states, rewards, dones, low-dim observations;
images by shape and dtype) and returns the problems it finds, each naming file, key and fix.
`dataset_info` runs it, raises the first problem, and otherwise summarizes the file: demos,
samples, observation keys, action ranges, filter keys, and trajectory lengths per filter key,
operator tier and operator.

Both read robomimic's processed layout and the raw layouts `extract-obs` converts (robosuite's
`collect_human_demonstrations.py` output and robomimic's `convert_robosuite.py` output), which
have states and actions but no observations.
"""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from demolearn.data.hdf5_io import demo_sort_key, list_filter_keys, open_dataset, read_env_args
from demolearn.envs.object_layout import LAYOUT_FIELD, layout_of
from demolearn.errors import DemolearnError
from demolearn.progress import progress

STANDARD_DATASETS = ("actions", "states", "rewards", "dones")
OBS_GROUPS = ("obs", "next_obs")
_REGENERATE = ("regenerate this demo, or leave it out: `demolearn dataset subset FILE --exclude DEMO --name clean` "
               "and train with --set train.filter_key=clean")


def is_image_key(key: str, shape: tuple[int, ...]) -> bool:
    """Image keys end in `_image` (robomimic's convention) or hold (T, H, W, C) arrays."""
    return key.endswith("_image") or len(shape) == 4


def _text(value: Any) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


def env_metadata(f: h5py.File) -> dict[str, Any] | None:
    """robomimic `env_args`, or one built from a raw robosuite file's `env` / `env_info` attrs."""
    args = read_env_args(f)
    if args is not None:
        return args
    attrs = f["data"].attrs
    if "env" not in attrs:
        return None
    env_kwargs: dict[str, Any] = {}
    if "env_info" in attrs:
        try:
            env_kwargs = json.loads(_text(attrs["env_info"]))
        except json.JSONDecodeError as exc:
            raise DemolearnError(f"env_info is not valid JSON ({exc})", "rewrite data.attrs['env_info']",
                                 path=f.filename, key="data/env_info") from exc
        if not isinstance(env_kwargs, dict):
            raise DemolearnError("env_info is not a JSON object", "rewrite data.attrs['env_info']",
                                 path=f.filename, key="data/env_info")
    env_kwargs.pop("env_name", None)
    return {"env_name": _text(attrs["env"]), "type": 1, "env_kwargs": env_kwargs,
            "env_version": _text(attrs.get("repository_version", "unknown"))}


def env_action_dim(env_args: dict[str, Any] | None) -> int | None:
    """Action size of a robosuite env from its metadata: 7 per arm (6 OSC deltas + gripper)."""
    if not env_args or env_args.get("type", 1) != 1:
        return None
    robots = env_args.get("env_kwargs", {}).get("robots", ["Panda"])
    return 7 * (len(robots) if isinstance(robots, (list, tuple)) else 1)


def check_env_name(env_args: dict[str, Any], path: object) -> None:
    """A robosuite env name this robosuite knows (tasks table first, robosuite only if needed)."""
    from demolearn.envs.tasks import ENV_NAME_TO_TASK

    if env_args.get("type", 1) != 1:
        return
    name = env_args.get("env_name")
    if name in ENV_NAME_TO_TASK:
        return
    if not isinstance(name, str) or not name:
        raise DemolearnError("env metadata has no 'env_name'", "rewrite data.attrs['env_args']",
                             path=path, key="data/env_args/env_name")
    import importlib

    importlib.import_module("demolearn.envs")  # first: it quiets robosuite's import chatter
    import robosuite

    if name not in robosuite.ALL_ENVIRONMENTS:
        raise DemolearnError(f"unknown robosuite env '{name}'",
                             f"use one of {', '.join(sorted(ENV_NAME_TO_TASK))} in data.attrs['env_args']",
                             path=path, key="data/env_args/env_name")


@dataclass
class DemoRecord:
    name: str
    length: int
    operator: str | None = None
    tier: str | None = None
    skill: float | None = None
    """The generating policy's skill (MG datasets made by `demolearn generate`)."""
    success: bool | None = None
    """The sparse reward reached 1 (None: the demo has no rewards)."""


@dataclass
class Scan:
    """What one pass over a dataset found."""

    path: Path
    env_args: dict[str, Any] | None
    demos: list[DemoRecord] = field(default_factory=list)
    obs: dict[str, tuple[tuple[int, ...], str]] = field(default_factory=dict)
    has_next_obs: bool = False
    action_min: np.ndarray | None = None
    action_max: np.ndarray | None = None
    masks: dict[str, list[str]] = field(default_factory=dict)
    attrs: dict[str, Any] = field(default_factory=dict)
    problems: list[DemolearnError] = field(default_factory=list)
    raw: bool = False
    """States and actions only: run `demolearn dataset extract-obs`."""


class _Scanner:
    def __init__(self, f: h5py.File, path: Path, full: bool) -> None:
        self.f, self.path, self.full = f, path, full
        self.problems: list[DemolearnError] = []

    def problem(self, what: str, fix: str, key: str) -> None:
        self.problems.append(DemolearnError(what, fix, path=self.path, key=key))

    def read(self, grp: h5py.Group, name: str, key: str, *, values: bool = True) -> np.ndarray | h5py.Dataset | None:
        obj = grp.get(name)
        if not isinstance(obj, h5py.Dataset):
            what = "is missing" if obj is None else "is a group, expected an array"
            self.problem(what, _REGENERATE, key)
            return None
        try:
            return np.asarray(obj[()]) if values else obj
        except (OSError, RuntimeError, ValueError, TypeError) as exc:
            self.problem(f"cannot be read: the file is corrupt ({exc})", "regenerate or re-download the file", key)
            return None

    def finite(self, arr: np.ndarray, key: str) -> bool:
        if arr.dtype.kind in "fc" and not np.isfinite(arr).all():
            t = int(np.argwhere(~np.isfinite(arr.reshape(len(arr), -1)).all(axis=1))[0][0]) if arr.ndim else 0
            self.problem(f"contains NaN or inf (first at step {t})", _REGENERATE, key)
            return False
        if arr.dtype.kind not in "fciub":
            self.problem(f"has non-numeric dtype {arr.dtype}", _REGENERATE, key)
            return False
        return True


def scan(path: str | Path, *, full: bool = True, show_progress: bool = False) -> Scan:
    """Read the whole dataset once; problems are collected, not raised.

    `full=False` checks images by shape and dtype only (without decompressing them).
    """
    p = Path(path)
    with open_dataset(p) as f:
        sc = _Scanner(f, p, full)
        try:
            env_args = env_metadata(f)
            if env_args is not None:
                check_env_name(env_args, p)
        except DemolearnError as exc:
            sc.problems.append(exc)
            env_args = None
        out = Scan(path=p, env_args=env_args, attrs={k: _attr(v) for k, v in f["data"].attrs.items()
                                                     if k not in ("env_args", "env_info")})
        want_dim = env_action_dim(env_args)
        names = sorted(f["data"].keys(), key=demo_sort_key)
        if not names:
            sc.problem("has no demos under data/", "regenerate the dataset", "data")
        total = 0
        ref_obs: dict[str, dict[str, tuple[tuple[int, ...], str]]] | None = None
        ref_state_dim: int | None = None
        amin: list[np.ndarray] = []
        amax: list[np.ndarray] = []
        bar = progress(total=len(names), desc="scan", enabled=show_progress)
        for name in names:
            bar.update(1)
            where = f"data/{name}"
            try:
                demo = f["data"][name]
                if not isinstance(demo, h5py.Group):
                    sc.problem("is an array, expected a demo group", "remove it from data/", where)
                    continue
                actions = sc.read(demo, "actions", f"{where}/actions")
                if actions is None:
                    continue
                if actions.ndim != 2:
                    sc.problem(f"has shape {actions.shape}, expected (T, action_dim)", _REGENERATE, f"{where}/actions")
                    continue
                n = int(actions.shape[0])
                total += n
                if want_dim is not None and actions.shape[1] != want_dim:
                    sc.problem(f"actions are {actions.shape[1]}-dim but the env '{env_args['env_name']}' "  # type: ignore[index]
                               f"takes {want_dim}", "use a dataset recorded on this task, or fix data.attrs['env_args']",
                               f"{where}/actions")
                if amin and actions.shape[1] != amin[0].shape[0]:
                    sc.problem(f"actions are {actions.shape[1]}-dim, earlier demos {amin[0].shape[0]}-dim",
                               "merge only datasets of one task", f"{where}/actions")
                elif sc.finite(actions, f"{where}/actions") and n:
                    amin.append(actions.min(axis=0))
                    amax.append(actions.max(axis=0))
                if "num_samples" in demo.attrs and int(demo.attrs["num_samples"]) != n:
                    sc.problem(f"num_samples={int(demo.attrs['num_samples'])} but actions has {n} rows",
                               "fix the attribute or regenerate the demo", f"{where}/num_samples")
                if "states" in demo:
                    states = sc.read(demo, "states", f"{where}/states")
                    if states is not None:
                        if states.ndim != 2 or states.shape[0] != n:
                            sc.problem(f"has shape {states.shape}, expected ({n}, state_dim) like actions",
                                       _REGENERATE, f"{where}/states")
                        elif sc.finite(states, f"{where}/states"):
                            if ref_state_dim is not None and states.shape[1] != ref_state_dim:
                                sc.problem(f"states are {states.shape[1]}-wide, earlier demos {ref_state_dim}-wide",
                                           "merge only datasets of one task and robosuite version", f"{where}/states")
                            ref_state_dim = ref_state_dim or states.shape[1]
                success = None
                for key in ("rewards", "dones"):
                    if key in demo:
                        arr = sc.read(demo, key, f"{where}/{key}")
                        if arr is not None:
                            if arr.shape != (n,):
                                sc.problem(f"has shape {arr.shape}, expected ({n},) like actions", _REGENERATE,
                                           f"{where}/{key}")
                            elif sc.finite(arr, f"{where}/{key}") and key == "rewards" and n:
                                success = bool(arr.max() >= 1.0)
                obs_here = _scan_obs(sc, demo, where, n)
                if ref_obs is None:
                    ref_obs = obs_here
                else:
                    _compare_obs(sc, ref_obs, obs_here, where)
                skill = float(demo.attrs["skill"]) if "skill" in demo.attrs else None
                out.demos.append(DemoRecord(name, n, _opt_attr(demo, "operator_id", "partner_id"),
                                            _opt_attr(demo, "tier"), skill, success))
            except (OSError, RuntimeError, KeyError, ValueError) as exc:  # corrupt objects, odd attributes
                sc.problem(f"cannot be read: the file is corrupt ({exc})", "regenerate or re-download the file", where)
        bar.close()
        if "total" in f["data"].attrs and int(f["data"].attrs["total"]) != total and not sc.problems:
            sc.problem(f"total={int(f['data'].attrs['total'])} but the demos hold {total} samples",
                       "fix data.attrs['total'] or regenerate the dataset", "data/total")
        present = set(names)
        for key in list_filter_keys(f):
            try:
                obj = f["mask"][key]
            except (OSError, RuntimeError, KeyError) as exc:
                sc.problem(f"cannot be read ({exc})", "rebuild it with `demolearn dataset split`", f"mask/{key}")
                continue
            if not isinstance(obj, h5py.Dataset):
                sc.problem("is a group, expected an array of demo names", "rebuild it with `demolearn dataset split`",
                           f"mask/{key}")
                continue
            try:
                masked = [_text(v) for v in np.atleast_1d(obj[()])]
            except (OSError, RuntimeError, ValueError) as exc:
                sc.problem(f"cannot be read ({exc})", "rebuild it with `demolearn dataset split`", f"mask/{key}")
                continue
            missing = [m for m in masked if m not in present]
            if missing:
                sc.problem(f"filter key names missing demo '{missing[0]}'",
                           "rebuild the filter keys with `demolearn dataset split` / `subset`", f"mask/{key}")
            out.masks[key] = sorted((m for m in masked if m in present), key=demo_sort_key)
        out.problems = sc.problems
        out.obs = (ref_obs or {}).get("obs", {})
        out.has_next_obs = bool((ref_obs or {}).get("next_obs"))
        out.raw = not out.obs
        if amin:
            out.action_min, out.action_max = np.min(amin, axis=0), np.max(amax, axis=0)
    return out


def _attr(v: Any) -> Any:
    if isinstance(v, bytes):
        return v.decode(errors="replace")
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return v


def _opt_attr(demo: h5py.Group, *names: str) -> str | None:
    parts = [_text(demo.attrs[n]) for n in names if n in demo.attrs]
    return "+".join(parts) if parts else None


def _scan_obs(sc: _Scanner, demo: h5py.Group, where: str, n: int) -> dict[str, dict[str, tuple[tuple[int, ...], str]]]:
    found: dict[str, dict[str, tuple[tuple[int, ...], str]]] = {}
    for group_name in OBS_GROUPS:
        if group_name not in demo:
            continue
        g = demo[group_name]
        if not isinstance(g, h5py.Group):
            sc.problem("is an array, expected a group of observation keys", _REGENERATE, f"{where}/{group_name}")
            continue
        keys: dict[str, tuple[tuple[int, ...], str]] = {}
        for key in sorted(g.keys()):
            k = f"{where}/{group_name}/{key}"
            ds = sc.read(g, key, k, values=False)
            if ds is None:
                keys[key] = ((-1,), "unreadable")
                continue
            shape = tuple(int(s) for s in ds.shape)
            keys[key] = (shape[1:], str(ds.dtype))
            if not shape or shape[0] != n:
                sc.problem(f"has {shape[0] if shape else 0} steps but actions has {n}", _REGENERATE, k)
            elif is_image_key(key, shape):
                if ds.dtype != np.uint8 or len(shape) != 4 or shape[-1] != 3:
                    sc.problem(f"images must be uint8 HWC (T, H, W, 3), got {ds.dtype} {shape}",
                               "re-extract images with `demolearn dataset extract-obs`", k)
                elif sc.full:
                    sc.read(g, key, k)  # decompresses every chunk: finds corrupt ones
            else:
                arr = sc.read(g, key, k)
                if arr is not None:
                    sc.finite(arr, k)
        found[group_name] = keys
    return found


def _compare_obs(sc: _Scanner, ref: dict[str, dict[str, tuple[tuple[int, ...], str]]],
                 here: dict[str, dict[str, tuple[tuple[int, ...], str]]], where: str) -> None:
    for group_name in OBS_GROUPS:
        a, b = ref.get(group_name), here.get(group_name)
        if a is None and b is None:
            continue
        if a is None or b is None:
            sc.problem("is missing" if b is None else "is present here but not in the first demo",
                       "extract observations for all demos with `demolearn dataset extract-obs`",
                       f"{where}/{group_name}")
            continue
        for key in sorted(set(a) - set(b)):
            sc.problem("observation key missing (the first demo has it)", "re-extract with `demolearn dataset "
                       "extract-obs`", f"{where}/{group_name}/{key}")
        for key in sorted(set(a) & set(b)):
            if a[key][0] != b[key][0] and "unreadable" not in (a[key][1], b[key][1]):
                sc.problem(f"has per-step shape {b[key][0]}, the first demo {a[key][0]}",
                           "re-extract with `demolearn dataset extract-obs`", f"{where}/{group_name}/{key}")


def validate(path: str | Path, *, full: bool = True, show_progress: bool = False) -> list[DemolearnError]:
    """All problems found in one full scan (empty: the file is usable)."""
    return scan(path, full=full, show_progress=show_progress).problems


def _length_stats(lengths: list[int]) -> dict[str, float]:
    a = np.asarray(lengths, dtype=np.float64)
    if not len(a):
        return {"count": 0, "mean": 0.0, "std": 0.0, "min": 0, "max": 0}
    return {"count": len(a), "mean": float(a.mean()), "std": float(a.std()), "min": int(a.min()),
            "max": int(a.max())}


def dataset_info(path: str | Path, *, full: bool = True, show_progress: bool = False) -> dict[str, Any]:
    """The summary `demolearn dataset info` prints; raises the first problem the scan found."""
    sc = scan(path, full=full, show_progress=show_progress)
    if sc.problems:
        raise sc.problems[0]
    lengths = {d.name: d.length for d in sc.demos}
    by_tier: dict[str, list[int]] = defaultdict(list)
    by_op: dict[str, list[int]] = defaultdict(list)
    for d in sc.demos:
        if d.tier is not None:
            by_tier[d.tier].append(d.length)
        if d.operator is not None:
            by_op[d.operator].append(d.length)
    by_skill: dict[str, list[bool]] = defaultdict(list)
    for d in sc.demos:
        if d.skill is not None and d.success is not None:
            by_skill[f"{d.skill:g}"].append(d.success)
    rewarded = [d.success for d in sc.demos if d.success is not None]
    env = sc.env_args or {}
    generation: dict[str, Any] = {}
    # written by `demolearn generate`: the demonstrators' success (MG keeps every rollout, so there
    # success is reported per skill instead)
    if "generation_stats" in sc.attrs and not by_skill:
        try:
            generation = {op: {**v, "success_rate": v["kept"] / v["attempts"] if v["attempts"] else None}
                          for op, v in json.loads(_text(sc.attrs["generation_stats"])).items()}
        except (json.JSONDecodeError, KeyError, TypeError, AttributeError):
            generation = {}
    return {
        "path": str(sc.path),
        "env_name": env.get("env_name"),
        "env_version": env.get("env_version"),
        "object_layout": layout_of(env, path=sc.path).value if env else None,
        "object_layout_from": (LAYOUT_FIELD if LAYOUT_FIELD in env else "env_version") if env else None,
        "action_dim": None if sc.action_min is None else int(sc.action_min.shape[0]),
        "num_demos": len(sc.demos),
        "num_samples": int(sum(lengths.values())),
        "has_obs": not sc.raw,
        "obs": {k: {"shape": list(s), "dtype": dt} for k, (s, dt) in sc.obs.items()},
        "has_next_obs": sc.has_next_obs,
        "actions": {"min": [] if sc.action_min is None else sc.action_min.tolist(),
                    "max": [] if sc.action_max is None else sc.action_max.tolist()},
        "filter_keys": {k: len(v) for k, v in sorted(sc.masks.items())},
        "length": {
            "all": _length_stats(list(lengths.values())),
            "by_filter_key": {k: _length_stats([lengths[n] for n in v]) for k, v in sorted(sc.masks.items())},
            "by_tier": {k: _length_stats(v) for k, v in sorted(by_tier.items())},
            "by_operator": {k: _length_stats(v) for k, v in sorted(by_op.items())},
        },
        "generation": generation,
        "success": {"demos": len(rewarded), "successful": int(sum(rewarded)),
                    "by_skill": {k: {"demos": len(v), "successful": int(sum(v))}
                                 for k, v in sorted(by_skill.items(), key=lambda kv: float(kv[0]))}},
        "attrs": {k: v for k, v in sc.attrs.items()
                  if isinstance(v, (str, int, float, bool)) and k != "generation_stats"},
    }


def format_info(info: dict[str, Any]) -> str:
    """Human-readable form of `dataset_info`."""
    def stats(s: dict[str, float]) -> str:
        if not s["count"]:
            return "(empty)"
        return f"length {s['mean']:.1f} ± {s['std']:.1f} (min {s['min']}, max {s['max']})"

    lines = [f"file:     {info['path']}"]
    if info["env_name"]:
        lines.append(f"env:      {info['env_name']} (robosuite {info['env_version']}), action dim {info['action_dim']}")
        how = "recorded" if info["object_layout_from"] == LAYOUT_FIELD else "from env_version"
        lines.append(f"layout:   object in the {info['object_layout']} layout ({how}; see dataset convert-layout)")
    else:
        lines.append("env:      (no env metadata)")
    lines.append(f"demos:    {info['num_demos']}   samples: {info['num_samples']}   {stats(info['length']['all'])}")
    if info["obs"]:
        lines.append("observations" + ("" if info["has_next_obs"] else " (no next_obs)") + ":")
        width = max(len(k) for k in info["obs"])
        for key, spec in info["obs"].items():
            lines.append(f"  {key:<{width}}  {tuple(spec['shape'])!s:<14} {spec['dtype']}")
    else:
        lines.append("observations: none (raw states and actions: run `demolearn dataset extract-obs`)")
    if info["actions"]["min"]:
        lines.append("actions (min .. max per dim):")
        for i, (lo, hi) in enumerate(zip(info["actions"]["min"], info["actions"]["max"])):
            lines.append(f"  {i:>2}: {lo:+.3f} .. {hi:+.3f}")
    if info["filter_keys"]:
        lines.append("filter keys:")
        width = max(len(k) for k in info["filter_keys"])
        for key, count in info["filter_keys"].items():
            lines.append(f"  {key:<{width}}  {count:>5} demos  {stats(info['length']['by_filter_key'][key])}")
    else:
        lines.append("filter keys: none (make train/valid with `demolearn dataset split`)")
    for title, group in (("tier", "by_tier"), ("operator", "by_operator")):
        if info["length"][group]:
            lines.append(f"by {title}:")
            width = max(len(k) for k in info["length"][group])
            for key, s in info["length"][group].items():
                line = f"  {key:<{width}}  {s['count']:>5} demos  {stats(s)}"
                gen = info.get("generation", {}).get(key) if group == "by_operator" else None
                if gen and gen["attempts"]:
                    line += f"  (demonstrator success {gen['kept']}/{gen['attempts']} = {gen['success_rate']:.2f})"
                lines.append(line)
    succ = info["success"]
    if succ["demos"]:
        lines.append(f"successful demos (reward reaches 1): {succ['successful']}/{succ['demos']} "
                     f"= {succ['successful'] / succ['demos']:.2f}")
        for skill, v in succ["by_skill"].items():
            lines.append(f"  skill {skill:<5} {v['successful']:>4}/{v['demos']} = {v['successful'] / v['demos']:.2f}")
    return "\n".join(lines)
