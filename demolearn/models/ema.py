"""An exponential moving average of a network's weights, with the power-law warm-up of Chi et al.

After the n-th optimizer step (n from 1) the averaged weights move towards the online weights:

    theta_ema <- d_n * theta_ema + (1 - d_n) * theta,    d_n = min(max_decay, 1 - (1 + s)^(-power)),
    s = max(0, n - 2)

so the first two updates copy the weights (d = 0) and the decay then rises towards `max_decay`
(power 0.75: d = 0.99 after ~460 steps, 0.999 after ~10k). Buffers (normalization statistics,
BatchNorm running stats) are copied, not averaged. The step count is a buffer, so a checkpoint
carries it and a resumed run continues the same schedule.
"""

from __future__ import annotations

import copy

import torch
from torch import nn


class EMA(nn.Module):
    """Holds `averaged`, a frozen copy of a network that `update(online)` moves towards it."""

    def __init__(self, model: nn.Module, power: float = 0.75, max_decay: float = 0.9999) -> None:
        super().__init__()
        if power <= 0 or not 0.0 <= max_decay < 1.0:
            raise ValueError(f"EMA power={power}, max_decay={max_decay}: use power > 0 and max_decay in [0, 1)")
        self.power, self.max_decay = power, max_decay
        self.averaged = copy.deepcopy(model).requires_grad_(False)
        self.steps: torch.Tensor
        self.register_buffer("steps", torch.zeros((), dtype=torch.long))

    def decay(self, n: int) -> float:
        """The decay of the n-th update."""
        return min(self.max_decay, 1.0 - (1.0 + max(0, n - 2)) ** -self.power)

    @torch.no_grad()
    def update(self, online: nn.Module) -> float:
        """One update after an optimizer step of `online`; returns the decay used."""
        self.steps += 1
        d = self.decay(int(self.steps))
        for avg, cur in zip(self.averaged.parameters(), online.parameters(), strict=True):
            avg.lerp_(cur.detach(), 1.0 - d)
        for avg_b, cur_b in zip(self.averaged.buffers(), online.buffers(), strict=True):
            avg_b.copy_(cur_b)
        return d
