"""A conditional VAE over flat vectors: p(x | c) = integral of p(x | z, c) p(z | c) dz.

Used by HBC's subgoal planner (x = a future observation, c = the current one), and meant for
BCQ's action sampler (x = an action) and IRIS's planner. Everything is a flat vector of shape
(B, dim); callers encode / normalize their observations first.

    encoder  q(z | x, c) = N(mu(x, c), diag sigma^2(x, c))
    decoder  x_hat(z, c)                                   (MSE reconstruction)
    prior    p(z | c)    = N(0, I)                        (PriorKind.STANDARD, closed-form KL)
                         = sum_k w_k(c) N(m_k(c), s_k^2(c))  (PriorKind.GMM, learned from c)

    loss = mean_elements (x_hat - x)^2 + kl_weight * mean_batch KL(q(z | x, c) || p(z | c))

The KL to a GMM prior has no closed form; as robomimic does, it is estimated with the one
reparameterized posterior sample z used for the reconstruction: log q(z | x, c) - log p(z | c).
The reconstruction is averaged over elements and the KL summed over latent dims (robomimic's
`reconstruction_sum_across_elements=False`), which is the scale the paper's KL weights assume.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import torch
import torch.nn.functional as F
from torch import nn

from demolearn.models.mlp import mlp

LOGVAR_MIN, LOGVAR_MAX = -8.0, 8.0
"""Log-variances of the posterior and the prior are clamped to this range (numerical safety)."""


class PriorKind(str, Enum):
    """The latent prior p(z | c)."""

    STANDARD = "standard"
    """N(0, I), independent of the condition."""
    GMM = "gmm"
    """A Gaussian mixture whose means, variances (and weights) an MLP predicts from c."""


@dataclass
class VAEConfig:
    """cVAE settings (defaults: the paper's HBC / IRIS planner, appendix table)."""

    latent_dim: int = 16
    """Size of z."""
    encoder_layers: tuple[int, ...] = (1024, 1024)
    """Hidden widths of the encoder MLP q(z | x, c)."""
    decoder_layers: tuple[int, ...] = (1024, 1024)
    """Hidden widths of the decoder MLP x_hat(z, c)."""
    prior_layers: tuple[int, ...] = (1024, 1024)
    """Hidden widths of the GMM prior MLP p(z | c) (unused by the standard prior)."""
    kl_weight: float = 5e-4
    """beta: weight of the KL term against the reconstruction loss."""
    prior: PriorKind = PriorKind.GMM
    """standard (N(0, I)) or gmm (learned, condition-dependent)."""
    prior_modes: int = 10
    """GMM prior components (robomimic's paper configs: 10)."""
    prior_learn_weights: bool = True
    """Learn the GMM mixture weights from c (else uniform weights)."""
    latent_clip: float | None = None
    """If set, clip prior samples to [-latent_clip, latent_clip] per dim when sampling."""
    tanh_output: bool = False
    """Squash decoder outputs to [-1, 1] (for actions; observations stay unsquashed)."""

    def __post_init__(self) -> None:
        self.prior = PriorKind(self.prior)
        if self.latent_dim < 1:
            raise ValueError(f"vae.latent_dim={self.latent_dim}: must be >= 1")
        if self.kl_weight < 0:
            raise ValueError(f"vae.kl_weight={self.kl_weight}: must be >= 0")
        if self.prior is PriorKind.GMM and self.prior_modes < 1:
            raise ValueError(f"vae.prior_modes={self.prior_modes}: a GMM prior needs at least 1 mode")
        if self.latent_clip is not None and self.latent_clip <= 0:
            raise ValueError(f"vae.latent_clip={self.latent_clip}: give a positive bound or None")


def log_normal(x: torch.Tensor, mean: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """log N(x; mean, diag exp(logvar)), summed over the last dim."""
    return -0.5 * (math.log(2 * math.pi) + logvar + (x - mean) ** 2 * torch.exp(-logvar)).sum(-1)


class ConditionalVAE(nn.Module):
    """cVAE of x (B, input_dim) given c (B, cond_dim).

    API: `loss(x, cond)` (also `forward`) -> {"loss", "reconstruction", "kl"} scalars;
    `sample(cond, n)` -> (B, n, input_dim) draws from p(x | c); `reconstruct(x, cond)` ->
    the decoding of the posterior mean; `encode` / `decode` / `prior_params` for the parts.
    """

    def __init__(self, input_dim: int, cond_dim: int, cfg: VAEConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.input_dim = input_dim
        self.cond_dim = cond_dim
        lat = cfg.latent_dim
        self.encoder = mlp(input_dim + cond_dim, cfg.encoder_layers, 2 * lat)
        self.decoder = mlp(lat + cond_dim, cfg.decoder_layers, input_dim)
        self.prior_net: nn.Module | None = None
        if cfg.prior is PriorKind.GMM:
            k = cfg.prior_modes
            self.prior_net = mlp(cond_dim, cfg.prior_layers, 2 * k * lat + (k if cfg.prior_learn_weights else 0))

    # ------------------------------------------------------------------ parts
    def encode(self, x: torch.Tensor, cond: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Posterior mean and log-variance, each (B, latent_dim)."""
        mean, logvar = self.encoder(torch.cat([x, cond], dim=-1)).chunk(2, dim=-1)
        return mean, logvar.clamp(LOGVAR_MIN, LOGVAR_MAX)

    def decode(self, z: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        out = self.decoder(torch.cat([z, cond], dim=-1))
        return torch.tanh(out) if self.cfg.tanh_output else out

    def prior_params(self, cond: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """GMM prior means and log-variances (B, K, L) and log-weights (B, K)."""
        if self.prior_net is None:
            raise TypeError("the standard N(0, I) prior has no learned parameters")
        k, lat = self.cfg.prior_modes, self.cfg.latent_dim
        raw = self.prior_net(cond)
        means = raw[..., : k * lat].reshape(*cond.shape[:-1], k, lat)
        logvars = raw[..., k * lat : 2 * k * lat].reshape(*cond.shape[:-1], k, lat).clamp(LOGVAR_MIN, LOGVAR_MAX)
        if self.cfg.prior_learn_weights:
            logw = F.log_softmax(raw[..., 2 * k * lat :], dim=-1)
        else:
            logw = torch.full((*cond.shape[:-1], k), -math.log(k), device=cond.device, dtype=raw.dtype)
        return means, logvars, logw

    def kl(self, mean: torch.Tensor, logvar: torch.Tensor, z: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """Per-sample KL(q(z | x, c) || p(z | c)), shape (B,): closed form or one-sample estimate."""
        if self.prior_net is None:
            return 0.5 * (mean**2 + logvar.exp() - 1.0 - logvar).sum(-1)
        means, logvars, logw = self.prior_params(cond)
        log_p = torch.logsumexp(logw + log_normal(z.unsqueeze(-2), means, logvars), dim=-1)
        return log_normal(z, mean, logvar) - log_p

    # ------------------------------------------------------------------ training
    def loss(self, x: torch.Tensor, cond: torch.Tensor) -> dict[str, torch.Tensor]:
        """Scalar losses: `loss` = `reconstruction` + kl_weight * `kl`."""
        mean, logvar = self.encode(x, cond)
        z = mean + torch.randn_like(mean) * torch.exp(0.5 * logvar)
        recon = F.mse_loss(self.decode(z, cond), x)
        kl = self.kl(mean, logvar, z, cond).mean()
        return {"loss": recon + self.cfg.kl_weight * kl, "reconstruction": recon, "kl": kl}

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> dict[str, torch.Tensor]:
        return self.loss(x, cond)

    # ------------------------------------------------------------------ inference
    def sample_latent(self, cond: torch.Tensor, n: int) -> torch.Tensor:
        """n prior draws per condition: (B, n, latent_dim)."""
        b, lat = cond.shape[0], self.cfg.latent_dim
        if self.prior_net is None:
            z = torch.randn(b, n, lat, device=cond.device, dtype=cond.dtype)
        else:
            means, logvars, logw = self.prior_params(cond)  # (B, K, L), (B, K)
            mode = torch.distributions.Categorical(logits=logw).sample((n,)).T  # (B, n)
            idx = mode.unsqueeze(-1).expand(b, n, lat)
            mu, lv = means.gather(1, idx), logvars.gather(1, idx)
            z = mu + torch.randn_like(mu) * torch.exp(0.5 * lv)
        if self.cfg.latent_clip is not None:
            z = z.clamp(-self.cfg.latent_clip, self.cfg.latent_clip)
        return z

    def sample(self, cond: torch.Tensor, n: int = 1) -> torch.Tensor:
        """n draws of x per condition: (B, n, input_dim) (prior sample, then decode)."""
        if n < 1:
            raise ValueError(f"sample: n={n} must be >= 1")
        z = self.sample_latent(cond, n)
        cond_rep = cond.unsqueeze(1).expand(-1, n, -1)
        return self.decode(z, cond_rep)

    def reconstruct(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """Decoding of the posterior mean (no sampling): (B, input_dim)."""
        mean, _ = self.encode(x, cond)
        return self.decode(mean, cond)
