"""Conservative Q-Learning, CQL(H) with the Lagrange variant (paper appendix C; Kumar et al. 2020).

SAC-style actor-critic trained offline. The critics minimize the TD error plus a conservative
penalty that pushes Q down on actions from a broad proposal (uniform, and the policy at s and s')
and up on the dataset's actions:

    L_Q = 1/2 (Q(s, a) - y)^2 + alpha' * (log sum_{a~} exp(Q(s, a~) - log p(a~)) - Q(s, a) - tau)
    y   = r + gamma * (1 - done) * min_i Q'_i(s', a'),   a' ~ pi(. | s')     (deterministic backup)

with the Lagrange multiplier alpha' >= 0 learned by gradient ascent on the same term (it grows
while the gap exceeds the threshold tau and shrinks otherwise). The tanh-Gaussian actor maximizes
min_i Q_i(s, a~pi) - alpha log pi(a | s) with the entropy temperature alpha tuned towards a target
entropy of -|A|; for the first `bc_start_steps` steps it maximizes log pi(a_data | s) instead.
At test time the actor returns tanh(mean).

The paper's batch size (1024 low-dim, 8 image) is a train-level setting: the `train` part of
`CQL.presets` holds it, for the trainer to merge into `train`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import cast

import torch
import torch.nn.functional as F
from torch import nn

from demolearn.algos.base import (
    Algo,
    StepCounter,
    adam,
    optimizer_step,
    register_algo,
    squeeze_time,
)
from demolearn.algos.presets import ObsSpace, PresetRow, Profile, preset_table
from demolearn.data.sampler import Batch
from demolearn.models.critics import CriticEnsemble, QNetwork, td_target
from demolearn.models.mlp import mlp, mlp_out_dim


@dataclass
class CQLConfig:
    """CQL hyperparameters (defaults: the paper's low-dim values, shared by PH / MH / MG)."""

    critic_lr: float = 1e-3
    """Adam learning rate of the Q-networks (and of the Lagrange multiplier alpha')."""
    actor_lr: float = 3e-4
    """Adam learning rate of the policy (and of the entropy temperature alpha)."""
    discount: float = 0.99
    """Discount factor gamma."""
    target_tau: float = 5e-3
    """Polyak rate of the target critics."""
    critic_layers: tuple[int, ...] = (300, 400)
    """Hidden widths of each Q-network MLP."""
    actor_layers: tuple[int, ...] = (300, 400)
    """Hidden widths of the policy MLP."""
    num_critics: int = 2
    """Q-networks in the ensemble (targets and the actor use their minimum)."""
    deterministic_backup: bool = True
    """Leave the entropy term -alpha log pi(a'|s') out of the TD target."""
    bc_start_steps: int = 0
    """The actor maximizes the dataset actions' log-likelihood for this many first steps."""
    target_entropy: float | None = None
    """Entropy target of the temperature tuning (None: -action_dim)."""
    lagrange_threshold: float | None = 5.0
    """tau of the Lagrange variant; None: fixed weight `cql_weight` (no Lagrange)."""
    cql_weight: float = 1.0
    """alpha' when `lagrange_threshold` is None."""
    min_q_weight: float = 1.0
    """Scale of the conservative gap inside the penalty."""
    num_random_actions: int = 10
    """Proposal samples per source (uniform, pi(s), pi(s')) in the log-sum-exp."""
    init_std: float = 0.3
    """Policy std at initialization (std = init_std * exp(raw output))."""
    init_last_fc_weight: float = 1e-3
    """Last policy layer weights start uniform in +-this (near-zero mean, std = init_std)."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.discount < 1.0:
            raise ValueError(f"discount={self.discount}: use a value in [0, 1)")
        if not 0.0 < self.target_tau <= 1.0:
            raise ValueError(f"target_tau={self.target_tau}: use a value in (0, 1]")
        if self.num_critics < 1:
            raise ValueError(f"num_critics={self.num_critics}: use at least 1")
        if self.bc_start_steps < 0:
            raise ValueError(f"bc_start_steps={self.bc_start_steps}: use 0 or more")
        if self.num_random_actions < 1:
            raise ValueError(f"num_random_actions={self.num_random_actions}: use at least 1")
        if self.lagrange_threshold is None and self.cql_weight < 0:
            raise ValueError(f"cql_weight={self.cql_weight}: use a value >= 0")
        if self.init_std <= 0:
            raise ValueError(f"init_std={self.init_std}: use a positive value")


IMAGE_LR = {"critic_lr": 1e-4, "actor_lr": 1e-4}

CQL_PRESETS = preset_table(
    PresetRow(ObsSpace.LOW_DIM, train={"batch_size": 1024}),
    PresetRow(ObsSpace.IMAGE, algo=IMAGE_LR, train={"batch_size": 8}),
    PresetRow(ObsSpace.LOW_DIM, profile=Profile.QUICK, train={"batch_size": 256}),
    PresetRow(ObsSpace.IMAGE, profile=Profile.QUICK, train={"num_epochs": 10}),
)
"""The paper's values, then the quick profile's. One CQL step at batch 1024 scores 31 actions per
state with two critics, ~50 BC steps of compute, and 1000 such steps do not learn Lift PH (3000
do); the quick profile's low-dim runs take the other algorithms' 30 x 100 steps at batch 256
instead, which cost what 1000 steps at 1024 cost and do learn it (see benchmarks/RESULTS.md, "The
lesson studies on recipe-2 data (issue 13)", CQL's quick schedule; docs/algorithms/cql.md). Image runs keep
batch 8 and take 10 x 100 steps."""


class TanhGaussianActor(nn.Module):
    """pi(a | s) = tanh(u), u ~ N(mu(s), sigma(s)); log-probabilities include the tanh Jacobian."""

    def __init__(
        self,
        encoder: nn.Module,
        enc_dim: int,
        layers: tuple[int, ...],
        action_dim: int,
        init_std: float,
        init_last_fc_weight: float,
        bf16: bool = False,
    ) -> None:
        super().__init__()
        self.bf16 = bf16
        self.encoder = encoder
        self.trunk = mlp(enc_dim, layers)
        self.out = nn.Linear(mlp_out_dim(enc_dim, layers), 2 * action_dim)
        nn.init.uniform_(self.out.weight, -init_last_fc_weight, init_last_fc_weight)
        nn.init.zeros_(self.out.bias)
        self.log_init_std = math.log(init_std)
        self.action_dim = action_dim

    def forward(self, obs: Mapping[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """Pre-tanh mean and std, each (B, A)."""
        x = self.encoder(obs)
        with torch.autocast(device_type=x.device.type, dtype=torch.bfloat16, enabled=self.bf16):
            h = self.trunk(x)
        mean, raw = self.out(h.float()).split(self.action_dim, dim=-1)
        std = (self.log_init_std + raw).clamp(-20.0, 2.0).exp()
        return mean, std

    @staticmethod
    def sample(mean: torch.Tensor, std: torch.Tensor, n: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterized actions and their log-probabilities: (B, A), (B) or (B, n, A), (B, n)."""
        if n is not None:
            mean, std = mean.unsqueeze(1).expand(-1, n, -1), std.unsqueeze(1).expand(-1, n, -1)
        u = mean + std * torch.randn_like(mean)
        return torch.tanh(u), TanhGaussianActor.log_prob_pre_tanh(mean, std, u)

    @staticmethod
    def log_prob_pre_tanh(mean: torch.Tensor, std: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        normal = -0.5 * ((u - mean) / std) ** 2 - std.log() - 0.5 * math.log(2 * math.pi)
        # log |d tanh(u) / du| = log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)), numerically stable
        jac = 2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))
        return (normal - jac).sum(-1)

    @staticmethod
    def log_prob(mean: torch.Tensor, std: torch.Tensor, actions: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
        """Log-probability of given actions in (-1, 1) (BC start steps)."""
        u = torch.atanh(actions.clamp(-1.0 + eps, 1.0 - eps))
        return TanhGaussianActor.log_prob_pre_tanh(mean, std, u)


class LogScalar(nn.Module):
    """A learned log-weight (entropy temperature, Lagrange multiplier) kept in `nets` for checkpoints."""

    def __init__(self, init: float = 0.0) -> None:
        super().__init__()
        self.value = nn.Parameter(torch.tensor(float(init)))

    def forward(self) -> torch.Tensor:
        return self.value


@register_algo
class CQL(Algo):
    name = "cql"
    config_cls = CQLConfig
    presets = CQL_PRESETS
    needs_next_obs = True
    config: CQLConfig

    def build(self) -> None:
        cfg = self.config

        enc = self.make_encoder()
        self.nets["actor"] = TanhGaussianActor(
            enc, enc.out_dim, cfg.actor_layers, self.action_dim, cfg.init_std, cfg.init_last_fc_weight, bf16=self.bf16
        )
        self.nets["critic"] = CriticEnsemble.of_q_networks(
            self.make_encoder, self.action_dim, cfg.critic_layers, cfg.num_critics, self.bf16
        )
        self.nets["log_alpha"] = LogScalar(0.0)
        self.nets["log_alpha_prime"] = LogScalar(0.0)
        self.nets["step"] = StepCounter()
        self.optimizers["actor"] = adam(self.nets["actor"].parameters(), lr=cfg.actor_lr)
        self.optimizers["critic"] = adam(self.critic.online_parameters(), lr=cfg.critic_lr)
        self.optimizers["alpha"] = adam(self.nets["log_alpha"].parameters(), lr=cfg.actor_lr)
        if cfg.lagrange_threshold is not None:
            self.optimizers["alpha_prime"] = adam(self.nets["log_alpha_prime"].parameters(), lr=cfg.critic_lr)

    @property
    def actor(self) -> TanhGaussianActor:
        return cast(TanhGaussianActor, self.nets["actor"])

    @property
    def critic(self) -> CriticEnsemble:
        return cast(CriticEnsemble, self.nets["critic"])

    @property
    def steps_done(self) -> StepCounter:
        return cast(StepCounter, self.nets["step"])

    @property
    def target_entropy(self) -> float:
        t = self.config.target_entropy
        return -float(self.action_dim) if t is None else t

    # ----------------------------------------------------------------- losses
    def _actor_losses(self, obs: dict[str, torch.Tensor], actions: torch.Tensor) -> dict[str, torch.Tensor]:
        mean, std = self.actor(obs)
        new_actions, log_pi = TanhGaussianActor.sample(mean, std)
        alpha = self.nets["log_alpha"]().exp()
        alpha_loss = -(self.nets["log_alpha"]() * (log_pi + self.target_entropy).detach()).mean()
        if int(self.steps_done.count) < self.config.bc_start_steps:
            objective = TanhGaussianActor.log_prob(mean, std, actions)
        else:
            objective = self.critic(obs, new_actions).min(0).values
        actor_loss = (alpha.detach() * log_pi - objective).mean()
        return {
            "actor/loss": actor_loss,
            "actor/alpha_loss": alpha_loss,
            "actor/alpha": alpha.detach(),
            "actor/entropy": -log_pi.detach().mean(),
        }

    def _critic_losses(self, batch: Batch) -> dict[str, torch.Tensor]:
        cfg = self.config
        obs, next_obs = squeeze_time(batch.obs), squeeze_time(batch.next_obs)
        actions, rewards, dones = batch.actions[:, 0], batch.rewards[:, 0], batch.dones[:, 0]
        critic, actor = self.critic, self.actor
        b, n, a_dim = actions.shape[0], cfg.num_random_actions, self.action_dim

        with torch.no_grad():
            next_mean, next_std = actor(next_obs)
            next_a, next_logp = TanhGaussianActor.sample(next_mean, next_std)
            next_v = critic.target(next_obs, next_a).min(0).values
            if not cfg.deterministic_backup:
                next_v = next_v - self.nets["log_alpha"]().exp() * next_logp
            y = td_target(rewards, dones, next_v, cfg.discount)
            # importance-sampled proposals for log sum_a exp Q(s, a): uniform, pi(.|s), pi(.|s')
            mean, std = actor(obs)
            curr_a, curr_logp = TanhGaussianActor.sample(mean, std, n)
            nxt_a, nxt_logp = TanhGaussianActor.sample(next_mean, next_std, n)
            rand_a = torch.rand(b, n, a_dim, device=actions.device) * 2.0 - 1.0
            rand_logp = torch.full((b, n), a_dim * math.log(0.5), device=actions.device)
            proposals = torch.cat([rand_a, nxt_a, curr_a], dim=1)
            log_p = torch.cat([rand_logp, nxt_logp, curr_logp], dim=1)

        td_losses, gaps = [], []
        for q_net in cast(list[QNetwork], list(critic.critics)):
            feats = q_net.encode(obs)
            q_data = q_net.score(feats, actions)
            q_prop = q_net.score(feats, proposals)
            td_losses.append(F.mse_loss(q_data, y))
            gaps.append(cfg.min_q_weight * (torch.logsumexp(q_prop - log_p, dim=1).mean() - q_data.mean()))
        td = torch.stack(td_losses).sum()
        gap = torch.stack(gaps)
        if cfg.lagrange_threshold is None:
            alpha_prime = torch.tensor(cfg.cql_weight, device=actions.device)
        else:
            alpha_prime = self.nets["log_alpha_prime"]().exp().clamp(0.0, 1e6)
        # each critic: TD error + alpha' * conservative gap (the constant -alpha' * tau has no gradient here)
        critic_loss = td + (alpha_prime.detach() * gap).sum()
        out = {
            "critic/loss": critic_loss,
            "critic/td_loss": td.detach(),
            "critic/cql_gap": gap.mean().detach(),
            "critic/alpha_prime": alpha_prime.detach(),
            "critic/q_target": y.mean(),
        }
        if cfg.lagrange_threshold is not None:
            # gradient ascent on alpha' (descent on its negation); the gaps themselves are fixed here
            out["critic/alpha_prime_loss"] = -(alpha_prime * (gap.detach() - cfg.lagrange_threshold)).mean()
        return out

    def compute_losses(self, batch: Batch) -> dict[str, torch.Tensor]:
        losses = self._actor_losses(squeeze_time(batch.obs), batch.actions[:, 0])
        losses.update(self._critic_losses(batch))
        losses["loss"] = losses["critic/loss"] + losses["actor/loss"]
        return losses

    def train_step(self, batch: Batch) -> dict[str, float]:
        """Actor and temperature first, then critics and alpha', then the target critics (robomimic order)."""
        self.nets.train()
        info = self._actor_losses(squeeze_time(batch.obs), batch.actions[:, 0])
        optimizer_step(self.optimizers["alpha"], info["actor/alpha_loss"])
        optimizer_step(self.optimizers["actor"], info["actor/loss"])
        critic_info = self._critic_losses(batch)
        if "critic/alpha_prime_loss" in critic_info:
            optimizer_step(self.optimizers["alpha_prime"], critic_info["critic/alpha_prime_loss"])
        optimizer_step(self.optimizers["critic"], critic_info["critic/loss"])
        self.critic.soft_update(self.config.target_tau)
        self.steps_done.increment()
        info.update(critic_info)
        info["loss"] = info["critic/loss"] + info["actor/loss"]
        return {k: float(v.detach()) for k, v in info.items()}

    # ----------------------------------------------------------------- acting
    def reset(self, num_envs: int) -> None:
        pass

    @torch.no_grad()
    def act(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        self.eval_mode()
        mean, _ = self.actor(self.to_device(obs))
        return torch.tanh(mean)
