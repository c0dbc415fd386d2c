"""The one dataset validator: every command that reads a dataset checks it here first.

`scan` reads every demo once (metadata, actions, states, rewards, dones, low-dim observations;
images by shape and dtype, and decompressed with `full`) and collects the problems it finds, each a
`DemolearnError` naming file, key and fix. `dataset validate` lists them, `dataset info`, `merge`
and `train` stop at the first (`require_valid`), and `extract-obs` checks what a replay needs
(`Part.REPLAY`: its observations, rewards and dones are regenerated, so broken ones are no
reason to refuse the file it repairs). `hdf5_io.open_dataset` has already refused files that
reach outside themselves (external links, external storage, virtual datasets).

It reads robomimic's processed layout and the raw layouts `extract-obs` converts (robosuite's
`collect_human_demonstrations.py` output and robomimic's `convert_robosuite.py` output), which
have states and actions but no observations.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from demolearn.data.env_metadata import check_env_name, env_metadata
from demolearn.data.hdf5_io import (
    as_text,  # also read from here by data/info.py
    demo_sort_key,
    is_image_key,  # also read from here by data/lerobot_export.py
    list_filter_keys,
    open_dataset,
)
from demolearn.envs.env_args import action_dim
from demolearn.errors import DemolearnError
from demolearn.progress import progress

STANDARD_DATASETS = ("actions", "states", "rewards", "dones")
OBS_GROUPS = ("obs", "next_obs")
_REGENERATE = (
    "regenerate this demo, or leave it out: `demolearn dataset subset FILE --exclude DEMO --name clean` "
    "and train with --set train.filter_key=clean"
)


class Part(str, Enum):
    """What of each demo a command reads, and so what the validator checks."""

    ALL = "all"
    """Everything: train, `dataset info / validate`, `merge`."""
    REPLAY = "replay"
    """Metadata, actions, states and filter keys: `extract-obs` regenerates obs, rewards and dones."""


def _int_attr(attrs: h5py.AttributeManager, name: str) -> int | None:
    """An integer attribute (None: absent); a non-integer one raises `ValueError` naming it."""
    if name not in attrs:
        return None
    value = attrs[name]
    arr = np.asarray(value)
    if arr.shape not in ((), (1,)) or arr.dtype.kind not in "iu":
        raise ValueError(f"attribute '{name}' is {value!r}, expected an integer")
    return int(arr.reshape(()))


def _storage_problem(ds: h5py.Dataset) -> str | None:
    """Why a dataset's declared size cannot be believed (None: it can).

    A dataset that declares more bytes than it stores holds unwritten (fill-value) regions, as a
    lying or truncated writer leaves them; reading it would allocate the declared size.
    """
    if ds.dtype.kind == "O":
        return None
    declared = int(np.prod(ds.shape, dtype=np.int64)) * ds.dtype.itemsize
    if declared == 0:
        return None
    stored = ds.id.get_storage_size()
    filtered = ds.compression is not None or ds.shuffle or ds.fletcher32 or ds.scaleoffset is not None
    if (
        stored == 0
        or (not filtered and stored < declared)
        or (filtered and declared > 2**30 and declared > 1000 * stored)
    ):
        return f"declares shape {ds.shape} ({declared} bytes) but stores {stored} bytes: it was never written in full"
    return None


_FLOAT32_MAX = float(np.finfo(np.float32).max)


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
        why = _storage_problem(obj)
        if why is not None:
            self.problem(why, "regenerate or re-download the file", key)
            return None
        try:
            return np.asarray(obj[()]) if values else obj
        except (OSError, RuntimeError, ValueError, TypeError) as exc:
            self.problem(f"cannot be read: the file is corrupt ({exc})", "regenerate or re-download the file", key)
            return None

    def finite(self, arr: np.ndarray, key: str) -> bool:
        """Numeric, without NaN or inf, and within float32's range (training computes in float32)."""
        if arr.dtype.kind in "fc" and not np.isfinite(arr).all():
            t = int(np.argwhere(~np.isfinite(arr.reshape(len(arr), -1)).all(axis=1))[0][0]) if arr.ndim else 0
            self.problem(f"contains NaN or inf (first at step {t})", _REGENERATE, key)
            return False
        if arr.dtype.kind == "f" and arr.dtype.itemsize > 4 and arr.size and np.abs(arr).max() > _FLOAT32_MAX:
            big = np.abs(arr.reshape(len(arr), -1)) > _FLOAT32_MAX if arr.ndim else np.array([[True]])
            t = int(np.argwhere(big.any(axis=1))[0][0])
            self.problem(
                f"has values beyond float32's range, |x| > 3.4e38 (first at step {t}): training would see inf",
                _REGENERATE,
                key,
            )
            return False
        if arr.dtype.kind not in "fciub":
            self.problem(f"has non-numeric dtype {arr.dtype}", _REGENERATE, key)
            return False
        return True


def scan(path: str | Path, *, full: bool = True, part: Part = Part.ALL, show_progress: bool = False) -> Scan:
    """Read the whole dataset once; problems are collected, not raised.

    `full=False` checks images by shape and dtype only (without decompressing them); `part`
    says what of each demo is checked (`Part.REPLAY`: no obs, rewards or dones).
    """
    p = Path(path)
    with open_dataset(p) as f:
        sc = _Scanner(f, p, full)
        env_args = _checked_env_args(sc, f, p)
        out = Scan(
            path=p,
            env_args=env_args,
            attrs={k: _attr(v) for k, v in f["data"].attrs.items() if k not in ("env_args", "env_info")},
        )
        want_dim = action_dim(env_args)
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
                actions = _read_actions(sc, demo, where)
                if actions is None:
                    continue
                n = int(actions.shape[0])
                total += n
                _check_actions(sc, demo, actions, where, env_args, want_dim, amin, amax)
                ref_state_dim = _scan_states(sc, demo, where, n, ref_state_dim)
                success = _scan_rewards(sc, demo, where, n) if part is Part.ALL else None
                obs_here = _scan_obs(sc, demo, where, n) if part is Part.ALL else {}
                if ref_obs is None:
                    ref_obs = obs_here
                else:
                    _compare_obs(sc, ref_obs, obs_here, where)
                out.demos.append(_demo_record(demo, name, n, success))
            except (OSError, RuntimeError, KeyError, ValueError) as exc:  # corrupt objects, odd attributes
                sc.problem(f"cannot be read: the file is corrupt ({exc})", "regenerate or re-download the file", where)
        bar.close()
        _check_total(sc, f, total)
        _scan_masks(sc, f, set(names), out)
        _summarize(out, sc, ref_obs or {}, amin, amax)
    return out


def _checked_env_args(sc: _Scanner, f: h5py.File, p: Path) -> dict[str, Any] | None:
    """The file's env metadata with a known env name, or None (a bad one is recorded as a problem)."""
    try:
        env_args = env_metadata(f)
        if env_args is not None:
            check_env_name(env_args, p)
    except DemolearnError as exc:
        sc.problems.append(exc)
        env_args = None
    return env_args


def _read_actions(sc: _Scanner, demo: h5py.Group, where: str) -> np.ndarray | None:
    """A demo's actions if readable and (T, action_dim) (None: a problem was recorded)."""
    actions = sc.read(demo, "actions", f"{where}/actions")
    if actions is None:
        return None
    if actions.ndim != 2:
        sc.problem(f"has shape {actions.shape}, expected (T, action_dim)", _REGENERATE, f"{where}/actions")
        return None
    return actions


def _check_actions(
    sc: _Scanner,
    demo: h5py.Group,
    actions: np.ndarray,
    where: str,
    env_args: dict[str, Any] | None,
    want_dim: int | None,
    amin: list[np.ndarray],
    amax: list[np.ndarray],
) -> None:
    """Steps, width (the env's, earlier demos'), finiteness and `num_samples`; the range into `amin` / `amax`."""
    n = int(actions.shape[0])
    if n == 0:
        sc.problem("has no steps (0 rows)", _REGENERATE, f"{where}/actions")
    if want_dim is not None and actions.shape[1] != want_dim:
        sc.problem(
            f"actions are {actions.shape[1]}-dim but the env '{env_args['env_name']}' "  # type: ignore[index]
            f"takes {want_dim}",
            "use a dataset recorded on this task, or fix data.attrs['env_args']",
            f"{where}/actions",
        )
    if amin and actions.shape[1] != amin[0].shape[0]:
        sc.problem(
            f"actions are {actions.shape[1]}-dim, earlier demos {amin[0].shape[0]}-dim",
            "merge only datasets of one task",
            f"{where}/actions",
        )
    elif sc.finite(actions, f"{where}/actions") and n:
        amin.append(actions.min(axis=0))
        amax.append(actions.max(axis=0))
    declared = _int_attr(demo.attrs, "num_samples")
    if declared is not None and declared != n:
        sc.problem(
            f"num_samples={declared} but actions has {n} rows",
            "fix the attribute or regenerate the demo",
            f"{where}/num_samples",
        )


def _demo_record(demo: h5py.Group, name: str, n: int, success: bool | None) -> DemoRecord:
    """What the scan keeps of one demo: length, operator, tier, skill and success."""
    skill = float(demo.attrs["skill"]) if "skill" in demo.attrs else None
    return DemoRecord(name, n, _opt_attr(demo, "operator_id", "partner_id"), _opt_attr(demo, "tier"), skill, success)


def _summarize(
    out: Scan,
    sc: _Scanner,
    ref_obs: dict[str, dict[str, tuple[tuple[int, ...], str]]],
    amin: list[np.ndarray],
    amax: list[np.ndarray],
) -> None:
    """The scan's problems, the first demo's obs layout and the action range into `out`."""
    out.problems = sc.problems
    out.obs = ref_obs.get("obs", {})
    out.has_next_obs = bool(ref_obs.get("next_obs"))
    out.raw = not out.obs
    if amin:
        out.action_min, out.action_max = np.min(amin, axis=0), np.max(amax, axis=0)


def _check_total(sc: _Scanner, f: h5py.File, total: int) -> None:
    """`data.attrs['total']` against the samples the demos hold."""
    try:
        declared_total = _int_attr(f["data"].attrs, "total")
    except ValueError as exc:
        sc.problem(str(exc), "fix data.attrs['total'] or regenerate the dataset", "data/total")
        declared_total = None
    if declared_total is not None and declared_total != total and not sc.problems:
        sc.problem(
            f"total={declared_total} but the demos hold {total} samples",
            "fix data.attrs['total'] or regenerate the dataset",
            "data/total",
        )


def _scan_masks(sc: _Scanner, f: h5py.File, present: set[str], out: Scan) -> None:
    """Every filter key: readable, an array of names of demos that exist, none twice (into `out.masks`)."""
    for key in list_filter_keys(f):
        try:
            obj = f["mask"][key]
        except (OSError, RuntimeError, KeyError) as exc:
            sc.problem(f"cannot be read ({exc})", "rebuild it with `demolearn dataset split`", f"mask/{key}")
            continue
        if not isinstance(obj, h5py.Dataset):
            sc.problem(
                "is a group, expected an array of demo names",
                "rebuild it with `demolearn dataset split`",
                f"mask/{key}",
            )
            continue
        try:
            masked = [as_text(v) for v in np.atleast_1d(obj[()])]
        except (OSError, RuntimeError, ValueError) as exc:
            sc.problem(f"cannot be read ({exc})", "rebuild it with `demolearn dataset split`", f"mask/{key}")
            continue
        missing = [m for m in masked if m not in present]
        if missing:
            sc.problem(
                f"filter key names missing demo '{missing[0]}'",
                "rebuild the filter keys with `demolearn dataset split` / `subset`",
                f"mask/{key}",
            )
        twice = sorted((m for m, c in Counter(masked).items() if c > 1), key=demo_sort_key)
        if twice:
            sc.problem(
                f"filter key names demo '{twice[0]}' twice",
                "rebuild the filter keys with `demolearn dataset split --force` / `subset`",
                f"mask/{key}",
            )
        out.masks[key] = sorted((m for m in masked if m in present), key=demo_sort_key)


def _scan_states(sc: _Scanner, demo: h5py.Group, where: str, n: int, ref_state_dim: int | None) -> int | None:
    """A demo's states, if present: one row per step, finite, as wide as earlier demos' (the width so far)."""
    if "states" in demo:
        states = sc.read(demo, "states", f"{where}/states")
        if states is not None:
            if states.ndim != 2 or states.shape[0] != n:
                sc.problem(
                    f"has shape {states.shape}, expected ({n}, state_dim) like actions", _REGENERATE, f"{where}/states"
                )
            elif sc.finite(states, f"{where}/states"):
                if ref_state_dim is not None and states.shape[1] != ref_state_dim:
                    sc.problem(
                        f"states are {states.shape[1]}-wide, earlier demos {ref_state_dim}-wide",
                        "merge only datasets of one task and robosuite version",
                        f"{where}/states",
                    )
                ref_state_dim = ref_state_dim or int(states.shape[1])
    return ref_state_dim


def _scan_rewards(sc: _Scanner, demo: h5py.Group, where: str, n: int) -> bool | None:
    """A demo's rewards and dones, if present: one per step, finite, dones 0 / 1; whether it succeeded."""
    success = None
    for key in ("rewards", "dones"):
        if key in demo:
            arr = sc.read(demo, key, f"{where}/{key}")
            if arr is not None:
                if arr.shape != (n,):
                    sc.problem(f"has shape {arr.shape}, expected ({n},) like actions", _REGENERATE, f"{where}/{key}")
                elif not sc.finite(arr, f"{where}/{key}"):
                    pass
                elif key == "rewards" and n:
                    success = bool(arr.max() >= 1.0)
                elif key == "dones" and not np.isin(arr, (0, 1)).all():
                    sc.problem("holds values other than 0 and 1", _REGENERATE, f"{where}/dones")
    return success


def _attr(v: Any) -> Any:
    if isinstance(v, bytes):
        return v.decode(errors="replace")
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return v


def _opt_attr(demo: h5py.Group, *names: str) -> str | None:
    parts = [as_text(demo.attrs[n]) for n in names if n in demo.attrs]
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
                    sc.problem(
                        f"images must be uint8 HWC (T, H, W, 3), got {ds.dtype} {shape}",
                        "re-extract images with `demolearn dataset extract-obs`",
                        k,
                    )
                elif sc.full:
                    sc.read(g, key, k)  # decompresses every chunk: finds corrupt ones
            else:
                arr = sc.read(g, key, k)
                if arr is not None:
                    sc.finite(arr, k)
        found[group_name] = keys
    return found


def _compare_obs(
    sc: _Scanner,
    ref: dict[str, dict[str, tuple[tuple[int, ...], str]]],
    here: dict[str, dict[str, tuple[tuple[int, ...], str]]],
    where: str,
) -> None:
    for group_name in OBS_GROUPS:
        a, b = ref.get(group_name), here.get(group_name)
        if a is None and b is None:
            continue
        if a is None or b is None:
            sc.problem(
                "is missing" if b is None else "is present here but not in the first demo",
                "extract observations for all demos with `demolearn dataset extract-obs`",
                f"{where}/{group_name}",
            )
            continue
        for key in sorted(set(a) - set(b)):
            sc.problem(
                "observation key missing (the first demo has it)",
                "re-extract with `demolearn dataset extract-obs`",
                f"{where}/{group_name}/{key}",
            )
        for key in sorted(set(b) - set(a)):
            sc.problem(
                "observation key the first demo does not have",
                "re-extract with `demolearn dataset extract-obs`, or delete the key",
                f"{where}/{group_name}/{key}",
            )
        for key in sorted(set(a) & set(b)):
            if a[key][0] != b[key][0] and "unreadable" not in (a[key][1], b[key][1]):
                sc.problem(
                    f"has per-step shape {b[key][0]}, the first demo {a[key][0]}",
                    "re-extract with `demolearn dataset extract-obs`",
                    f"{where}/{group_name}/{key}",
                )


def validate(path: str | Path, *, full: bool = True, show_progress: bool = False) -> list[DemolearnError]:
    """All problems found in one full scan (empty: the file is usable)."""
    return scan(path, full=full, show_progress=show_progress).problems


def require_valid(path: str | Path, *, full: bool = True, part: Part = Part.ALL, show_progress: bool = False) -> Scan:
    """The scan of a usable dataset; raises the first problem it found."""
    sc = scan(path, full=full, part=part, show_progress=show_progress)
    if sc.problems:
        raise sc.problems[0]
    return sc
