"""Behavioral cloning with an MLP policy (paper appendix C: BC).

Objective: maximize log pi(a | s) under the action head (GMM by default), i.e. the negative
log-likelihood of dataset actions; with the deterministic head, the L2 loss ||pi(s) - a||^2.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import cast

import torch
from torch import nn

from demolearn.algos.base import Algo, adam, register_algo, squeeze_time
from demolearn.algos.presets import ObsSpace, PresetRow, preset_table
from demolearn.data.sampler import Batch
from demolearn.envs.tasks import DatasetType
from demolearn.models.heads import ActionHead, HeadConfig, HeadKind
from demolearn.models.mlp import mlp, mlp_out_dim


@dataclass
class BCConfig:
    """BC hyperparameters (defaults: the paper's low-dim PH values)."""

    lr: float = 1e-4
    """Adam learning rate."""
    actor_layers: tuple[int, ...] = (1024, 1024)
    """Hidden widths of the policy MLP."""
    weight_decay: float = 0.0
    """Adam L2 weight decay."""
    head: HeadConfig = field(default_factory=HeadConfig)
    """Action head (GMM with 5 modes by default)."""


NO_GMM = {"head": {"kind": HeadKind.DETERMINISTIC.value}}
"""The deterministic action head instead of the GMM (the paper's MG presets of BC and BC-RNN)."""

BC_PRESETS = preset_table(
    PresetRow(),  # the defaults are the paper's for every observation space and dataset type
    PresetRow(ObsSpace.LOW_DIM, DatasetType.MG, algo={"lr": 1e-3, **NO_GMM}),
    PresetRow(ObsSpace.IMAGE, DatasetType.MG, algo=NO_GMM),
)


class MLPPolicy(nn.Module):
    def __init__(
        self,
        encoder: nn.Module,
        enc_dim: int,
        layers: tuple[int, ...],
        action_dim: int,
        head: HeadConfig,
        bf16: bool = False,
    ):
        super().__init__()
        self.bf16 = bf16
        self.encoder = encoder
        self.trunk = mlp(enc_dim, layers)
        self.head = ActionHead(mlp_out_dim(enc_dim, layers), action_dim, head)

    def features(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        x = self.encoder(obs)
        with torch.autocast(device_type=x.device.type, dtype=torch.bfloat16, enabled=self.bf16):
            return self.trunk(x).float()


@register_algo
class BC(Algo):
    name = "bc"
    config_cls = BCConfig
    presets = BC_PRESETS
    config: BCConfig

    @property
    def policy(self) -> MLPPolicy:
        return cast(MLPPolicy, self.nets["policy"])

    def build(self) -> None:
        enc = self.make_encoder()
        self.nets["policy"] = MLPPolicy(
            enc, enc.out_dim, self.config.actor_layers, self.action_dim, self.config.head, bf16=self.bf16
        )
        self.optimizers["policy"] = adam(
            self.nets["policy"].parameters(), lr=self.config.lr, weight_decay=self.config.weight_decay
        )

    def compute_losses(self, batch: Batch) -> dict[str, torch.Tensor]:
        policy = self.policy
        feats = policy.features(squeeze_time(batch.obs))
        return {"loss": policy.head.loss(feats, batch.actions[:, 0])}

    def reset(self, num_envs: int) -> None:
        pass

    @torch.no_grad()
    def act(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        self.eval_mode()
        policy = self.policy
        return policy.head.act(policy.features(self.to_device(obs)))
