"""Critics for the value-based algorithms (BCQ, CQL, IRIS, IQL, TD3-BC): Q(s, a) ensembles with target
copies, a state-value network V(s), and the (s, a, r, done, s') view of a batch they learn from.

A `QNetwork` encodes the observation once and scores any number of candidate actions per state:
`q(obs, actions)` takes actions (B, A) or (B, N, A) and returns values (B,) or (B, N), which is
what target maximization over N sampled actions needs, without tiling (or re-encoding) the
observations N times. A `CriticEnsemble` holds the online critics and their target copies in one
module, so both travel in a checkpoint; targets never receive gradients and follow the online
critics by Polyak averaging, theta' <- tau * theta + (1 - tau) * theta'. `mix_min_max` is the
soft clipped double-Q target over an ensemble, lambda * min_j Q_j + (1 - lambda) * max_j Q_j (BCQ's
lambda = 0.75; TD3's clipped double Q is lambda = 1).
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Mapping
from typing import NamedTuple, cast

import torch
import torch.nn.functional as F
from torch import nn

from demolearn.data.sampler import Batch
from demolearn.models.mlp import mlp


class Transition(NamedTuple):
    """A batch of (s, a, r, done, s'): observation dicts (B, ...), actions (B, A), rewards and dones (B,)."""

    obs: dict[str, torch.Tensor]
    actions: torch.Tensor
    rewards: torch.Tensor
    dones: torch.Tensor
    next_obs: dict[str, torch.Tensor]

    @classmethod
    def first_step(cls, batch: Batch) -> Transition:
        """The first step of each sequence of a batch (the length-1 sequences one-step TD learns from)."""
        return cls(
            {k: v[:, 0] for k, v in batch.obs.items()},
            batch.actions[:, 0],
            batch.rewards[:, 0],
            batch.dones[:, 0],
            {k: v[:, 0] for k, v in batch.next_obs.items()},
        )


class QNetwork(nn.Module):
    """Q(s, a): observation encoder, concatenated with the action, through an MLP to one scalar."""

    def __init__(
        self, encoder: nn.Module, enc_dim: int, action_dim: int, layers: tuple[int, ...], bf16: bool = False
    ) -> None:
        super().__init__()
        self.bf16 = bf16
        self.encoder = encoder
        self.action_dim = action_dim
        self.trunk = mlp(enc_dim + action_dim, layers, 1)

    def encode(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Observation features (B, F), reusable for several `score` calls."""
        return self.encoder(obs)

    def score(self, features: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Values of actions (B, A) -> (B,) or (B, N, A) -> (B, N) for features (B, F).

        With N actions per state, the first layer W [f; a] + b is split into W_f f + b, computed
        once per state, plus W_a a per action: the same value without tiling the features N
        times (CQL scores 30 proposals per state at batch 1024). The hidden layers run under bf16
        autocast when `bf16`; the output layer always runs in fp32 (`_fp32_out`), as the policy heads
        do: a bf16 Q has 8 bits of mantissa, too coarse for TD targets and the CQL gap.
        """
        actions = actions.to(features.dtype)
        split = actions.dim() == features.dim() + 1
        hidden = len(self.trunk) > 1
        with torch.autocast(device_type=features.device.type, dtype=torch.bfloat16, enabled=self.bf16 and hidden):
            if split:
                first = cast(nn.Linear, self.trunk[0])
                f_dim = features.shape[-1]
                per_state = F.linear(features, first.weight[:, :f_dim], first.bias).unsqueeze(-2)
                x = per_state + F.linear(actions, first.weight[:, f_dim:])
                if not hidden:  # the split layer was the output layer, computed in fp32
                    return x.float().squeeze(-1)
                x = self.trunk[1:-1](x)
            else:
                x = self.trunk[:-1](torch.cat([features, actions], dim=-1))
        return _fp32_out(self.trunk, x)

    def forward(self, obs: Mapping[str, torch.Tensor], actions: torch.Tensor) -> torch.Tensor:
        return self.score(self.encode(obs), actions)


class ValueNetwork(nn.Module):
    """V(s): observation encoder through an MLP to one scalar, (B,)."""

    def __init__(self, encoder: nn.Module, enc_dim: int, layers: tuple[int, ...], bf16: bool = False) -> None:
        super().__init__()
        self.bf16 = bf16
        self.encoder = encoder
        self.trunk = mlp(enc_dim, layers, 1)

    def forward(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        x = self.encoder(obs)
        with torch.autocast(device_type=x.device.type, dtype=torch.bfloat16, enabled=self.bf16):
            h = self.trunk[:-1](x)
        return _fp32_out(self.trunk, h)


def _fp32_out(trunk: nn.Sequential, h: torch.Tensor) -> torch.Tensor:
    """The trunk's last Linear on hidden features `h`, in fp32 outside any autocast: a scalar head (B, ...)."""
    with torch.autocast(device_type=h.device.type, enabled=False):
        return cast(nn.Linear, trunk[-1])(h.float()).squeeze(-1)


@torch.no_grad()
def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """Polyak averaging of parameters (and copy of buffers, e.g. normalization statistics)."""
    for t, s in zip(target.parameters(), source.parameters(), strict=True):
        t.lerp_(s, tau)
    for tb, sb in zip(target.buffers(), source.buffers(), strict=True):
        tb.copy_(sb)


class CriticEnsemble(nn.Module):
    """`n` independent Q-networks and their target networks (initialized as exact copies)."""

    def __init__(self, make_critic: Callable[[], QNetwork], n: int = 2) -> None:
        super().__init__()
        if n < 1:
            raise ValueError(f"critic ensemble size {n}: need at least one critic")
        self.critics = nn.ModuleList([make_critic() for _ in range(n)])
        self.targets = nn.ModuleList([copy.deepcopy(c) for c in self.critics])
        self.targets.requires_grad_(False)

    @classmethod
    def of_q_networks(
        cls,
        make_encoder: Callable[[], nn.Module],
        action_dim: int,
        layers: tuple[int, ...],
        n: int = 2,
        bf16: bool = False,
    ) -> CriticEnsemble:
        """`n` QNetworks, each on its own encoder from `make_encoder` (an object with `out_dim`)."""

        def make_critic() -> QNetwork:
            enc = make_encoder()
            return QNetwork(enc, cast(int, enc.out_dim), action_dim, layers, bf16=bf16)

        return cls(make_critic, n)

    def __len__(self) -> int:
        return len(self.critics)

    def online_parameters(self) -> list[nn.Parameter]:
        """Parameters the critic optimizer updates (targets excluded)."""
        return list(self.critics.parameters())

    def forward(self, obs: Mapping[str, torch.Tensor], actions: torch.Tensor) -> torch.Tensor:
        """Online values, stacked over critics: (n, B) or (n, B, N)."""
        return torch.stack([c(obs, actions) for c in self.critics])

    def target(self, obs: Mapping[str, torch.Tensor], actions: torch.Tensor) -> torch.Tensor:
        """Target-network values, stacked over critics: (n, B) or (n, B, N)."""
        return torch.stack([c(obs, actions) for c in self.targets])

    def soft_update(self, tau: float) -> None:
        for target, critic in zip(self.targets, self.critics, strict=True):
            soft_update(target, critic, tau)

    def train(self, mode: bool = True) -> CriticEnsemble:
        """Target networks stay in eval mode (deterministic image crops in the backup)."""
        super().train(mode)
        self.targets.eval()
        return self


def td_target(rewards: torch.Tensor, dones: torch.Tensor, next_values: torch.Tensor, discount: float) -> torch.Tensor:
    """One-step backup r + gamma * (1 - done) * V(s'), all (B,)."""
    return rewards + discount * (1.0 - dones) * next_values


def mix_min_max(values: torch.Tensor, weight: float) -> torch.Tensor:
    """weight * min + (1 - weight) * max over the ensemble (first) dimension of stacked values."""
    if weight == 1.0:
        return values.min(0).values
    return weight * values.min(0).values + (1.0 - weight) * values.max(0).values
