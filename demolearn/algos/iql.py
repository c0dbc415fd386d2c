"""Implicit Q-Learning (Kostrikov, Nair and Levine 2021; robomimic's `algo/iql.py`).

IQL never evaluates the critics on actions outside the dataset. A state-value network V(s) is
fitted by expectile regression to the (target) critics at the dataset's own actions, which, for an
expectile tau near 1, approaches the best value the data supports at s:

    L_V = mean_batch |tau - 1(u < 0)| u^2,   u = min_j Q'_j(s, a) - V(s)

The critics regress onto a one-step backup through V instead of a maximum over actions:

    L_Q = sum_j mean_batch (Q_j(s, a) - y)^2,   y = r + gamma * (1 - done) * V(s')

and the policy is extracted by advantage-weighted regression on the dataset's actions:

    L_pi = -mean_batch w * log pi(a | s),   w = min(exp(A / beta), w_max),   A = min_j Q'_j(s, a) - V(s)

with A and w held fixed (no gradient). All three losses come from the same forward pass of one
batch, before any update (robomimic's order: critics, then targets by Polyak tau, V, actor); they
touch disjoint parameters, so one backward pass of their sum gives each its own gradient.

The policy is an MLP with the house's action head (`models.heads`): a Gaussian N(tanh(mu(s)),
sigma(s)) by default, or a GMM. At test time the Gaussian returns its mean tanh(mu(s)); a GMM
samples with the low-noise std, as BC does.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import cast

import torch
from torch import nn

from demolearn.algos.base import Algo, adam, register_algo
from demolearn.algos.bc import MLPPolicy
from demolearn.algos.presets import PresetRow, preset_table
from demolearn.data.sampler import Batch
from demolearn.models.critics import CriticEnsemble, Transition, ValueNetwork, td_target
from demolearn.models.heads import HeadConfig, HeadKind


def iql_head() -> HeadConfig:
    """robomimic's IQL actor: a unimodal Gaussian whose std stays above 0.007."""
    return HeadConfig(kind=HeadKind.GAUSSIAN, min_std=0.007)


@dataclass
class IQLConfig:
    """IQL hyperparameters (defaults: robomimic's `IQLConfig`, the same for every dataset)."""

    critic_lr: float = 1e-4
    """Adam learning rate of the Q-networks."""
    value_lr: float = 1e-4
    """Adam learning rate of the state-value network V."""
    actor_lr: float = 1e-4
    """Adam learning rate of the policy."""
    discount: float = 0.99
    """Discount factor gamma."""
    target_tau: float = 0.01
    """Polyak rate of the target critics."""
    critic_layers: tuple[int, ...] = (300, 400)
    """Hidden widths of each Q-network MLP."""
    value_layers: tuple[int, ...] = (300, 400)
    """Hidden widths of the V MLP (robomimic builds V with the critic's widths)."""
    actor_layers: tuple[int, ...] = (300, 400)
    """Hidden widths of the policy MLP."""
    num_critics: int = 2
    """Q-networks in the ensemble (V regresses onto the minimum of their targets)."""
    expectile: float = 0.9
    """tau of the expectile regression of V (0.5: the mean; towards 1: the maximum)."""
    beta: float = 1.0
    """Temperature of the advantage weights exp(A / beta)."""
    adv_clip: float | None = None
    """Clip raw advantages from above at this value before weighting (None: no clip)."""
    max_weight: float | None = 100.0
    """Clip the advantage weights at this value (robomimic's `use_final_clip`; None: no clip)."""
    head: HeadConfig = field(default_factory=iql_head)
    """Policy head: gaussian (robomimic's default) or gmm; it needs a likelihood, so not deterministic."""
    init_std: float = 0.3
    """Initial std of the Gaussian head (its std bias starts where softplus(b) + min_std = init_std)."""
    init_last_fc_weight: float | None = 1e-3
    """Gaussian head: last-layer weights and mean bias start uniform in +-this (None: default init)."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.discount < 1.0:
            raise ValueError(f"discount={self.discount}: use a value in [0, 1)")
        if not 0.0 < self.target_tau <= 1.0:
            raise ValueError(f"target_tau={self.target_tau}: use a value in (0, 1]")
        if not 0.0 < self.expectile < 1.0:
            raise ValueError(f"expectile={self.expectile}: use a value in (0, 1), e.g. 0.9")
        if self.beta <= 0:
            raise ValueError(f"beta={self.beta}: use a positive temperature, e.g. 1.0")
        if self.num_critics < 1:
            raise ValueError(f"num_critics={self.num_critics}: use at least 1")
        if self.max_weight is not None and self.max_weight <= 0:
            raise ValueError(f"max_weight={self.max_weight}: use a positive value or null")
        if self.head.kind is HeadKind.DETERMINISTIC:
            raise ValueError("head.kind=deterministic has no likelihood to weight: use gaussian or gmm")
        if self.head.kind is HeadKind.GAUSSIAN and self.init_std <= self.head.min_std:
            raise ValueError(f"init_std={self.init_std}: use a value above head.min_std={self.head.min_std}")


IQL_PRESETS = preset_table(PresetRow())
"""robomimic ships one IQL config for every dataset and observation space."""


# --------------------------------------------------------------------------- the objective's parts
def expectile_loss(diff: torch.Tensor, expectile: float) -> torch.Tensor:
    """mean |tau - 1(u < 0)| u^2 of residuals u = target - prediction (asymmetric least squares)."""
    weight = torch.where(diff > 0, expectile, 1.0 - expectile)
    return (weight * diff.square()).mean()


def advantage_weights(
    adv: torch.Tensor, beta: float, adv_clip: float | None = None, max_weight: float | None = None
) -> torch.Tensor:
    """w = min(exp(min(A, adv_clip) / beta), max_weight), elementwise."""
    if adv_clip is not None:
        adv = adv.clamp(max=adv_clip)
    weights = torch.exp(adv / beta)
    return weights if max_weight is None else weights.clamp(max=max_weight)


def init_gaussian_head(policy: MLPPolicy, init_std: float, last_fc_weight: float) -> None:
    """Mean ~ 0 and std = init_std at the start: small last layer, std bias at softplus^-1(init_std - min_std)."""
    out = cast(nn.Linear, policy.head.out)
    a = policy.head.action_dim
    with torch.no_grad():
        nn.init.uniform_(out.weight, -last_fc_weight, last_fc_weight)
        nn.init.uniform_(out.bias[:a], -last_fc_weight, last_fc_weight)
        out.bias[a:] = math.log(math.expm1(init_std - policy.head.cfg.min_std))


# --------------------------------------------------------------------------- algorithm
@register_algo
class IQL(Algo):
    name = "iql"
    config_cls = IQLConfig
    presets = IQL_PRESETS
    needs_next_obs = True
    config: IQLConfig

    def build(self) -> None:
        cfg = self.config

        enc = self.make_encoder()
        actor = MLPPolicy(enc, enc.out_dim, cfg.actor_layers, self.action_dim, cfg.head, bf16=self.bf16)
        if cfg.head.kind is HeadKind.GAUSSIAN and cfg.init_last_fc_weight is not None:
            init_gaussian_head(actor, cfg.init_std, cfg.init_last_fc_weight)
        self.nets["actor"] = actor
        self.nets["critic"] = CriticEnsemble.of_q_networks(
            self.make_encoder, self.action_dim, cfg.critic_layers, cfg.num_critics, self.bf16
        )
        enc = self.make_encoder()
        self.nets["value"] = ValueNetwork(enc, enc.out_dim, cfg.value_layers, bf16=self.bf16)
        self.optimizers["critic"] = adam(self.critic.online_parameters(), lr=cfg.critic_lr)
        self.optimizers["value"] = adam(self.nets["value"].parameters(), lr=cfg.value_lr)
        self.optimizers["actor"] = adam(actor.parameters(), lr=cfg.actor_lr)

    @property
    def actor(self) -> MLPPolicy:
        return cast(MLPPolicy, self.nets["actor"])

    @property
    def critic(self) -> CriticEnsemble:
        return cast(CriticEnsemble, self.nets["critic"])

    @property
    def value(self) -> ValueNetwork:
        return cast(ValueNetwork, self.nets["value"])

    def compute_losses(self, batch: Batch) -> dict[str, torch.Tensor]:
        cfg = self.config
        tr = Transition.first_step(batch)
        with torch.no_grad():
            y = td_target(tr.rewards, tr.dones, self.value(tr.next_obs), cfg.discount)
            q_data = self.critic.target(tr.obs, tr.actions).min(0).values
        q = self.critic(tr.obs, tr.actions)  # (n_critics, B)
        critic_loss = (q - y.unsqueeze(0)).square().mean(dim=1).sum()
        v = self.value(tr.obs)
        value_loss = expectile_loss(q_data - v, cfg.expectile)
        adv = (q_data - v).detach()
        weights = advantage_weights(adv, cfg.beta, cfg.adv_clip, cfg.max_weight)
        log_prob = self.actor.head.log_prob(self.actor.features(tr.obs), tr.actions)
        actor_loss = -(weights * log_prob).mean()
        return {
            "loss": critic_loss + value_loss + actor_loss,
            "critic/loss": critic_loss,
            "critic/q": q.detach().mean(),
            "critic/q_target": y.mean(),
            "value/loss": value_loss,
            "value/v": v.detach().mean(),
            "actor/loss": actor_loss,
            "actor/log_prob": log_prob.detach().mean(),
            "adv/mean": adv.mean(),
            "adv/weight_mean": weights.mean(),
            "adv/weight_max": weights.max(),
        }

    def train_step(self, batch: Batch) -> dict[str, float]:
        """Critics, V and actor from one forward pass (disjoint parameters), then the target critics."""
        self.nets.train()
        losses = self.compute_losses(batch)
        for opt in self.optimizers.values():
            opt.zero_grad(set_to_none=True)
        losses["loss"].backward()
        for opt in self.optimizers.values():
            opt.step()
        self.critic.soft_update(self.config.target_tau)
        return {k: float(v.detach()) for k, v in losses.items()}

    def reset(self, num_envs: int) -> None:
        pass

    @torch.no_grad()
    def act(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        self.eval_mode()
        head = self.actor.head
        feats = self.actor.features(self.to_device(obs))
        # the Gaussian's mean (robomimic's low-noise eval); a GMM picks a mode with low noise, as BC
        return head.act(feats, sample=head.cfg.kind is HeadKind.GMM)
