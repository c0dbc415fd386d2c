"""BC with a recurrent policy (paper appendix C: BC-RNN).

The policy encodes each observation, runs a 2-layer LSTM over length-T sequences and predicts
every step's action distribution; the loss is the negative log-likelihood over all B x T steps
(padded steps included, as robomimic does). At test time the LSTM is unrolled one step at a
time and its hidden state is reset every `rnn_horizon` steps.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import torch
from torch import nn

from demolearn.algos.base import Algo, Presets, register_algo
from demolearn.data.sampler import Batch
from demolearn.models.heads import ActionHead, HeadConfig, HeadKind
from demolearn.models.mlp import mlp, mlp_out_dim


@dataclass
class BCRNNConfig:
    """BC-RNN hyperparameters (defaults: the paper's low-dim PH values)."""

    lr: float = 1e-4
    """Adam learning rate."""
    rnn_hidden: int = 400
    """LSTM hidden size (image presets: 1000)."""
    rnn_layers: int = 2
    """Stacked LSTM layers."""
    seq_length: int = 10
    """Training sequence length T."""
    rnn_horizon: int = 10
    """Test-time hidden state reset period (steps)."""
    actor_layers: tuple[int, ...] = ()
    """MLP widths between the LSTM and the action head (paper: none)."""
    weight_decay: float = 0.0
    """Adam L2 weight decay."""
    head: HeadConfig = field(default_factory=HeadConfig)
    """Action head (GMM with 5 modes by default)."""

    def __post_init__(self) -> None:
        if self.seq_length < 1 or self.rnn_horizon < 1:
            raise ValueError("seq_length and rnn_horizon must be >= 1")


NO_GMM = {"head": {"kind": HeadKind.DETERMINISTIC.value}}

BC_RNN_PRESETS: Presets = {
    ("low_dim", "ph"): {},
    ("low_dim", "mh"): {},
    ("low_dim", "mg"): NO_GMM,
    ("image", "ph"): {"rnn_hidden": 1000},
    ("image", "mh"): {"rnn_hidden": 1000},
    ("image", "mg"): {"rnn_hidden": 1000, **NO_GMM},
}


class RNNPolicy(nn.Module):
    """Encoder -> LSTM -> (MLP) -> action head, over (B, T) sequences."""

    def __init__(self, encoder: nn.Module, enc_dim: int, cfg: BCRNNConfig, action_dim: int,
                 extra_in: int = 0, bf16: bool = False) -> None:
        super().__init__()
        self.bf16 = bf16
        self.encoder = encoder
        self.rnn = nn.LSTM(enc_dim + extra_in, cfg.rnn_hidden, cfg.rnn_layers, batch_first=True)
        self.trunk = mlp(cfg.rnn_hidden, cfg.actor_layers)
        self.head = ActionHead(mlp_out_dim(cfg.rnn_hidden, cfg.actor_layers), action_dim, cfg.head)

    def features(self, obs: Mapping[str, torch.Tensor], state: tuple[torch.Tensor, torch.Tensor] | None = None,
                 extra: torch.Tensor | None = None) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        x = self.encoder(obs)
        if extra is not None:
            x = torch.cat([x, extra], dim=-1)
        with torch.autocast(device_type=x.device.type, dtype=torch.bfloat16, enabled=self.bf16):
            out, (h, c) = self.rnn(x, state)
            out = self.trunk(out)
        return out.float(), (h.float(), c.float())


@register_algo
class BCRNN(Algo):
    name = "bc_rnn"
    config_cls = BCRNNConfig
    presets = BC_RNN_PRESETS
    config: BCRNNConfig

    @property
    def seq_length(self) -> int:
        return self.config.seq_length

    def build(self) -> None:
        enc = self.make_encoder()
        self.nets["policy"] = RNNPolicy(enc, enc.out_dim, self.config, self.action_dim, bf16=self.bf16)
        self.optimizers["policy"] = torch.optim.Adam(self.nets["policy"].parameters(), lr=self.config.lr,
                                                     weight_decay=self.config.weight_decay)
        self._state: tuple[torch.Tensor, torch.Tensor] | None = None
        self._steps = torch.zeros(0, dtype=torch.long)

    def compute_losses(self, batch: Batch) -> dict[str, torch.Tensor]:
        policy = self.nets["policy"]
        feats, _ = policy.features(batch.obs)
        return {"loss": policy.head.loss(feats, batch.actions)}

    def reset(self, num_envs: int) -> None:
        cfg = self.config
        zeros = torch.zeros(cfg.rnn_layers, num_envs, cfg.rnn_hidden, device=self.device)
        self._state = (zeros, zeros.clone())
        self._steps = torch.zeros(num_envs, dtype=torch.long)

    def reset_env(self, index: int) -> None:
        assert self._state is not None, "call reset(num_envs) first"
        self._state[0][:, index] = 0.0
        self._state[1][:, index] = 0.0
        self._steps[index] = 0

    @torch.no_grad()
    def act(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """One step for every env; each env's hidden state is cleared every `rnn_horizon` steps."""
        self.nets.eval()
        if self._state is None:
            self.reset(next(iter(obs.values())).shape[0])
        assert self._state is not None
        refresh = (self._steps % self.config.rnn_horizon == 0).to(self.device)
        keep = (~refresh).float().view(1, -1, 1)
        state = (self._state[0] * keep, self._state[1] * keep)
        self._steps += 1
        policy = self.nets["policy"]
        seq = {k: v.unsqueeze(1) for k, v in self.to_device(obs).items()}
        feats, self._state = policy.features(seq, state)
        return policy.head.act(feats[:, 0])
