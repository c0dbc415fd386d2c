"""BC with a recurrent policy (paper appendix C: BC-RNN).

The policy encodes each observation, runs a 2-layer LSTM over length-T sequences and predicts
every step's action distribution; the loss is the negative log-likelihood over all B x T steps
(padded steps included, as robomimic does). At test time the LSTM is unrolled one step at a
time and its hidden state is reset every `rnn_horizon` steps.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import cast

import torch
from torch import nn
from torch.nn import functional as F

from demolearn.algos.base import Algo, adam, register_algo
from demolearn.algos.bc import NO_GMM
from demolearn.algos.presets import ObsSpace, PresetRow, preset_table
from demolearn.data.sampler import Batch
from demolearn.envs.tasks import DatasetType
from demolearn.models.heads import ActionHead, HeadConfig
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


BC_RNN_PRESETS = preset_table(
    PresetRow(),  # the defaults are the paper's low-dim values
    PresetRow(ObsSpace.IMAGE, algo={"rnn_hidden": 1000}),
    PresetRow(dataset=DatasetType.MG, algo=NO_GMM),
)


class RolloutMemory:
    """Per-env LSTM state and step counts for batched rollouts (BC-RNN, and HBC's actor).

    At test time the paper resets the hidden state every `horizon` steps (the training sequence
    length); each env keeps its own count, so an env that restarts does not disturb the others.
    """

    def __init__(self, layers: int, hidden: int, num_envs: int, horizon: int, device: torch.device | str) -> None:
        zeros = torch.zeros(layers, num_envs, hidden, device=device)
        self.state = (zeros, zeros.clone())
        self.steps = torch.zeros(num_envs, dtype=torch.long)
        self.horizon = horizon

    @property
    def num_envs(self) -> int:
        return int(self.steps.shape[0])

    def clear(self, index: int) -> None:
        """Env `index` restarts its episode."""
        self.state[0][:, index] = 0.0
        self.state[1][:, index] = 0.0
        self.steps[index] = 0

    def due(self, every: int) -> torch.Tensor:
        """Indices of the envs whose step count is a multiple of `every` (before `advance`)."""
        return torch.nonzero(self.steps % every == 0).flatten()

    def advance(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The state to feed this step (zeroed where a horizon starts); counts one step."""
        keep = (self.steps % self.horizon != 0).float().to(self.state[0].device).view(1, -1, 1)
        self.steps += 1
        return self.state[0] * keep, self.state[1] * keep


class RNNPolicy(nn.Module):
    """Encoder -> LSTM -> (MLP) -> action head, over (B, T) sequences."""

    def __init__(
        self, encoder: nn.Module, enc_dim: int, cfg: BCRNNConfig, action_dim: int, extra_in: int = 0, bf16: bool = False
    ) -> None:
        super().__init__()
        self.bf16 = bf16
        self.encoder = encoder
        self.rnn = nn.LSTM(enc_dim + extra_in, cfg.rnn_hidden, cfg.rnn_layers, batch_first=True)
        self.trunk = mlp(cfg.rnn_hidden, cfg.actor_layers)
        self.head = ActionHead(mlp_out_dim(cfg.rnn_hidden, cfg.actor_layers), action_dim, cfg.head)

    def features(
        self,
        obs: Mapping[str, torch.Tensor],
        state: tuple[torch.Tensor, torch.Tensor] | None = None,
        extra: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        x = self.encoder(obs)
        if extra is not None:
            x = torch.cat([x, extra], dim=-1)
        with torch.autocast(device_type=x.device.type, dtype=torch.bfloat16, enabled=self.bf16):
            out, (h, c) = self.rnn(x, state)
            out = self.trunk(out)
        return out.float(), (h.float(), c.float())

    def step(
        self,
        obs: Mapping[str, torch.Tensor],
        state: tuple[torch.Tensor, torch.Tensor],
        extra: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """One time step of `features` for rollouts (obs (N, 1, ...)), in fp32: (N, 1, F) and the new state.

        The LSTM cell's equations written out, equal to `nn.LSTM` within float rounding. On one
        step of a few envs, `nn.LSTM`'s oneDNN call costs several times the written-out cell, and a
        rollout calls it once per env step (see benchmarks/RESULTS.md, "Evaluation throughput:
        resets and workers").
        """
        x = self.encoder(obs)[:, 0]
        if extra is not None:
            x = torch.cat([x, extra[:, 0]], dim=-1)
        h0, c0 = state
        hs, cs = [], []
        for layer in range(self.rnn.num_layers):
            gates = F.linear(
                x, getattr(self.rnn, f"weight_ih_l{layer}"), getattr(self.rnn, f"bias_ih_l{layer}")
            ) + F.linear(h0[layer], getattr(self.rnn, f"weight_hh_l{layer}"), getattr(self.rnn, f"bias_hh_l{layer}"))
            i, f, g, o = gates.chunk(4, dim=-1)  # nn.LSTM's gate order
            c = torch.sigmoid(f) * c0[layer] + torch.sigmoid(i) * torch.tanh(g)
            x = torch.sigmoid(o) * torch.tanh(c)
            hs.append(x)
            cs.append(c)
        return self.trunk(x).unsqueeze(1), (torch.stack(hs), torch.stack(cs))


@register_algo
class BCRNN(Algo):
    name = "bc_rnn"
    config_cls = BCRNNConfig
    presets = BC_RNN_PRESETS
    config: BCRNNConfig

    @property
    def policy(self) -> RNNPolicy:
        return cast(RNNPolicy, self.nets["policy"])

    @property
    def seq_length(self) -> int:
        return self.config.seq_length

    def build(self) -> None:
        enc = self.make_encoder()
        self.nets["policy"] = RNNPolicy(enc, enc.out_dim, self.config, self.action_dim, bf16=self.bf16)
        self.optimizers["policy"] = adam(
            self.nets["policy"].parameters(), lr=self.config.lr, weight_decay=self.config.weight_decay
        )
        self._memory: RolloutMemory | None = None

    def compute_losses(self, batch: Batch) -> dict[str, torch.Tensor]:
        policy = self.policy
        feats, _ = policy.features(batch.obs)
        return {"loss": policy.head.loss(feats, batch.actions)}

    def reset(self, num_envs: int) -> None:
        cfg = self.config
        self._memory = RolloutMemory(cfg.rnn_layers, cfg.rnn_hidden, num_envs, cfg.rnn_horizon, self.device)

    def reset_env(self, index: int) -> None:
        assert self._memory is not None, "call reset(num_envs) first"
        self._memory.clear(index)

    @torch.no_grad()
    def act(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """One step for every env; each env's hidden state is cleared every `rnn_horizon` steps."""
        self.eval_mode()
        n = next(iter(obs.values())).shape[0]
        if self._memory is None or self._memory.num_envs != n:
            self.reset(n)
        assert self._memory is not None
        policy = self.policy
        seq = {k: v.unsqueeze(1) for k, v in self.to_device(obs).items()}
        feats, self._memory.state = policy.step(seq, self._memory.advance())
        return policy.head.act(feats[:, 0])
