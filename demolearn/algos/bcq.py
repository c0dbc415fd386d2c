"""Batch-Constrained Q-learning (paper appendix C; Fujimoto et al. 2019, robomimic's variant).

A generative action model p_w(a | s) (a cVAE, or a GMM policy), twin critics Q_1, Q_2 with target
copies, and an optional perturbation actor xi(s, a) in [-Phi, Phi]. The critics regress onto

    y = r + gamma * (1 - done) * max_{a_i} [lambda * min_j Q'_j(s', a_i) + (1 - lambda) * max_j Q'_j(s', a_i)]
    a_i = a~_i + xi'(s', a~_i),  a~_i ~ p_w(. | s'),  i = 1..N_train

the actor (if used) maximizes Q_1(s, a~ + xi(s, a~)), and the policy samples N_test actions from
p_w, perturbs them and returns the one with the highest Q_1. One gradient step updates, in
order: the action sampler, the critics, the actor, then the target networks (Polyak, tau).

The parts (`BCQNetworks`) are written against generic "actions" so that IRIS reuses them with
subgoals in place of actions (`bounded=False`: no tanh / clipping to [-1, 1]).
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import Enum
from typing import cast

import torch
from torch import nn

from demolearn.algos.base import Algo, adam, optimizer_step, register_algo
from demolearn.algos.bc import MLPPolicy
from demolearn.algos.presets import ObsSpace, PresetRow, preset_table
from demolearn.data.sampler import Batch
from demolearn.envs.tasks import DatasetType
from demolearn.models.critics import (
    CriticEnsemble,
    QNetwork,
    Transition,
    mix_min_max,
    soft_update,
    td_target,
)
from demolearn.models.encoders import ObsEncoder
from demolearn.models.heads import HeadConfig, HeadKind
from demolearn.models.mlp import mlp
from demolearn.models.vae import ConditionalVAE, PriorKind, VAEConfig


class ActionSamplerKind(str, Enum):
    """The generative model p_w(a | s) of dataset actions."""

    VAE = "vae"
    """Conditional VAE (the original BCQ and the paper's default)."""
    GMM = "gmm"
    """A GMM policy head, trained by maximum likelihood like BC (the paper's `BCQ (BC param)`)."""


def bcq_vae_config() -> VAEConfig:
    """The paper's BCQ action-sampler cVAE: latent 14, [300, 400] MLPs, KL 0.05, N(0, 1) prior."""
    return VAEConfig(
        latent_dim=14,
        encoder_layers=(300, 400),
        decoder_layers=(300, 400),
        prior_layers=(300, 400),
        kl_weight=0.05,
        prior=PriorKind.STANDARD,
        prior_modes=10,
        prior_learn_weights=True,
        tanh_output=True,
    )


@dataclass
class BCQConfig:
    """BCQ hyperparameters (defaults: the paper's low-dim PH values)."""

    critic_lr: float = 1e-4
    """Adam learning rate of the critics (CLR)."""
    action_sampler_lr: float = 1e-4
    """Adam learning rate of the action sampler (ASLR)."""
    actor_lr: float = 1e-3
    """Adam learning rate of the perturbation actor (robomimic's default; not in the paper's tables)."""
    discount: float = 0.99
    """Discount factor gamma."""
    target_tau: float = 5e-4
    """Polyak rate of the target critics (and target actor)."""
    critic_layers: tuple[int, ...] = (300, 400)
    """Hidden widths of each Q-network MLP."""
    num_critics: int = 2
    """Q-networks in the ensemble."""
    ensemble_weight: float = 0.75
    """lambda: target = lambda * min_j Q'_j + (1 - lambda) * max_j Q'_j (BCQ's soft clipped double Q)."""
    num_action_samples: int = 10
    """N_train: sampled actions at s' the target maximizes over."""
    num_action_samples_rollout: int = 100
    """N_test: sampled actions per step the policy picks the best of."""
    action_sampler: ActionSamplerKind = ActionSamplerKind.VAE
    """vae (cVAE) or gmm (GMM policy head)."""
    vae: VAEConfig = field(default_factory=bcq_vae_config)
    """cVAE of actions given the encoded observation (action_sampler=vae)."""
    gmm_layers: tuple[int, ...] = (1024, 1024)
    """Hidden widths of the GMM sampler's MLP (action_sampler=gmm; BC's widths)."""
    gmm_head: HeadConfig = field(default_factory=HeadConfig)
    """GMM sampler head (action_sampler=gmm; 5 modes, low-noise sampling)."""
    use_actor: bool = False
    """Perturb sampled actions with the learned actor xi(s, a) (paper: MG only)."""
    actor_layers: tuple[int, ...] = (300, 400)
    """Hidden widths of the perturbation actor MLP."""
    perturbation_scale: float = 0.05
    """Phi: the actor's perturbations lie in [-Phi, Phi] per dimension."""

    def __post_init__(self) -> None:
        self.action_sampler = ActionSamplerKind(self.action_sampler)
        if not 0.0 <= self.discount < 1.0:
            raise ValueError(f"discount={self.discount}: use a value in [0, 1)")
        if not 0.0 < self.target_tau <= 1.0:
            raise ValueError(f"target_tau={self.target_tau}: use a value in (0, 1]")
        if not 0.0 <= self.ensemble_weight <= 1.0:
            raise ValueError(f"ensemble_weight={self.ensemble_weight}: use a value in [0, 1]")
        if self.num_critics < 1:
            raise ValueError(f"num_critics={self.num_critics}: use at least 1")
        if self.num_action_samples < 1 or self.num_action_samples_rollout < 1:
            raise ValueError("num_action_samples and num_action_samples_rollout: use at least 1")
        if self.action_sampler is ActionSamplerKind.GMM and self.gmm_head.kind is HeadKind.DETERMINISTIC:
            raise ValueError("gmm_head.kind=deterministic cannot sample actions: use gmm or gaussian")
        if self.perturbation_scale <= 0:
            raise ValueError(f"perturbation_scale={self.perturbation_scale}: use a positive value")


WIDE = (1024, 1024)
WIDE_VAE = {"encoder_layers": WIDE, "decoder_layers": WIDE, "prior_layers": WIDE}

BCQ_PRESETS = preset_table(
    PresetRow(ObsSpace.LOW_DIM, DatasetType.PH),
    PresetRow(
        ObsSpace.LOW_DIM,
        DatasetType.MH,
        algo={
            "critic_layers": WIDE,
            "actor_layers": WIDE,
            "vae": {**WIDE_VAE, "kl_weight": 0.5, "prior": PriorKind.GMM.value},
        },
    ),
    PresetRow(
        ObsSpace.LOW_DIM,
        DatasetType.MG,
        algo={
            "critic_lr": 1e-3,
            "action_sampler_lr": 1e-3,
            "use_actor": True,
            "target_tau": 5e-3,
            "vae": {"kl_weight": 0.5},
        },
    ),
    PresetRow(ObsSpace.IMAGE, DatasetType.PH, algo={"critic_lr": 1e-3, "vae": WIDE_VAE}),
    PresetRow(
        ObsSpace.IMAGE,
        DatasetType.MH,
        algo={"critic_layers": WIDE, "actor_layers": WIDE, "vae": {**WIDE_VAE, "prior": PriorKind.GMM.value}},
    ),
    PresetRow(
        ObsSpace.IMAGE,
        DatasetType.MG,
        algo={"critic_lr": 1e-3, "action_sampler_lr": 1e-3, "target_tau": 5e-3, "vae": {**WIDE_VAE, "kl_weight": 0.5}},
    ),
)


# --------------------------------------------------------------------------- parts
class VAEActionSampler(nn.Module):
    """p_w(a | s): the observation encoder's features condition a cVAE of actions."""

    def __init__(self, encoder: ObsEncoder, action_dim: int, cfg: VAEConfig) -> None:
        super().__init__()
        self.encoder = encoder
        self.vae = ConditionalVAE(action_dim, encoder.out_dim, cfg)

    def loss(self, obs: Mapping[str, torch.Tensor], actions: torch.Tensor) -> dict[str, torch.Tensor]:
        return self.vae.loss(actions, self.encoder(obs))

    def sample(self, obs: Mapping[str, torch.Tensor], n: int) -> torch.Tensor:
        """(B, n, A) draws."""
        return self.vae.sample(self.encoder(obs), n)


class GMMActionSampler(nn.Module):
    """p_w(a | s): a BC-style MLP policy with a GMM head (maximum likelihood)."""

    def __init__(self, policy: MLPPolicy) -> None:
        super().__init__()
        self.policy = policy

    def loss(self, obs: Mapping[str, torch.Tensor], actions: torch.Tensor) -> dict[str, torch.Tensor]:
        return {"loss": self.policy.head.loss(self.policy.features(obs), actions)}

    def sample(self, obs: Mapping[str, torch.Tensor], n: int) -> torch.Tensor:
        feats = self.policy.features(obs)
        return self.policy.head.act(feats.unsqueeze(1).expand(-1, n, -1))


class PerturbationActor(nn.Module):
    """xi(s, a) = Phi * tanh(MLP(enc(s), a)); returns a + xi (clipped to [-1, 1] when bounded)."""

    def __init__(
        self, encoder: ObsEncoder, action_dim: int, layers: tuple[int, ...], scale: float, bounded: bool
    ) -> None:
        super().__init__()
        self.encoder = encoder
        self.net = mlp(encoder.out_dim + action_dim, layers, action_dim)
        self.scale = scale
        self.bounded = bounded

    def forward(self, obs: Mapping[str, torch.Tensor], actions: torch.Tensor) -> torch.Tensor:
        feats = self.encoder(obs)
        if actions.dim() == feats.dim() + 1:
            feats = feats.unsqueeze(1).expand(-1, actions.shape[1], -1)
        out = actions + self.scale * torch.tanh(self.net(torch.cat([feats, actions], dim=-1)))
        return out.clamp(-1.0, 1.0) if self.bounded else out


class BCQNetworks(nn.Module):
    """Action sampler, critic ensemble (+ targets), optional perturbation actor (+ target).

    `obs` are observation dicts (B, ...) and actions flat (B, A); an encoder is made per network.
    """

    def __init__(
        self,
        cfg: BCQConfig,
        make_encoder: Callable[[], ObsEncoder],
        action_dim: int,
        bounded: bool = True,
        bf16: bool = False,
    ) -> None:
        super().__init__()
        self.cfg = cfg
        if cfg.action_sampler is ActionSamplerKind.VAE:
            vae_cfg = cfg.vae if bounded else dataclasses.replace(cfg.vae, tanh_output=False)
            self.action_sampler: VAEActionSampler | GMMActionSampler = VAEActionSampler(
                make_encoder(), action_dim, vae_cfg
            )
        else:
            enc = make_encoder()
            self.action_sampler = GMMActionSampler(
                MLPPolicy(enc, enc.out_dim, cfg.gmm_layers, action_dim, cfg.gmm_head, bf16=bf16)
            )

        self.critic = CriticEnsemble.of_q_networks(make_encoder, action_dim, cfg.critic_layers, cfg.num_critics, bf16)
        self.actor: PerturbationActor | None = None
        self.actor_target: PerturbationActor | None = None
        if cfg.use_actor:
            self.actor = PerturbationActor(
                make_encoder(), action_dim, cfg.actor_layers, cfg.perturbation_scale, bounded
            )
            self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)

    @property
    def q1(self) -> QNetwork:
        """The first critic: it scores candidates at test time and trains the actor (robomimic)."""
        return cast(QNetwork, self.critic.critics[0])

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        cfg = self.cfg
        opts: dict[str, torch.optim.Optimizer] = {
            "action_sampler": adam(self.action_sampler.parameters(), lr=cfg.action_sampler_lr),
            "critic": adam(self.critic.online_parameters(), lr=cfg.critic_lr),
        }
        if self.actor is not None:
            opts["actor"] = adam(self.actor.parameters(), lr=cfg.actor_lr)
        return opts

    def train(self, mode: bool = True) -> BCQNetworks:
        super().train(mode)
        if self.actor_target is not None:
            self.actor_target.eval()
        return self

    # ------------------------------------------------------------------ candidates and values
    @torch.no_grad()
    def candidates(self, obs: Mapping[str, torch.Tensor], n: int, target: bool = False) -> torch.Tensor:
        """n sampled (and perturbed) actions per state: (B, n, A)."""
        acts = self.action_sampler.sample(obs, n)
        actor = self.actor_target if target else self.actor
        return actor(obs, acts) if actor is not None else acts

    @torch.no_grad()
    def best(self, obs: Mapping[str, torch.Tensor], n: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The highest-Q_1 of n candidates per state: actions (B, A) and their values (B,)."""
        cands = self.candidates(obs, n)
        values = self.q1(obs, cands)  # (B, n)
        idx = values.argmax(dim=1)
        rows = torch.arange(cands.shape[0], device=cands.device)
        return cands[rows, idx], values[rows, idx]

    @torch.no_grad()
    def target_value(self, next_obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """max over N_train candidates at s' of the lambda-mixed target ensemble: (B,)."""
        cands = self.candidates(next_obs, self.cfg.num_action_samples, target=True)
        qs = self.critic.target(next_obs, cands)  # (n_critics, B, N)
        return mix_min_max(qs, self.cfg.ensemble_weight).max(dim=1).values

    # ------------------------------------------------------------------ losses
    def sampler_losses(self, obs: Mapping[str, torch.Tensor], actions: torch.Tensor) -> dict[str, torch.Tensor]:
        out = self.action_sampler.loss(obs, actions)
        return {f"action_sampler/{k}": v for k, v in out.items()}

    def critic_losses(self, tr: Transition, discount: float) -> dict[str, torch.Tensor]:
        """Sum over critics of the mean squared TD error against one shared target."""
        y = td_target(tr.rewards, tr.dones, self.target_value(tr.next_obs), discount)
        q = self.critic(tr.obs, tr.actions)  # (n_critics, B)
        loss = ((q - y.unsqueeze(0)) ** 2).mean(dim=1).sum()
        return {"critic/loss": loss, "critic/q_target": y.mean(), "critic/q": q.detach().mean()}

    def actor_losses(self, obs: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        assert self.actor is not None
        with torch.no_grad():
            sampled = self.action_sampler.sample(obs, 1)[:, 0]
        return {"actor/loss": -self.q1(obs, self.actor(obs, sampled)).mean()}

    def losses(self, tr: Transition, discount: float) -> dict[str, torch.Tensor]:
        """All losses without updates (validation); `loss` is their sum, as robomimic logs it."""
        out = self.sampler_losses(tr.obs, tr.actions)
        out.update(self.critic_losses(tr, discount))
        total = out["action_sampler/loss"] + out["critic/loss"]
        if self.actor is not None:
            out.update(self.actor_losses(tr.obs))
            total = total + out["actor/loss"]
        out["loss"] = total
        return out

    def update(
        self, opts: Mapping[str, torch.optim.Optimizer], tr: Transition, discount: float, tau: float
    ) -> dict[str, torch.Tensor]:
        """One gradient step: action sampler, critics (targets from the updated sampler), actor, targets."""
        out = self.sampler_losses(tr.obs, tr.actions)
        optimizer_step(opts["action_sampler"], out["action_sampler/loss"])
        out.update(self.critic_losses(tr, discount))
        optimizer_step(opts["critic"], out["critic/loss"])
        total = out["action_sampler/loss"] + out["critic/loss"]
        if self.actor is not None:
            out.update(self.actor_losses(tr.obs))
            optimizer_step(opts["actor"], out["actor/loss"])
            total = total + out["actor/loss"]
            assert self.actor_target is not None
            soft_update(self.actor_target, self.actor, tau)
        self.critic.soft_update(tau)
        out["loss"] = total
        return {k: v.detach() for k, v in out.items()}


# --------------------------------------------------------------------------- algorithm
@register_algo
class BCQ(Algo):
    name = "bcq"
    config_cls = BCQConfig
    presets = BCQ_PRESETS
    needs_next_obs = True
    config: BCQConfig

    def build(self) -> None:
        self.nets["bcq"] = BCQNetworks(self.config, self.make_encoder, self.action_dim, bounded=True, bf16=self.bf16)
        self.optimizers.update(self.bcq.optimizers())

    @property
    def bcq(self) -> BCQNetworks:
        return cast(BCQNetworks, self.nets["bcq"])

    @staticmethod
    def transition(batch: Batch) -> Transition:
        """The first step of each (length-1) sequence."""
        return Transition.first_step(batch)

    def compute_losses(self, batch: Batch) -> dict[str, torch.Tensor]:
        return self.bcq.losses(self.transition(batch), self.config.discount)

    def train_step(self, batch: Batch) -> dict[str, float]:
        self.nets.train()
        out = self.bcq.update(self.optimizers, self.transition(batch), self.config.discount, self.config.target_tau)
        return {k: float(v) for k, v in out.items()}

    def reset(self, num_envs: int) -> None:
        pass

    @torch.no_grad()
    def act(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        self.eval_mode()
        actions, _ = self.bcq.best(self.to_device(obs), self.config.num_action_samples_rollout)
        return actions
