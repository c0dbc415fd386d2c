"""TD3+BC (Fujimoto and Gu 2021; robomimic's `algo/td3_bc.py`): TD3 with a behavioral-cloning term.

A deterministic actor pi(s) = tanh(MLP(s)) and twin critics Q_1, Q_2, each with a target copy.
The critics regress onto TD3's clipped double-Q target with target policy smoothing:

    y   = r + gamma * (1 - done) * [lambda_e min_j Q'_j(s', a') + (1 - lambda_e) max_j Q'_j(s', a')]
    a'  = clip(pi'(s') + clip(eps, -c, c), -1, 1),   eps ~ N(0, sigma^2)
    L_Q = sum_j mean_batch (Q_j(s, a) - y)^2

(lambda_e = 1: the minimum, TD3's rule). Every `policy_freq`-th step the actor minimizes

    L_pi = -lambda * mean_batch Q_1(s, pi(s)) + mean_{batch, dims} (pi(s) - a)^2,
    lambda = alpha / mean_batch |Q_1(s, pi(s))|     (held fixed: no gradient through the normalizer)

so alpha sets the balance of RL and BC independently of the scale of Q; after that actor step the
target critics and the target actor move by Polyak averaging with rate tau. On the other steps
only the critics learn (the actor's loss is still computed, without gradient, for the log).

The gradient step counter is a buffer in `nets`, so the delayed updates stay in phase across a
resume. At test time the policy returns pi(s).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass
from typing import cast

import torch
import torch.nn.functional as F
from torch import nn

from demolearn.algos.base import Algo, StepCounter, adam, optimizer_step, register_algo
from demolearn.algos.presets import ObsSpace, PresetRow, preset_table
from demolearn.data.sampler import Batch
from demolearn.models.critics import (
    CriticEnsemble,
    QNetwork,
    Transition,
    mix_min_max,
    soft_update,
    td_target,
)
from demolearn.models.mlp import mlp


@dataclass
class TD3BCConfig:
    """TD3-BC hyperparameters (defaults: robomimic's `TD3_BCConfig`, the paper's values)."""

    critic_lr: float = 3e-4
    """Adam learning rate of the Q-networks."""
    actor_lr: float = 3e-4
    """Adam learning rate of the actor."""
    alpha: float = 2.5
    """alpha: weight of the normalized Q term against the BC term (lambda = alpha / mean |Q|)."""
    discount: float = 0.99
    """Discount factor gamma."""
    target_tau: float = 5e-3
    """Polyak rate of the target critics and target actor (applied on actor steps only)."""
    critic_layers: tuple[int, ...] = (256, 256)
    """Hidden widths of each Q-network MLP."""
    actor_layers: tuple[int, ...] = (256, 256)
    """Hidden widths of the actor MLP."""
    num_critics: int = 2
    """Q-networks in the ensemble."""
    ensemble_weight: float = 1.0
    """lambda_e: target = lambda_e * min_j Q'_j + (1 - lambda_e) * max_j Q'_j (1: TD3's minimum)."""
    policy_freq: int = 2
    """The actor and the targets update every this many critic steps (TD3's delayed updates)."""
    target_noise: float = 0.2
    """sigma: std of the Gaussian noise added to the target actor's actions (target policy smoothing)."""
    noise_clip: float = 0.5
    """c: the smoothing noise is clipped to [-c, c] per dimension."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.discount < 1.0:
            raise ValueError(f"discount={self.discount}: use a value in [0, 1)")
        if not 0.0 < self.target_tau <= 1.0:
            raise ValueError(f"target_tau={self.target_tau}: use a value in (0, 1]")
        if self.alpha < 0:
            raise ValueError(f"alpha={self.alpha}: use a value >= 0 (0: pure BC)")
        if self.num_critics < 1:
            raise ValueError(f"num_critics={self.num_critics}: use at least 1")
        if not 0.0 <= self.ensemble_weight <= 1.0:
            raise ValueError(f"ensemble_weight={self.ensemble_weight}: use a value in [0, 1]")
        if self.policy_freq < 1:
            raise ValueError(f"policy_freq={self.policy_freq}: use at least 1")
        if self.target_noise < 0 or self.noise_clip < 0:
            raise ValueError("target_noise and noise_clip: use values >= 0")


TD3_BC_PRESETS = preset_table(
    PresetRow(),  # robomimic ships one TD3-BC config (the paper's) for every dataset
    PresetRow(ObsSpace.LOW_DIM, train={"batch_size": 256}),
)
"""robomimic's (and the paper's) batch size 256 on low-dim; image runs keep the house's image batch."""


class TanhActor(nn.Module):
    """pi(s) = tanh(MLP(enc(s))), differentiable (the actor gradient flows through Q(s, pi(s)))."""

    def __init__(
        self, encoder: nn.Module, enc_dim: int, layers: tuple[int, ...], action_dim: int, bf16: bool = False
    ) -> None:
        super().__init__()
        self.bf16 = bf16
        self.encoder = encoder
        self.net = mlp(enc_dim, layers, action_dim)

    def forward(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        x = self.encoder(obs)
        with torch.autocast(device_type=x.device.type, dtype=torch.bfloat16, enabled=self.bf16):
            raw = self.net(x)
        return torch.tanh(raw.float())


# --------------------------------------------------------------------------- the objective's parts
def smoothed_actions(actions: torch.Tensor, noise_std: float, noise_clip: float) -> torch.Tensor:
    """clip(a + clip(eps, -c, c), -1, 1) with eps ~ N(0, noise_std^2) per dimension."""
    noise = (torch.randn_like(actions) * noise_std).clamp(-noise_clip, noise_clip)
    return (actions + noise).clamp(-1.0, 1.0)


def actor_objective(
    q: torch.Tensor, policy_actions: torch.Tensor, data_actions: torch.Tensor, alpha: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """(L_pi, lambda): -lambda * mean Q + mean (pi(s) - a)^2 with lambda = alpha / mean |Q| held fixed."""
    lam = alpha / q.abs().mean().detach()
    return -lam * q.mean() + F.mse_loss(policy_actions, data_actions), lam


# --------------------------------------------------------------------------- algorithm
@register_algo
class TD3BC(Algo):
    name = "td3_bc"
    config_cls = TD3BCConfig
    presets = TD3_BC_PRESETS
    needs_next_obs = True
    config: TD3BCConfig

    def build(self) -> None:
        cfg = self.config

        enc = self.make_encoder()
        actor = TanhActor(enc, enc.out_dim, cfg.actor_layers, self.action_dim, bf16=self.bf16)
        self.nets["actor"] = actor
        self.nets["actor_target"] = copy.deepcopy(actor).requires_grad_(False)
        self.nets["critic"] = CriticEnsemble.of_q_networks(
            self.make_encoder, self.action_dim, cfg.critic_layers, cfg.num_critics, self.bf16
        )
        self.nets["step"] = StepCounter()
        self.optimizers["critic"] = adam(self.critic.online_parameters(), lr=cfg.critic_lr)
        self.optimizers["actor"] = adam(actor.parameters(), lr=cfg.actor_lr)

    @property
    def actor(self) -> TanhActor:
        return cast(TanhActor, self.nets["actor"])

    @property
    def actor_target(self) -> TanhActor:
        return cast(TanhActor, self.nets["actor_target"])

    @property
    def critic(self) -> CriticEnsemble:
        return cast(CriticEnsemble, self.nets["critic"])

    @property
    def steps_done(self) -> StepCounter:
        return cast(StepCounter, self.nets["step"])

    # ----------------------------------------------------------------- losses
    def _critic_losses(self, tr: Transition) -> dict[str, torch.Tensor]:
        cfg = self.config
        with torch.no_grad():
            next_a = smoothed_actions(self.actor_target(tr.next_obs), cfg.target_noise, cfg.noise_clip)
            next_v = mix_min_max(self.critic.target(tr.next_obs, next_a), cfg.ensemble_weight)
            y = td_target(tr.rewards, tr.dones, next_v, cfg.discount)
        q = self.critic(tr.obs, tr.actions)  # (n_critics, B)
        loss = (q - y.unsqueeze(0)).square().mean(dim=1).sum()
        return {"critic/loss": loss, "critic/q": q.detach().mean(), "critic/q_target": y.mean()}

    def _actor_losses(self, tr: Transition) -> dict[str, torch.Tensor]:
        pi = self.actor(tr.obs)
        q1 = cast(QNetwork, self.critic.critics[0])(tr.obs, pi)
        loss, lam = actor_objective(q1, pi, tr.actions, self.config.alpha)
        return {"actor/loss": loss, "actor/lambda": lam, "actor/bc_loss": F.mse_loss(pi, tr.actions).detach()}

    def compute_losses(self, batch: Batch) -> dict[str, torch.Tensor]:
        tr = Transition.first_step(batch)
        out = self._critic_losses(tr)
        out.update(self._actor_losses(tr))
        out["loss"] = out["critic/loss"] + out["actor/loss"]
        return out

    def train_step(self, batch: Batch) -> dict[str, float]:
        """Critic step; every `policy_freq`-th step also the actor step, then all targets (TD3's order)."""
        cfg = self.config
        self.nets.train()
        self.actor_target.eval()
        tr = Transition.first_step(batch)
        out = self._critic_losses(tr)
        optimizer_step(self.optimizers["critic"], out["critic/loss"])
        if self.steps_done.increment() % cfg.policy_freq == 0:
            out.update(self._actor_losses(tr))
            optimizer_step(self.optimizers["actor"], out["actor/loss"])
            self.critic.soft_update(cfg.target_tau)
            soft_update(self.actor_target, self.actor, cfg.target_tau)
        else:
            with torch.no_grad():
                out.update(self._actor_losses(tr))
        out["loss"] = out["critic/loss"] + out["actor/loss"]
        return {k: float(v.detach()) for k, v in out.items()}

    # ----------------------------------------------------------------- acting
    def reset(self, num_envs: int) -> None:
        pass

    @torch.no_grad()
    def act(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        self.eval_mode()
        return self.actor(self.to_device(obs))
