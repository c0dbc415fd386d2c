"""The GMM head's training loss, the mean negative log-likelihood, as one autograd node.

`gmm_nll(raw, actions, num_modes, min_std)` is `-ActionHead.log_prob(...).mean()` of a GMM head
(tanh means, softplus stds plus a floor, mixture logits: the layout `ActionHead._gmm_params`
reads from the head's raw output) with the gradient written out by hand. Autograd through the
written-out likelihood records ~25 nodes and runs ~35 small backward kernels for it every
training step; here the backward is ten element-wise products over the same (..., K, A)
tensors. With r the softplus input, mu = tanh(m), s = softplus(r) + min_std, z = (a - mu) / s,
per-mode log-likelihood L_k = sum_d (-z^2 / 2 - log s) - A log(2 pi) / 2, pi = softmax(logits),
responsibilities w = softmax(log pi + L) and loss = -mean(logsumexp(log pi + L)) over N rows:

    d loss / d logits_k = (pi_k - w_k) / N
    d loss / d m_kd     = -(w_k / N) * (z / s) * (1 - mu^2)
    d loss / d r_kd     = -(w_k / N) * ((z^2 - 1) / s) * sigmoid(r)

`tests/models/test_gmm_nll.py` checks value and gradient against autograd through `log_prob`.
"""

from __future__ import annotations

import math
from typing import Any

import torch
import torch.nn.functional as F

_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


class _GMMNLL(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, raw: torch.Tensor, actions: torch.Tensor, k: int, min_std: float) -> torch.Tensor:
        a = actions.shape[-1]
        shape = raw.shape[:-1]
        m, r, logits = raw.split([k * a, k * a, k], dim=-1)
        mu = torch.tanh(m.reshape(*shape, k, a))
        r = r.reshape(*shape, k, a)
        s = F.softplus(r) + min_std
        z = (actions.unsqueeze(-2) - mu) / s
        per_mode = (-0.5 * z.square() - s.log()).sum(-1) - a * _HALF_LOG_2PI
        log_pi = F.log_softmax(logits, dim=-1)
        joint = log_pi + per_mode
        lse = torch.logsumexp(joint, dim=-1)
        w = torch.exp(joint - lse.unsqueeze(-1))
        ctx.save_for_backward(mu, r, s, z, log_pi, w)
        ctx.rows = lse.numel()
        return -lse.mean()

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        mu, r, s, z, log_pi, w = ctx.saved_tensors
        c = grad / ctx.rows
        d_logits = (log_pi.exp() - w) * c
        d_mode = (w * -c).unsqueeze(-1) / s  # d loss / d L_k, over s
        d_m = d_mode * z * (1.0 - mu.square())
        d_r = d_mode * (z.square() - 1.0) * torch.sigmoid(r)
        shape = d_logits.shape[:-1]
        d_raw = torch.cat([d_m.reshape(*shape, -1), d_r.reshape(*shape, -1), d_logits], dim=-1)
        return d_raw, None, None, None


def gmm_nll(raw: torch.Tensor, actions: torch.Tensor, num_modes: int, min_std: float) -> torch.Tensor:
    """Mean over all leading dims of -log GMM(actions | raw); actions get no gradient."""
    return _GMMNLL.apply(raw, actions.detach(), num_modes, min_std)
