"""Self-describing checkpoints: tensors + JSON metadata, loaded with `weights_only=True`.

One `.pt` file rebuilds the policy and its env: it holds the algorithm's weights (and optionally
optimizer and trainer state for resuming) and a JSON string with the run config, observation
spec, normalization stats, action dimension and robomimic `env_args`. Nothing is pickled.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from demolearn.algos.base import Algo
from demolearn.errors import DemolearnError
from demolearn.fileio import atomic_save
from demolearn.train.run_folder import read_run

FORMAT = "demolearn.checkpoint"
VERSION = 1


@dataclass
class Checkpoint:
    """A loaded checkpoint."""

    path: Path
    metadata: dict[str, Any]
    algo_state: dict[str, Any]
    trainer_state: dict[str, Any] | None

    @property
    def env_args(self) -> dict[str, Any] | None:
        return self.metadata.get("env_args")

    @property
    def epoch(self) -> int:
        return int(self.metadata["epoch"])


def save_checkpoint(
    path: Path,
    algo: Algo,
    *,
    config: dict[str, Any],
    env_args: dict[str, Any] | None,
    epoch: int,
    with_optimizers: bool = True,
    trainer_state: dict[str, Any] | None = None,
    extra: dict[str, Any] | None = None,
    dataset_sha256: str | None = None,
) -> Path:
    """Write a checkpoint atomically; `dataset_sha256` names the bytes it was trained on."""
    state = algo.state_dict()
    if not with_optimizers:  # an algorithm's other state (e.g. a noise schedule) stays
        state = {k: v for k, v in state.items() if k != "optimizers"}
    metadata = {
        "algo": algo.name,
        "config": config,
        "obs_specs": [s.to_json() for s in algo.obs_specs],
        "obs_stats": algo.obs_stats,
        "action_dim": algo.action_dim,
        "env_args": env_args,
        "epoch": epoch,
        "dataset_sha256": dataset_sha256,
        **(extra or {}),
    }
    payload: dict[str, Any] = {
        "format": FORMAT,
        "version": VERSION,
        "metadata": json.dumps(metadata),
        "algo_state": state,
    }
    if trainer_state is not None:
        payload["trainer_state"] = trainer_state
    return atomic_save(path, lambda tmp: _torch_save(payload, tmp))


def _torch_save(payload: dict[str, Any], tmp: Path) -> None:
    """`torch.save`, whose failed writes are RuntimeErrors ("unexpected pos ..."); a full disk is an OSError."""
    try:
        torch.save(payload, tmp)
    except RuntimeError as exc:
        if shutil.disk_usage(tmp.parent).free < 2**20:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp.parent)) from exc
        raise


def load_checkpoint(path: str | Path) -> Checkpoint:
    """The checkpoint at `path`, or a run folder's selected one (`best.pt`, else `last.pt`)."""
    p = Path(path)
    if p.is_dir():
        run = read_run(p)
        p = run.best_or_last() or run.checkpoint_path("last")
    if not p.is_file():
        raise DemolearnError("checkpoint not found", "pass a .pt file or a run folder with checkpoints/", path=p)
    try:
        payload = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise DemolearnError(
            f"cannot be read as a checkpoint ({type(exc).__name__}: {exc})",
            "pass a checkpoint written by demolearn",
            path=p,
        ) from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise DemolearnError("is not a demolearn checkpoint", "pass a checkpoint written by demolearn", path=p)
    version = payload.get("version")
    if not isinstance(version, int) or isinstance(version, bool):
        raise DemolearnError(
            f"checkpoint version is {version!r}, not an integer",
            "pass a checkpoint written by demolearn",
            path=p,
            key="version",
        )
    if version > VERSION:
        raise DemolearnError(
            f"checkpoint version {version} is newer than this demolearn ({VERSION})",
            "upgrade demolearn",
            path=p,
            key="version",
        )
    metadata = _metadata(payload.get("metadata"), p)
    algo_state, trainer_state = payload.get("algo_state"), payload.get("trainer_state")
    if not isinstance(algo_state, dict) or not isinstance(algo_state.get("nets"), dict):
        raise DemolearnError(
            "has no algo_state with the networks' weights",
            "pass a checkpoint written by demolearn",
            path=p,
            key="algo_state",
        )
    if trainer_state is not None and not isinstance(trainer_state, dict):
        raise DemolearnError(
            "trainer_state is not a mapping", "resume from a last.pt written by train", path=p, key="trainer_state"
        )
    return Checkpoint(p, metadata, algo_state, trainer_state)


_METADATA = {"algo": str, "config": dict, "obs_specs": list, "obs_stats": dict, "action_dim": int, "epoch": int}
"""The metadata keys a checkpoint must hold to rebuild its policy, and their JSON types."""


def _metadata(raw: Any, path: Path) -> dict[str, Any]:
    """A checkpoint's JSON metadata, checked for the keys that rebuild its policy."""
    fix = "pass a checkpoint written by demolearn"
    if not isinstance(raw, str):
        raise DemolearnError("has no metadata string", fix, path=path, key="metadata")
    try:
        meta = json.loads(raw)
    except json.JSONDecodeError as exc:
        raise DemolearnError(f"metadata is not valid JSON ({exc})", fix, path=path, key="metadata") from None
    if not isinstance(meta, dict):
        raise DemolearnError("metadata is not a JSON object", fix, path=path, key="metadata")
    for key, kind in _METADATA.items():
        if not isinstance(meta.get(key), kind) or isinstance(meta.get(key), bool):
            raise DemolearnError(
                f"metadata '{key}' is {meta.get(key)!r:.80}, expected {kind.__name__}",
                fix,
                path=path,
                key=f"metadata/{key}",
            )
    if meta.get("env_args") is not None and not isinstance(meta["env_args"], dict):
        raise DemolearnError("metadata 'env_args' is not a JSON object", fix, path=path, key="metadata/env_args")
    return meta
