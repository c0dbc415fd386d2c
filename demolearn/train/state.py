"""What a run carries from one epoch to the next, besides the networks: `History` and `TrainerState`.

`TrainerState` is everything `train --resume` needs to continue bit for bit (the sampler's
position and generator, torch's CPU and CUDA generators, the history of losses and rollouts).
It travels in `checkpoints/last.pt` as tensors and JSON strings, so checkpoints stay loadable
with `weights_only=True`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

import torch


def _by_epoch(data: dict[str, Any] | None) -> dict[int, Any]:
    return {int(k): v for k, v in (data or {}).items()}


def _keyed(data: dict[int, Any]) -> dict[str, Any]:
    return {str(k): v for k, v in sorted(data.items())}


@dataclass
class History:
    """Per-epoch results of a run (epochs count from 1)."""

    train_loss: dict[int, float] = field(default_factory=dict)
    valid_loss: dict[int, float] = field(default_factory=dict)
    success: dict[int, float] = field(default_factory=dict)
    """Rollout success rate of the evaluated epochs."""
    eval: dict[int, dict[str, Any]] = field(default_factory=dict)
    """Each evaluation's details (`EvalResult.to_json()`)."""
    train_s: dict[int, float] = field(default_factory=dict)
    """Seconds of gradient steps per epoch."""

    @property
    def best_epoch(self) -> int | None:
        """The epoch of the highest success rate (the earliest on ties), None before any rollout."""
        return max(self.success, key=lambda e: (self.success[e], -e)) if self.success else None

    def to_json(self) -> dict[str, Any]:
        return {
            "train_loss": _keyed(self.train_loss),
            "valid_loss": _keyed(self.valid_loss),
            "success": _keyed(self.success),
            "eval": _keyed(self.eval),
            "train_s": _keyed(self.train_s),
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> History:
        return cls(
            **{name: _by_epoch(data.get(name)) for name in ("train_loss", "valid_loss", "success", "eval", "train_s")}
        )


@dataclass
class TrainerState:
    """The loop's state after epoch `epoch`."""

    epoch: int
    history: History
    sampler: dict[str, Any]
    """`SequenceSampler.state_dict()`: generator state, permutation, position."""
    torch_rng: torch.Tensor
    cuda_rng: list[torch.Tensor] | None = None
    """Per-device CUDA generator states when CUDA is in use (None on CPU)."""

    @classmethod
    def capture(cls, epoch: int, history: History, sampler_state: dict[str, Any]) -> TrainerState:
        cuda = torch.cuda.get_rng_state_all() if torch.cuda.is_available() and torch.cuda.is_initialized() else None
        return cls(epoch, history, sampler_state, torch.get_rng_state(), cuda)

    def restore_rng(self) -> None:
        torch.set_rng_state(self.torch_rng)
        if self.cuda_rng is not None and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(self.cuda_rng)

    def to_checkpoint(self) -> dict[str, Any]:
        """Tensors and strings only (what `torch.load(weights_only=True)` reads back)."""
        out: dict[str, Any] = {
            "epoch": self.epoch,
            "history": json.dumps(self.history.to_json()),
            "sampler_rng": json.dumps(self.sampler["rng"]),
            "sampler_perm": self.sampler["perm"],
            "sampler_pos": int(self.sampler["pos"]),
            "torch_rng": self.torch_rng,
        }
        if self.cuda_rng is not None:
            out["cuda_rng"] = list(self.cuda_rng)
        return out

    @classmethod
    def from_checkpoint(cls, data: dict[str, Any], epoch: int) -> TrainerState:
        sampler = {
            "rng": json.loads(data["sampler_rng"]),
            "perm": data["sampler_perm"],
            "pos": int(data["sampler_pos"]),
        }
        return cls(
            int(data.get("epoch", epoch)),
            History.from_json(json.loads(data["history"])),
            sampler,
            data["torch_rng"],
            data.get("cuda_rng"),
        )


def finite_or_none(value: Any) -> Any:
    """JSON has no NaN / Inf: non-finite floats become null, recursively."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite_or_none(v) for v in value]
    return value


def strict_json(value: Any, **kwargs: Any) -> str:
    """`json.dumps` that writes valid JSON only (non-finite numbers as null)."""
    return json.dumps(finite_or_none(value), allow_nan=False, **kwargs)
