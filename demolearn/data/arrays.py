"""Load a dataset into contiguous in-memory arrays, validating everything on the way in.

Each observation key becomes one array over all selected demos (episode boundaries kept in
`starts` / `lengths`), so batches are gathered with a single vectorized index per key.
Images stay uint8 HWC; they are converted to float inside the model, batch by batch.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from demolearn.data.hdf5_io import (
    compute_dones,
    is_image_key,
    list_demos,
    open_dataset,
    read_env_args,
)
from demolearn.data.validate import require_valid
from demolearn.errors import DemolearnError


class Modality(str, Enum):
    """Observation modality of one key."""

    LOW_DIM = "low_dim"
    RGB = "rgb"


@dataclass(frozen=True)
class ObsKeySpec:
    """Shape, dtype and modality of one observation key (per step)."""

    key: str
    shape: tuple[int, ...]
    modality: Modality

    def to_json(self) -> dict[str, Any]:
        return {"key": self.key, "shape": list(self.shape), "modality": self.modality.value}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> ObsKeySpec:
        return cls(d["key"], tuple(d["shape"]), Modality(d["modality"]))


def modality_of(key: str, shape: tuple[int, ...]) -> Modality:
    """The modality of a key whose steps have `shape` (`hdf5_io.is_image_key`)."""
    return Modality.RGB if is_image_key(key, (0, *shape)) else Modality.LOW_DIM


@dataclass
class DemoArrays:
    """All selected demos of a dataset, concatenated along time."""

    path: Path
    demo_names: list[str]
    starts: np.ndarray
    lengths: np.ndarray
    obs: dict[str, np.ndarray]
    actions: np.ndarray
    rewards: np.ndarray
    dones: np.ndarray
    env_args: dict[str, Any] | None
    next_obs: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def num_samples(self) -> int:
        return int(self.actions.shape[0])

    @property
    def action_dim(self) -> int:
        return int(self.actions.shape[1])

    def obs_specs(self) -> list[ObsKeySpec]:
        return [ObsKeySpec(k, tuple(v.shape[1:]), modality_of(k, tuple(v.shape[1:]))) for k, v in self.obs.items()]

    @property
    def nbytes(self) -> int:
        arrays = [*self.obs.values(), *self.next_obs.values(), self.actions, self.rewards, self.dones]
        return int(sum(a.nbytes for a in arrays))


def load_demo_arrays(
    path: str | Path,
    obs_keys: tuple[str, ...] | list[str],
    *,
    filter_key: str | None = None,
    next_obs: bool = False,
    done_mode: int | None = None,
    action_dim: int | None = None,
    checked: bool = False,
) -> DemoArrays:
    """Read the selected demos; every inconsistency becomes one `DemolearnError` line.

    The file is first checked by the validator `dataset validate` runs (`data.validate`; images by
    shape and dtype, they are decompressed here), unless `checked` says the caller has just done
    so. What is checked here is what the selection adds: the filter key, the observation keys
    and `action_dim`. `done_mode` recomputes dones from rewards (robomimic's modes 0/1/2)
    instead of reading them.
    """
    p = Path(path)
    if not checked:
        require_valid(p, full=False)
    with open_dataset(p, chunk_cache=False) as f:  # every chunk is read once
        env_args = read_env_args(f)
        names = list_demos(f, filter_key)
        obs_parts: dict[str, list[h5py.Dataset]] = {k: [] for k in obs_keys}
        next_parts: dict[str, list[h5py.Dataset]] = {k: [] for k in obs_keys} if next_obs else {}
        acts, rews, dns, lengths = [], [], [], []
        for name in names:
            demo = f["data"][name]
            where = f"data/{name}"
            actions, rewards, dones = _read_steps(demo, where, p, done_mode=done_mode, action_dim=action_dim)
            _collect_obs_parts(demo, where, p, obs_keys, obs_parts, next_parts)
            acts.append(actions.astype(np.float32))
            rews.append(rewards)
            dns.append(np.asarray(dones, dtype=np.float32))
            lengths.append(actions.shape[0])
        lengths_arr = np.asarray(lengths, dtype=np.int64)
        starts = np.concatenate([[0], np.cumsum(lengths_arr)[:-1]]).astype(np.int64)
        obs = _fill(obs_parts, starts, lengths_arr, p)
        nxt = _fill(next_parts, starts, lengths_arr, p)
    return DemoArrays(
        path=p,
        demo_names=names,
        starts=starts,
        lengths=lengths_arr,
        obs=obs,
        actions=np.concatenate(acts),
        rewards=np.concatenate(rews),
        dones=np.concatenate(dns),
        env_args=env_args,
        next_obs=nxt,
    )


def _read_steps(
    demo: h5py.Group, where: str, p: Path, *, done_mode: int | None, action_dim: int | None
) -> tuple[np.ndarray, np.ndarray, Any]:
    """One demo's actions (dimension checked), rewards (zeros if absent) and dones (read or recomputed)."""
    actions = np.asarray(demo["actions"][()])
    n = actions.shape[0]
    if action_dim is not None and actions.shape[1] != action_dim:
        raise DemolearnError(
            f"actions are {actions.shape[1]}-dim but the env takes {action_dim}",
            "use a dataset recorded on this task",
            path=p,
            key=f"{where}/actions",
        )
    rewards = demo["rewards"][()].astype(np.float32) if "rewards" in demo else np.zeros(n, np.float32)
    if done_mode is not None or "dones" not in demo:
        dones = compute_dones(rewards > 0, 2 if done_mode is None else done_mode)
    else:
        dones = demo["dones"][()]
    return actions, rewards, dones


def _collect_obs_parts(
    demo: h5py.Group,
    where: str,
    p: Path,
    obs_keys: tuple[str, ...] | list[str],
    obs_parts: dict[str, list[h5py.Dataset]],
    next_parts: dict[str, list[h5py.Dataset]],
) -> None:
    """Append one demo's obs (and next_obs) datasets per key; a missing group or key raises."""
    for group_name, parts in (("obs", obs_parts), ("next_obs", next_parts)):
        if not parts:
            continue
        if group_name not in demo:
            raise DemolearnError(
                "is missing",
                "extract observations with `demolearn dataset extract-obs`",
                path=p,
                key=f"{where}/{group_name}",
            )
        g = demo[group_name]
        for key in obs_keys:
            if key not in g:
                raise DemolearnError(
                    f"observation key missing (has {sorted(g.keys())})",
                    "choose keys the dataset has, or re-extract with `demolearn dataset extract-obs`",
                    path=p,
                    key=f"{where}/{group_name}/{key}",
                )
            parts[key].append(g[key])


def _fill(
    parts: dict[str, list[h5py.Dataset]], starts: np.ndarray, lengths: np.ndarray, path: Path
) -> dict[str, np.ndarray]:
    """Read each key's per-demo datasets straight into one preallocated array (one copy in RAM).

    Shapes, dtypes and finiteness were checked by the validator; what is left to fail here is a
    compressed chunk that does not decompress (the validator's `full=False` does not read images).
    """
    total = int(lengths.sum())
    out: dict[str, np.ndarray] = {}
    for key, datasets in parts.items():
        first = datasets[0]
        image = is_image_key(key, first.shape)  # the validator made these uint8 (T, H, W, 3)
        step_shape = tuple(first.shape[1:]) if image else (int(np.prod(first.shape[1:], dtype=np.int64)),)
        buf = np.empty((total, *step_shape), dtype=np.uint8 if image else np.float32)
        for ds, start, n in zip(datasets, starts, lengths):
            try:
                if image:
                    ds.read_direct(buf, dest_sel=np.s_[start : start + n])
                else:
                    buf[start : start + n] = np.asarray(ds[()], dtype=np.float32).reshape(n, -1)
            except OSError as exc:
                raise DemolearnError(
                    f"cannot be read ({exc})",
                    "the file is corrupt: regenerate or re-download it",
                    path=path,
                    key=ds.name.lstrip("/"),
                ) from exc
        out[key] = buf
    return out


def low_dim_stats(arrays: DemoArrays) -> dict[str, tuple[list[float], list[float]]]:
    """Per-key mean and std (floored at 1e-3) of the low-dim observations, for normalization."""
    stats = {}
    for key, value in arrays.obs.items():
        if value.dtype == np.uint8:
            continue
        mean = value.mean(axis=0)
        std = np.maximum(value.std(axis=0), 1e-3)
        stats[key] = (mean.astype(float).tolist(), std.astype(float).tolist())
    return stats
