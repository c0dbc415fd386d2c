"""BC with a causal transformer policy over the last T observations (robomimic 0.3's BC-Transformer-GMM).

The policy encodes each of the context's T observations s_{t-T+1} .. s_t (`models.encoders`),
runs the GPT-style causal transformer over them (`models.transformer`) and maps every output
token to an action distribution with the shared GMM head (`models.heads`). The sampler hands it
windows that end at each dataset step t, start-padded at an episode's beginning by repeating its
first observation (robomimic's frame stack with `pad_frame_stack=True`). With y_i the output at
context position i (it sees s_{t-T+1} .. s_{t-T+1+i}):

    last step (default)       L = -log pi(a_t | y_{T-1})
    supervise_all_steps       L = -mean_i log pi(a_{t-T+1+i} | y_i)
    + pred_future_acs         L = -mean_i log pi(a_{t+i} | y_i)        (each token predicts T-1 steps ahead)

averaged over the batch (negative log-likelihood; L2 with the deterministic head). The optimizer
is AdamW (decoupled weight decay 0.01) with the learning rate decayed linearly to
`lr_decay_factor` x lr over `lr_decay_steps` gradient steps, then held.

At test time each env keeps a rolling window of its last T observations; a new episode fills the
window with its first observation. The action is read from the last token, or from the first one
with `pred_future_acs` (as robomimic does: that token's target is the current step's action).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, cast

import torch
from torch import nn

from demolearn.algos.base import Algo, register_algo
from demolearn.algos.presets import PresetRow, Profile, preset_table
from demolearn.data.sampler import Batch
from demolearn.models.heads import ActionHead, HeadConfig
from demolearn.models.transformer import CausalTransformer, TransformerConfig


@dataclass
class BCTransformerConfig:
    """BC-Transformer hyperparameters (defaults: robomimic's `bc_transformer.json` template)."""

    lr: float = 1e-4
    """AdamW initial learning rate."""
    weight_decay: float = 0.01
    """AdamW decoupled weight decay (robomimic: `regularization.L2` with `optimizer_type=adamw`)."""
    lr_decay_steps: int = 10_000
    """Gradient steps of the linear decay (robomimic: 100 epochs of 100 steps); 0: constant lr."""
    lr_decay_factor: float = 0.1
    """The learning rate after the decay, as a fraction of `lr`."""
    transformer: TransformerConfig = field(default_factory=TransformerConfig)
    """The causal transformer (context length, width, depth, heads, dropouts, positions)."""
    supervise_all_steps: bool = False
    """Supervise every context position's action, not only the last one."""
    pred_future_acs: bool = False
    """Shift the targets forward: position i predicts a_{t+i} (needs supervise_all_steps)."""
    head: HeadConfig = field(default_factory=HeadConfig)
    """Action head (GMM with 5 modes, min std 1e-4, low-noise evaluation)."""

    def __post_init__(self) -> None:
        if self.pred_future_acs and not self.supervise_all_steps:
            raise ValueError(
                "pred_future_acs=true needs supervise_all_steps=true: set "
                "algo_config.supervise_all_steps=true, or pred_future_acs=false"
            )
        if self.lr_decay_steps < 0 or not 0.0 < self.lr_decay_factor <= 1.0:
            raise ValueError(
                f"lr_decay_steps={self.lr_decay_steps} must be >= 0 and "
                f"lr_decay_factor={self.lr_decay_factor} in (0, 1]"
            )


QUICK: dict[str, Any] = {
    # CPU-sized: about 1/200 of the reference's multiply-adds per step, same structure and context;
    # a larger learning rate and a shorter decay for runs of a few thousand steps
    "lr": 5e-4,
    "lr_decay_steps": 3000,
    "transformer": {"embed_dim": 64, "num_layers": 2, "num_heads": 4},
}

BC_TRANSFORMER_PRESETS = preset_table(
    PresetRow(),  # robomimic ships one template for every dataset type (no MG variant as BC / BC-RNN have)
    PresetRow(profile=Profile.QUICK, algo=QUICK),
)


class TransformerPolicy(nn.Module):
    """Encoder -> causal transformer -> action head, over (B, T) windows of observations."""

    def __init__(
        self, encoder: nn.Module, enc_dim: int, cfg: BCTransformerConfig, action_dim: int, bf16: bool = False
    ) -> None:
        super().__init__()
        self.bf16 = bf16
        self.encoder = encoder
        self.transformer = CausalTransformer(enc_dim, cfg.transformer)
        self.head = ActionHead(self.transformer.out_dim, action_dim, cfg.head)

    def features(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """(B, T, E) output tokens for (B, T, ...) observations."""
        x = self.encoder(obs)
        with torch.autocast(device_type=x.device.type, dtype=torch.bfloat16, enabled=self.bf16):
            return self.transformer(x).float()


class ContextWindows:
    """The last T observations of each of N envs, for batched rollouts.

    An env whose episode starts (`clear`) has its window filled with its first observation at its
    next `push`, as training windows are start-padded; the others shift by one step.
    """

    def __init__(self, length: int, num_envs: int) -> None:
        self.length = length
        self.window: dict[str, torch.Tensor] = {}
        self.fresh = torch.ones(num_envs, dtype=torch.bool)

    @property
    def num_envs(self) -> int:
        return int(self.fresh.shape[0])

    def clear(self, index: int) -> None:
        self.fresh[index] = True

    def push(self, obs: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Append one observation per env (N, ...); the windows (N, T, ...) to act on."""
        fresh = self.fresh.to(next(iter(obs.values())).device)
        for key, value in obs.items():
            filled = value.unsqueeze(1).expand(-1, self.length, *value.shape[1:])
            if key not in self.window:
                self.window[key] = filled.clone()
                continue
            shifted = torch.cat([self.window[key][:, 1:], value.unsqueeze(1)], dim=1)
            keep = fresh.view(-1, *([1] * (value.dim())))
            self.window[key] = torch.where(keep, filled, shifted)
        self.fresh[:] = False
        return dict(self.window)


@register_algo
class BCTransformer(Algo):
    name = "bc_transformer"
    config_cls = BCTransformerConfig
    presets = BC_TRANSFORMER_PRESETS
    config: BCTransformerConfig

    @property
    def context_length(self) -> int:
        return self.config.transformer.context_length

    @property
    def seq_history(self) -> int:
        return self.context_length - 1

    @property
    def policy(self) -> TransformerPolicy:
        return cast(TransformerPolicy, self.nets["policy"])

    @property
    def seq_length(self) -> int:
        """One step, or the T future actions that `pred_future_acs` supervises."""
        return self.context_length if self.config.pred_future_acs else 1

    def build(self) -> None:
        cfg = self.config
        enc = self.make_encoder()
        self.nets["policy"] = TransformerPolicy(enc, enc.out_dim, cfg, self.action_dim, bf16=self.bf16)
        self.optimizers["policy"] = torch.optim.AdamW(
            self.nets["policy"].parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay, fused=True
        )
        self._steps = 0
        self._windows: ContextWindows | None = None

    def learning_rate(self, step: int) -> float:
        """The learning rate of gradient step `step` (0-based): linear decay, then constant."""
        cfg = self.config
        if cfg.lr_decay_steps == 0:
            return cfg.lr
        frac = min(step, cfg.lr_decay_steps) / cfg.lr_decay_steps
        return cfg.lr * (1.0 - (1.0 - cfg.lr_decay_factor) * frac)

    def compute_losses(self, batch: Batch) -> dict[str, torch.Tensor]:
        cfg, t, policy = self.config, self.context_length, self.policy
        feats = policy.features({k: v[:, :t] for k, v in batch.obs.items()})
        if not cfg.supervise_all_steps:
            return {"loss": policy.head.loss(feats[:, -1], batch.actions[:, t - 1])}
        first = t - 1 if cfg.pred_future_acs else 0
        return {"loss": policy.head.loss(feats, batch.actions[:, first : first + t])}

    def train_step(self, batch: Batch) -> dict[str, float]:
        opt = self.optimizers["policy"]
        lr = self.learning_rate(self._steps)
        for group in opt.param_groups:
            group["lr"] = lr
        info = super().train_step(batch)
        self._steps += 1
        return {**info, "lr": lr}

    def reset(self, num_envs: int) -> None:
        self._windows = ContextWindows(self.context_length, num_envs)

    def reset_env(self, index: int) -> None:
        assert self._windows is not None, "call reset(num_envs) first"
        self._windows.clear(index)

    @torch.no_grad()
    def act(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """One step for every env, from the window of its last T observations."""
        self.eval_mode()
        n = next(iter(obs.values())).shape[0]
        if self._windows is None or self._windows.num_envs != n:
            self.reset(n)
        assert self._windows is not None
        policy = self.policy
        feats = policy.features(self._windows.push(self.to_device(obs)))
        return policy.head.act(feats[:, 0 if self.config.pred_future_acs else -1])

    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), "steps": torch.tensor(self._steps)}

    def load_state_dict(self, state: Mapping[str, Any], *, with_optimizers: bool = True) -> None:
        super().load_state_dict(state, with_optimizers=with_optimizers)
        if with_optimizers and "steps" in state:
            self._steps = int(state["steps"])
