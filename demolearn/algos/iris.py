"""IRIS: HBC whose planner picks subgoals by value (paper appendix C; Mandlekar et al. 2020).

The planner cVAE and the goal-conditioned BC-RNN actor are HBC's (`algos/hbc.py`), trained the
same way. IRIS adds a value function learned with BCQ (`algos/bcq.py`'s `BCQNetworks`) in which
the high-level "action" is the subgoal g = s_{t+T} (in HBC's subgoal space: the normalized
low-dim observation). Each length-T training sequence is one high-level transition:

    (s_t, g = s_{t+T}, R = sum_{k<T} gamma^k r_{t+k}, s' = s_{t+T}, done = any d_{t+k})
    y = R + gamma^T * (1 - done) * max_{g_i ~ p_w(. | s')} [lambda-mixed min / max of Q'_j(s', g_i)]

where rewards after the first done (and padded steps past an episode's end) do not count and
p_w is the value's own cVAE of subgoals (KL weight "Value KL"). At test time, every
`subgoal_update_interval` steps the planner draws `num_subgoal_samples` subgoals, the value's
perturbation actor (MG) adjusts them, and the one with the highest Q_1(s, g) is pursued.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import ClassVar, cast

import torch

from demolearn.algos.base import register_algo
from demolearn.algos.bcq import (
    ActionSamplerKind,
    BCQConfig,
    BCQNetworks,
    bcq_vae_config,
)
from demolearn.algos.hbc import HBC, HBCConfig
from demolearn.algos.presets import ObsSpace, PresetRow, preset_table
from demolearn.data.sampler import Batch
from demolearn.envs.tasks import DatasetType
from demolearn.models.critics import Transition


def iris_value() -> BCQConfig:
    """The paper's IRIS value: BCQ with value LR 1e-3, action-sampler LR 1e-4, KL 0.5, tau 5e-4, no actor."""
    return BCQConfig(
        critic_lr=1e-3,
        action_sampler_lr=1e-4,
        target_tau=5e-4,
        use_actor=False,
        vae=dataclasses.replace(bcq_vae_config(), kl_weight=0.5),
    )


@dataclass
class IRISConfig(HBCConfig):
    """IRIS hyperparameters: HBC's planner and actor, plus the value function (paper's low-dim table)."""

    value: BCQConfig = field(default_factory=iris_value)
    """BCQ value over (observation, subgoal); its critic_lr is the paper's "Value LR"."""
    num_subgoal_samples: int = 100
    """N: subgoals drawn from the planner per replanning, of which the highest-valued is kept."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.num_subgoal_samples < 1:
            raise ValueError(f"num_subgoal_samples={self.num_subgoal_samples}: use at least 1")
        if self.value.action_sampler is not ActionSamplerKind.VAE:
            raise ValueError("value.action_sampler=gmm squashes samples to [-1, 1], which subgoals are not: use vae")


IRIS_PRESETS = preset_table(
    PresetRow(ObsSpace.LOW_DIM),
    PresetRow(ObsSpace.LOW_DIM, DatasetType.MH, algo={"value": {"critic_lr": 1e-4, "vae": {"kl_weight": 0.05}}}),
    PresetRow(ObsSpace.LOW_DIM, DatasetType.MG, algo={"value": {"target_tau": 5e-3, "use_actor": True}}),
)
"""Paper table "IRIS Hyperparameters - Low Dim" (+ appendix text: MG uses tau 5e-3 and a value actor);
no image presets (the paper trains IRIS on low-dim only)."""


@register_algo
class IRIS(HBC):
    name = "iris"
    config_cls = IRISConfig
    presets = IRIS_PRESETS
    needs_next_obs = True
    config: IRISConfig

    HBC_OPTIMIZERS: ClassVar[tuple[str, ...]] = ("planner", "actor")
    """HBC's own optimizers (the value's are stepped by its BCQ update)."""

    def build(self) -> None:
        super().build()
        value = BCQNetworks(
            self.config.value, self.make_encoder, self.planner.subgoal_dim, bounded=False, bf16=self.bf16
        )
        self.nets["value"] = value
        self.optimizers.update({f"value_{k}": opt for k, opt in value.optimizers().items()})

    @property
    def value(self) -> BCQNetworks:
        return cast(BCQNetworks, self.nets["value"])

    # ------------------------------------------------------------------ the high-level transition
    def value_transition(self, batch: Batch) -> Transition:
        """(s_t, g, R, done, s_{t+T}) of each sequence, with R and done over its valid steps."""
        gamma = self.config.value.discount
        t = batch.rewards.shape[1]
        dones = batch.dones * batch.mask
        # alive_k: step k is inside the episode and no done happened before it
        before = torch.cumprod(1.0 - dones, dim=1)
        alive = batch.mask * torch.cat([torch.ones_like(before[:, :1]), before[:, :-1]], dim=1)
        powers = gamma ** torch.arange(t, device=batch.rewards.device, dtype=batch.rewards.dtype)
        reward = (batch.rewards * alive * powers).sum(dim=1)
        done = 1.0 - before[:, -1]
        obs = {k: v[:, 0] for k, v in batch.obs.items()}
        subgoal = self.planner.embed(batch.goal_obs).detach()
        return Transition(obs, subgoal, reward, done, dict(batch.goal_obs))

    @property
    def value_discount(self) -> float:
        """gamma^T: one high-level step spans T low-level steps."""
        return self.config.value.discount**self.config.subgoal_horizon

    # ------------------------------------------------------------------ losses and updates
    def compute_losses(self, batch: Batch) -> dict[str, torch.Tensor]:
        losses = super().compute_losses(batch)
        value = self.value.losses(self.value_transition(batch), self.value_discount)
        losses.update({f"value/{k}": v for k, v in value.items()})
        losses["loss"] = losses["loss"] + value["loss"]
        return losses

    def train_step(self, batch: Batch) -> dict[str, float]:
        """HBC's planner and actor step on their summed loss, then the value's BCQ update."""
        self.nets.train()
        losses = HBC.compute_losses(self, batch)
        opts = [self.optimizers[k] for k in self.HBC_OPTIMIZERS]
        for opt in opts:
            opt.zero_grad(set_to_none=True)
        losses["loss"].backward()
        for opt in opts:
            opt.step()
        value_opts = {k.removeprefix("value_"): o for k, o in self.optimizers.items() if k.startswith("value_")}
        value = self.value.update(
            value_opts, self.value_transition(batch), self.value_discount, self.config.value.target_tau
        )
        out = {k: float(v.detach()) for k, v in losses.items()}
        out.update({f"value/{k}": float(v) for k, v in value.items()})
        out["loss"] = out["loss"] + out["value/loss"]
        return out

    # ------------------------------------------------------------------ subgoal selection
    @property
    def num_subgoal_samples(self) -> int:
        return self.config.num_subgoal_samples

    def choose_subgoal(self, obs: Mapping[str, torch.Tensor], candidates: torch.Tensor) -> torch.Tensor:
        """The candidate (after the value actor, if any) with the highest Q_1(s, g): (B, D)."""
        actor = self.value.actor
        if actor is not None:
            candidates = actor(obs, candidates)
        values = self.value.q1(obs, candidates)  # (B, n)
        rows = torch.arange(candidates.shape[0], device=candidates.device)
        return candidates[rows, values.argmax(dim=1)]
