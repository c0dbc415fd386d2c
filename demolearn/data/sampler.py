"""Batches of fixed-length sequences gathered by vectorized indexing.

Every timestep of every demo starts one sequence (robomimic's `pad_seq_length=True`); steps past
an episode's end repeat its last step and are marked in `mask`. A sampler with `history=H` also
prepends the H steps before each start, repeating the episode's first step where it begins
(robomimic's frame stacking with `pad_frame_stack=True`); those repeats are marked in `mask` too.
One batch is one index tensor of shape (B, H + T) applied to each contiguous array, with no
per-sample Python work.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from demolearn.data.arrays import DemoArrays


@dataclass(frozen=True)
class Batch:
    """A batch of sequences: tensors are (B, T, ...); images stay uint8.

    `mask` is 1 on real steps and 0 on the repeats that pad a sequence past its episode's end
    (or before its start, for a sampler with history).
    """

    obs: dict[str, torch.Tensor]
    actions: torch.Tensor
    rewards: torch.Tensor
    dones: torch.Tensor
    mask: torch.Tensor
    next_obs: dict[str, torch.Tensor]
    goal_obs: dict[str, torch.Tensor]
    """Observation `goal_offset` steps after each sequence start (clipped to the episode end)."""

    def __post_init__(self) -> None:
        b, t = self.actions.shape[:2]
        for name, group in (("obs", self.obs), ("next_obs", self.next_obs)):
            for key, value in group.items():
                if value.shape[:2] != (b, t):
                    raise ValueError(
                        f"Batch.{name}[{key}] has leading shape {tuple(value.shape[:2])}, expected {(b, t)}"
                    )
        if self.mask.shape != (b, t) or self.rewards.shape != (b, t) or self.dones.shape != (b, t):
            raise ValueError("Batch: mask, rewards and dones must be (B, T)")

    @property
    def batch_size(self) -> int:
        return int(self.actions.shape[0])

    def to(self, device: torch.device | str) -> Batch:
        def mv(d: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
            return {k: v.to(device, non_blocking=True) for k, v in d.items()}

        return Batch(
            mv(self.obs),
            self.actions.to(device),
            self.rewards.to(device),
            self.dones.to(device),
            self.mask.to(device),
            mv(self.next_obs),
            mv(self.goal_obs),
        )


class SequenceSampler:
    """Shuffled epochs over all sequence starts; the sampler state is part of a checkpoint."""

    def __init__(
        self,
        arrays: DemoArrays,
        *,
        seq_length: int,
        batch_size: int,
        seed: int,
        goal_offset: int | None = None,
        history: int = 0,
    ) -> None:
        if seq_length < 1 or batch_size < 1 or history < 0:
            raise ValueError("SequenceSampler: seq_length and batch_size must be >= 1, history >= 0")
        self.seq_length = seq_length
        self.history = history
        self.batch_size = batch_size
        self.goal_offset = goal_offset
        ends = arrays.starts + arrays.lengths
        self.seq_starts = np.arange(arrays.num_samples, dtype=np.int64)
        self.seq_first = np.repeat(arrays.starts, arrays.lengths)
        self.seq_last = np.repeat(ends - 1, arrays.lengths)
        self.obs = {k: torch.from_numpy(v) for k, v in arrays.obs.items()}
        self.next_obs = {k: torch.from_numpy(v) for k, v in arrays.next_obs.items()}
        self.actions = torch.from_numpy(arrays.actions)
        self.rewards = torch.from_numpy(arrays.rewards)
        self.dones = torch.from_numpy(arrays.dones)
        self.rng = np.random.default_rng(seed)
        self._perm = self.rng.permutation(len(self.seq_starts))
        self._pos = 0
        self._offsets = np.arange(-history, seq_length, dtype=np.int64)

    def __len__(self) -> int:
        return len(self.seq_starts)

    def _next_indices(self) -> np.ndarray:
        if self._pos + self.batch_size > len(self._perm):
            self._perm = self.rng.permutation(len(self.seq_starts))
            self._pos = 0
        idx = self._perm[self._pos : self._pos + self.batch_size]
        self._pos += self.batch_size
        return idx

    def gather(self, seq_ids: np.ndarray) -> Batch:
        """The batch of sequences that start at the given flat indices (after `history` steps before them)."""
        starts = self.seq_starts[seq_ids]
        first, last = self.seq_first[seq_ids], self.seq_last[seq_ids]
        raw = starts[:, None] + self._offsets[None, :]
        idx = torch.from_numpy(np.clip(raw, first[:, None], last[:, None]))
        mask = torch.from_numpy((raw >= first[:, None]) & (raw <= last[:, None])).float()
        goal: dict[str, torch.Tensor] = {}
        if self.goal_offset is not None:
            gidx = torch.from_numpy(np.minimum(starts + self.goal_offset, last))
            goal = {k: v[gidx] for k, v in self.obs.items()}
        return Batch(
            obs={k: v[idx] for k, v in self.obs.items()},
            actions=self.actions[idx],
            rewards=self.rewards[idx],
            dones=self.dones[idx],
            mask=mask,
            next_obs={k: v[idx] for k, v in self.next_obs.items()},
            goal_obs=goal,
        )

    def sample(self) -> Batch:
        return self.gather(self._next_indices())

    def state_dict(self) -> dict[str, Any]:
        return {"rng": self.rng.bit_generator.state, "perm": torch.from_numpy(self._perm.copy()), "pos": self._pos}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.rng.bit_generator.state = state["rng"]
        self._perm = state["perm"].numpy().copy()
        self._pos = int(state["pos"])
