"""Hierarchical behavioral cloning (paper appendix C: HBC; Mandlekar et al. 2020).

Both levels train on the same batch of length-T sequences s_t .. s_{t+T-1}, a_t .. a_{t+T-1},
whose subgoal is g = s_{t+T}: the observation reached after the sequence's last action
(the sampler's `goal_obs` with `goal_offset = T`; robomimic's `next_obs[:, -1]`).

* planner pi^H(g | s_t): a cVAE (`models/vae.py`) of the encoded subgoal given the encoded s_t,
  loss = MSE(g_hat, g) + beta * KL(q(z | g, s_t) || p(z | s_t)), with a learned GMM prior;
* actor pi^L(a | s, g): BC-RNN (`bc_rnn.RNNPolicy`) with g concatenated to every step's input,
  loss = the head's loss of a_t .. a_{t+T-1} given (s_t .. s_{t+T-1}, g).

Subgoals live in the encoder's space: the normalized, concatenated low-dim observation.
At test time every `subgoal_update_interval` steps each env's planner samples a new subgoal
(`plan` = `choose_subgoal(obs, sample_subgoals(obs, num_subgoal_samples))`) and the actor is
unrolled with it. IRIS overrides `num_subgoal_samples` and `choose_subgoal` to pick the
candidate its value function rates highest.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import cast

import torch
from torch import nn

from demolearn.algos.base import Algo, adam, register_algo
from demolearn.algos.bc_rnn import BCRNNConfig, RNNPolicy, RolloutMemory
from demolearn.algos.presets import ObsSpace, PresetRow, preset_table
from demolearn.data.arrays import Modality
from demolearn.data.sampler import Batch
from demolearn.envs.tasks import DatasetType
from demolearn.errors import DemolearnError
from demolearn.models.encoders import ObsEncoder
from demolearn.models.heads import HeadConfig, HeadKind
from demolearn.models.vae import ConditionalVAE, VAEConfig


@dataclass
class PlannerConfig:
    """The subgoal cVAE and its optimizer (defaults: the paper's HBC table)."""

    lr: float = 1e-3
    """Adam learning rate of the planner ("Planner LR")."""
    weight_decay: float = 0.0
    """Adam L2 weight decay."""
    vae: VAEConfig = field(default_factory=VAEConfig)
    """cVAE: latent 16, [1024, 1024] MLPs, KL weight 5e-4, learned 10-mode GMM prior."""


def default_actor() -> BCRNNConfig:
    """The paper's HBC actor: BC-RNN with LR 1e-3, a 400-unit LSTM, no MLP, a unimodal head."""
    return BCRNNConfig(lr=1e-3, head=HeadConfig(kind=HeadKind.DETERMINISTIC))


@dataclass
class HBCConfig:
    """HBC hyperparameters (defaults: the paper's low-dim PH values).

    The subgoal horizon T is `actor.seq_length` (one value, so `--set algo_config.actor.seq_length=20`
    changes the actor's sequences and the planner's target together); `subgoal_horizon` reads it.
    """

    subgoal_update_interval: int = 10
    """Test time: the planner picks a new subgoal every this many steps."""
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    """High-level policy: the subgoal cVAE."""
    actor: BCRNNConfig = field(default_factory=default_actor)
    """Low-level policy: goal-conditioned BC-RNN; its seq_length is the subgoal horizon T."""

    def __post_init__(self) -> None:
        if self.subgoal_update_interval < 1:
            raise ValueError(f"subgoal_update_interval={self.subgoal_update_interval}: must be >= 1")

    @property
    def subgoal_horizon(self) -> int:
        """T: the subgoal is the observation T steps after the sequence start (= actor.seq_length)."""
        return self.actor.seq_length


HBC_PRESETS = preset_table(
    PresetRow(ObsSpace.LOW_DIM),
    PresetRow(ObsSpace.LOW_DIM, DatasetType.MG, algo={"actor": {"rnn_hidden": 100, "actor_layers": [1024, 1024]}}),
)
"""Paper table "HBC Hyperparameters - Low Dim"; no image presets (the paper trains HBC on low-dim only)."""


class SubgoalPlanner(nn.Module):
    """pi^H: a cVAE of the encoded observation T steps ahead given the encoded current one."""

    def __init__(self, encoder: ObsEncoder, cfg: VAEConfig) -> None:
        super().__init__()
        self.encoder = encoder
        self.subgoal_dim = encoder.out_dim
        self.vae = ConditionalVAE(self.subgoal_dim, encoder.out_dim, cfg)

    def embed(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Observations (B, ...) to points of the subgoal space (B, D)."""
        return self.encoder(obs)

    def loss(self, obs: Mapping[str, torch.Tensor], goal_obs: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return self.vae.loss(self.embed(goal_obs).detach(), self.embed(obs))

    def sample(self, obs: Mapping[str, torch.Tensor], n: int) -> torch.Tensor:
        """n subgoals per observation: (B, n, D)."""
        return self.vae.sample(self.embed(obs), n)

    def to_obs(self, subgoal: torch.Tensor) -> dict[str, torch.Tensor]:
        """Subgoal vectors (..., D) back to raw-scale observation dicts (..., *shape) (undo normalization)."""
        out, start = {}, 0
        for spec in self.encoder.specs:
            dim = 1
            for d in spec.shape:
                dim *= d
            part = subgoal[..., start : start + dim]
            start += dim
            mean = getattr(self.encoder, f"mean_{spec.key}")
            std = getattr(self.encoder, f"std_{spec.key}")
            out[spec.key] = (part * std + mean).reshape(*subgoal.shape[:-1], *spec.shape)
        return out


@register_algo
class HBC(Algo):
    name = "hbc"
    config_cls = HBCConfig
    presets = HBC_PRESETS
    config: HBCConfig

    @property
    def seq_length(self) -> int:
        return self.config.subgoal_horizon

    @property
    def goal_offset(self) -> int | None:
        return self.config.subgoal_horizon

    # ------------------------------------------------------------------ networks
    def build(self) -> None:
        images = [s.key for s in self.obs_specs if s.modality is not Modality.LOW_DIM]
        if images:
            raise DemolearnError(
                f"HBC predicts low-dim subgoal observations and cannot use image keys {images}",
                "train HBC on low-dim observations only (as the paper does), e.g. drop obs.rgb",
                key="obs.rgb",
            )
        cfg = self.config
        planner = SubgoalPlanner(self.make_encoder(), cfg.planner.vae)
        enc = self.make_encoder()
        actor = RNNPolicy(enc, enc.out_dim, cfg.actor, self.action_dim, extra_in=planner.subgoal_dim, bf16=self.bf16)
        self.nets["planner"] = planner
        self.nets["actor"] = actor
        self.optimizers["planner"] = adam(
            planner.parameters(), lr=cfg.planner.lr, weight_decay=cfg.planner.weight_decay
        )
        self.optimizers["actor"] = adam(actor.parameters(), lr=cfg.actor.lr, weight_decay=cfg.actor.weight_decay)
        self._memory: RolloutMemory | None = None
        self._subgoals = torch.zeros(0, planner.subgoal_dim, device=self.device)

    @property
    def planner(self) -> SubgoalPlanner:
        return cast(SubgoalPlanner, self.nets["planner"])

    @property
    def actor(self) -> RNNPolicy:
        return cast(RNNPolicy, self.nets["actor"])

    # ------------------------------------------------------------------ losses
    def planner_losses(self, batch: Batch) -> dict[str, torch.Tensor]:
        """cVAE losses of s_{t+T} given s_t: `loss`, `reconstruction`, `kl`."""
        first = {k: v[:, 0] for k, v in batch.obs.items()}
        return self.planner.loss(first, batch.goal_obs)

    def actor_loss(self, batch: Batch) -> torch.Tensor:
        """Head loss of the sequence's actions given its observations and the subgoal s_{t+T}."""
        goal = self.planner.embed(batch.goal_obs).detach()
        extra = goal.unsqueeze(1).expand(-1, batch.actions.shape[1], -1)
        feats, _ = self.actor.features(batch.obs, extra=extra)
        return self.actor.head.loss(feats, batch.actions)

    def compute_losses(self, batch: Batch) -> dict[str, torch.Tensor]:
        planner = self.planner_losses(batch)
        actor = self.actor_loss(batch)
        return {
            "loss": planner["loss"] + actor,
            "planner_loss": planner["loss"],
            "planner_reconstruction": planner["reconstruction"],
            "planner_kl": planner["kl"],
            "actor_loss": actor,
        }

    def train_step(self, batch: Batch) -> dict[str, float]:
        """One step of each optimizer. The planner and actor share no parameters (the subgoal target
        is detached), so one backward of the summed loss gives each the gradient of its own loss."""
        self.nets.train()
        losses = self.compute_losses(batch)
        for opt in self.optimizers.values():
            opt.zero_grad(set_to_none=True)
        losses["loss"].backward()
        for opt in self.optimizers.values():
            opt.step()
        return {k: float(v.detach()) for k, v in losses.items()}

    # ------------------------------------------------------------------ subgoal selection (IRIS hooks)
    @property
    def num_subgoal_samples(self) -> int:
        """Candidates drawn per replanning (HBC: 1; IRIS: its N)."""
        return 1

    def sample_subgoals(self, obs: Mapping[str, torch.Tensor], n: int) -> torch.Tensor:
        """n candidate subgoals per env from the planner: (B, n, D) in the encoded space."""
        return self.planner.sample(obs, n)

    def choose_subgoal(self, obs: Mapping[str, torch.Tensor], candidates: torch.Tensor) -> torch.Tensor:
        """Pick one of the (B, n, D) candidates per env: (B, D). HBC takes its single sample."""
        return candidates[:, 0]

    @torch.no_grad()
    def plan(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """New subgoals (B, D) for the given envs' observations."""
        obs = self.to_device(obs)
        return self.choose_subgoal(obs, self.sample_subgoals(obs, self.num_subgoal_samples))

    @property
    def current_subgoals(self) -> torch.Tensor:
        """The subgoal each env is pursuing (N, D), encoded; `planner.to_obs` gives raw observations."""
        return self._subgoals.clone()

    # ------------------------------------------------------------------ rollouts
    def reset(self, num_envs: int) -> None:
        cfg = self.config.actor
        self._memory = RolloutMemory(cfg.rnn_layers, cfg.rnn_hidden, num_envs, cfg.rnn_horizon, self.device)
        self._subgoals = torch.zeros(num_envs, self.planner.subgoal_dim, device=self.device)

    def reset_env(self, index: int) -> None:
        """Env `index` restarts: its LSTM state is cleared and it replans at its next step."""
        assert self._memory is not None, "call reset(num_envs) first"
        self._memory.clear(index)

    @torch.no_grad()
    def act(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """One step for every env: replan where due, then step the actor with each env's subgoal."""
        self.eval_mode()
        obs = self.to_device(obs)
        n = next(iter(obs.values())).shape[0]
        if self._memory is None or self._memory.num_envs != n:
            self.reset(n)
        assert self._memory is not None
        due = self._memory.due(self.config.subgoal_update_interval).to(self.device)
        if due.numel():
            self._subgoals[due] = self.plan({k: v[due] for k, v in obs.items()})
        seq = {k: v.unsqueeze(1) for k, v in obs.items()}
        feats, self._memory.state = self.actor.step(seq, self._memory.advance(), extra=self._subgoals.unsqueeze(1))
        return self.actor.head.act(feats[:, 0])
