"""Action heads: map features to actions (deterministic) or to an action distribution.

All means pass through tanh so actions live in [-1, 1] (paper appendix). The GMM head follows
the paper's appendix: softplus std with a floor, and at evaluation the "low-noise" trick, which
replaces every mode's std by 1e-4 and so amounts to picking a mode and returning its mean.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import torch
import torch.nn.functional as F
from torch import distributions as D
from torch import nn

from demolearn.models.gmm_nll import gmm_nll
from demolearn.models.linear import Linear


class HeadKind(str, Enum):
    """Closed set of action-head types."""

    DETERMINISTIC = "deterministic"
    GAUSSIAN = "gaussian"
    GMM = "gmm"


@dataclass
class HeadConfig:
    """Action head settings."""

    kind: HeadKind = HeadKind.GMM
    """deterministic (L2 loss), gaussian or gmm (negative log-likelihood)."""
    num_modes: int = 5
    """GMM mixture components."""
    min_std: float = 1e-4
    """Floor added to the softplus std."""
    low_noise_eval: bool = True
    """At evaluation, use std 1e-4 for every mode (the paper's default)."""
    eval_std: float = 1e-4
    """The std used by low-noise evaluation."""

    def __post_init__(self) -> None:
        self.kind = HeadKind(self.kind)
        if self.kind is HeadKind.GMM and self.num_modes < 1:
            raise ValueError(f"head.num_modes={self.num_modes}: a GMM needs at least 1 mode")
        if self.min_std < 0:
            raise ValueError(f"head.min_std={self.min_std}: must be >= 0")


_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def _normal_log_prob(x: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """Elementwise log N(x; mean, std)."""
    return -0.5 * ((x - mean) / std) ** 2 - torch.log(std) - _HALF_LOG_2PI


class ActionHead(nn.Module):
    """Features (..., F) to actions (..., A)."""

    def __init__(self, in_dim: int, action_dim: int, cfg: HeadConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.action_dim = action_dim
        k = cfg.num_modes if cfg.kind is HeadKind.GMM else 1
        self.k = k
        if cfg.kind is HeadKind.DETERMINISTIC:
            self.out = Linear(in_dim, action_dim)
        elif cfg.kind is HeadKind.GAUSSIAN:
            self.out = Linear(in_dim, 2 * action_dim)
        else:
            self.out = Linear(in_dim, k * (2 * action_dim + 1))

    def _gmm_params(self, raw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Mode means (..., K, A) in [-1, 1], stds (..., K, A) and mixture logits (..., K)."""
        shape, a = raw.shape[:-1], self.action_dim
        means, std_raw, logits = raw.split([self.k * a, self.k * a, self.k], dim=-1)
        means = torch.tanh(means.reshape(*shape, self.k, a))
        return means, F.softplus(std_raw.reshape(*shape, self.k, a)) + self.cfg.min_std, logits

    def distribution(self, features: torch.Tensor, *, low_noise: bool = False) -> D.Distribution:
        """The action distribution (GMM or Gaussian); not defined for the deterministic head."""
        cfg, a = self.cfg, self.action_dim
        raw = self.out(features)
        if cfg.kind is HeadKind.DETERMINISTIC:
            raise TypeError("a deterministic head has no distribution")
        if cfg.kind is HeadKind.GAUSSIAN:
            mean, std_raw = raw.split(a, dim=-1)
            std = F.softplus(std_raw) + cfg.min_std
            if low_noise:
                std = torch.full_like(std, cfg.eval_std)
            return D.Independent(D.Normal(torch.tanh(mean), std), 1)
        means, std, logits = self._gmm_params(raw)
        if low_noise:
            std = torch.full_like(std, cfg.eval_std)
        comp = D.Independent(D.Normal(means, std), 1)
        return D.MixtureSameFamily(D.Categorical(logits=logits), comp)

    def log_prob(self, features: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """log pi(a | features), written out (the same value as `distribution(...).log_prob`).

        For the GMM: logsumexp_k [log softmax(logits)_k + sum_d log N(a_d; mu_kd, s_kd)]. Written as
        a few fused tensor ops instead of torch.distributions' objects, which validate arguments
        and build a mixture on every call: the training loss runs this every step.
        """
        cfg, a = self.cfg, self.action_dim
        raw = self.out(features)
        if cfg.kind is HeadKind.DETERMINISTIC:
            raise TypeError("a deterministic head has no likelihood")
        if cfg.kind is HeadKind.GAUSSIAN:
            mean_raw, std_raw = raw.split(a, dim=-1)
            return _normal_log_prob(actions, torch.tanh(mean_raw), F.softplus(std_raw) + cfg.min_std).sum(-1)
        means, std, logits = self._gmm_params(raw)
        per_mode = _normal_log_prob(actions.unsqueeze(-2), means, std).sum(-1)
        return torch.logsumexp(F.log_softmax(logits, dim=-1) + per_mode, dim=-1)

    def loss(self, features: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Mean negative log-likelihood (L2 for the deterministic head) over all leading dims.
        The GMM's is one autograd node with its gradient written out (`models.gmm_nll`), for
        dataset actions (no gradient to them); actions that need one go through `log_prob`."""
        if self.cfg.kind is HeadKind.DETERMINISTIC:
            per = ((torch.tanh(self.out(features)) - actions) ** 2).sum(-1)
        elif self.cfg.kind is HeadKind.GMM and not actions.requires_grad:
            return gmm_nll(self.out(features), actions, self.k, self.cfg.min_std)
        else:
            per = -self.log_prob(features, actions)
        return per.mean()

    @torch.no_grad()
    def act(self, features: torch.Tensor, *, sample: bool = True) -> torch.Tensor:
        if self.cfg.kind is HeadKind.DETERMINISTIC:
            return torch.tanh(self.out(features))
        if not sample:
            return self.distribution(features, low_noise=self.cfg.low_noise_eval).mean
        return self._sample(self.out(features))

    def _sample(self, raw: torch.Tensor) -> torch.Tensor:
        """`distribution(...).sample()` without building the distribution objects (their
        argument checks were most of a rollout step's head): the same random draws in the same
        order as torch.distributions makes them (the mixture's `torch.multinomial` over its
        normalized probabilities, then `torch.normal` for every mode), so a generator state gives
        the same action to the bit (`tests/models/test_heads.py`)."""
        cfg, a = self.cfg, self.action_dim
        if cfg.kind is HeadKind.GAUSSIAN:
            mean_raw, std_raw = raw.split(a, dim=-1)
            std = F.softplus(std_raw) + cfg.min_std
            if cfg.low_noise_eval:
                std = torch.full_like(std, cfg.eval_std)
            return torch.normal(torch.tanh(mean_raw), std)
        means, std, logits = self._gmm_params(raw)
        if cfg.low_noise_eval:
            std = torch.full_like(std, cfg.eval_std)
        probs = F.softmax(logits - logits.logsumexp(dim=-1, keepdim=True), dim=-1)  # Categorical(logits=)
        mode = torch.multinomial(probs.reshape(-1, self.k), 1, True).T.reshape(probs.shape[:-1])
        draws = torch.normal(means, std)  # every mode, as MixtureSameFamily.sample draws them
        index = mode.reshape(*mode.shape, 1, 1).expand(*mode.shape, 1, a)
        return torch.gather(draws, -2, index).squeeze(-2)
