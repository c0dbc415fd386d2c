"""A 1-D temporal U-Net that predicts the noise of an action chunk, FiLM-conditioned (Chi et al. 2023).

Input: a noisy action sequence x of shape (B, T, A), the diffusion step k (B,), and a global
condition c (B, C) (the encoded observation history). The step k is embedded sinusoidally and
passed through an MLP; the condition of every residual block is g = [emb(k), c]. Each block is

    h   = Mish(GroupNorm(Conv1d(x)))
    h   = gamma(g) * h + beta(g)                  (FiLM: a per-channel scale and shift from g)
    out = Mish(GroupNorm(Conv1d(h))) + Conv1x1(x)

with channels over the action dimension and convolution over time. The encoder runs two blocks
per level at widths `down_dims`, halving T between levels (stride-2 conv); two blocks at the
bottom; the decoder mirrors it, each level taking the encoder output of the level below as its
skip input (the reference's wiring: the deepest level's output meets the bottom blocks' output,
the first level's output is not used), then doubles T with a transposed conv; a final conv block
maps back to A channels. T must be divisible by 2^(len(down_dims) - 1).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from itertools import pairwise
from typing import cast

import torch
from torch import nn


class SinusoidalEmbedding(nn.Module):
    """Diffusion step k (B,) -> (B, dim): [sin(k w_i), cos(k w_i)], w_i = 10000^(-i / (dim/2 - 1))."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        if dim < 4 or dim % 2:
            raise ValueError(f"step embedding size {dim}: use an even number >= 4")
        half = dim // 2
        freqs = torch.exp(torch.arange(half, dtype=torch.float32) * (-math.log(10000.0) / (half - 1)))
        self.freqs: torch.Tensor
        self.register_buffer("freqs", freqs, persistent=False)

    def forward(self, k: torch.Tensor) -> torch.Tensor:
        angles = k.float()[:, None] * self.freqs[None, :]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


def conv_block(c_in: int, c_out: int, kernel: int, groups: int) -> nn.Sequential:
    """Conv1d (same length) -> GroupNorm -> Mish."""
    return nn.Sequential(nn.Conv1d(c_in, c_out, kernel, padding=kernel // 2), nn.GroupNorm(groups, c_out), nn.Mish())


class FiLMResidualBlock(nn.Module):
    """Two conv blocks, FiLM-modulated by the condition between them, plus a residual path."""

    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel: int, groups: int) -> None:
        super().__init__()
        self.first = conv_block(c_in, c_out, kernel, groups)
        self.second = conv_block(c_out, c_out, kernel, groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out))
        self.residual = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:  # x (B, C_in, T), cond (B, D)
        scale, shift = self.film(cond).unsqueeze(-1).chunk(2, dim=1)
        return self.second(scale * self.first(x) + shift) + self.residual(x)


class ConditionalUNet1D(nn.Module):
    """eps_theta(x_k, k, c): (B, T, A) -> (B, T, A)."""

    def __init__(
        self,
        action_dim: int,
        cond_dim: int,
        down_dims: Sequence[int],
        step_embed_dim: int,
        kernel_size: int,
        n_groups: int,
    ) -> None:
        super().__init__()
        if not down_dims:
            raise ValueError("down_dims: give at least one U-Net level")
        if any(d % n_groups for d in down_dims):
            raise ValueError(f"down_dims {tuple(down_dims)}: every width must be divisible by n_groups={n_groups}")
        self.levels = len(down_dims)
        self.step_embedding = nn.Sequential(
            SinusoidalEmbedding(step_embed_dim),
            nn.Linear(step_embed_dim, 4 * step_embed_dim),
            nn.Mish(),
            nn.Linear(4 * step_embed_dim, step_embed_dim),
        )
        g = step_embed_dim + cond_dim
        widths = [action_dim, *down_dims]

        def block(c_in: int, c_out: int) -> FiLMResidualBlock:
            return FiLMResidualBlock(c_in, c_out, g, kernel_size, n_groups)

        self.down = nn.ModuleList()
        for i, (c_in, c_out) in enumerate(pairwise(widths)):
            last = i == len(down_dims) - 1
            self.down.append(
                nn.ModuleList(
                    [
                        block(c_in, c_out),
                        block(c_out, c_out),
                        nn.Conv1d(c_out, c_out, 3, stride=2, padding=1) if not last else nn.Identity(),
                    ]
                )
            )
        self.mid = nn.ModuleList([block(down_dims[-1], down_dims[-1]), block(down_dims[-1], down_dims[-1])])
        self.up = nn.ModuleList()
        for c_out, c_in in reversed(list(pairwise(down_dims))):
            # input: the level below (c_in) concatenated with this level's skip (c_in)
            self.up.append(
                nn.ModuleList(
                    [
                        block(2 * c_in, c_out),
                        block(c_out, c_out),
                        nn.ConvTranspose1d(c_out, c_out, 4, stride=2, padding=1),
                    ]
                )
            )
        self.final = nn.Sequential(
            conv_block(down_dims[0], down_dims[0], kernel_size, n_groups), nn.Conv1d(down_dims[0], action_dim, 1)
        )

    def forward(self, sample: torch.Tensor, k: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """sample (B, T, A), k (B,) or a scalar, cond (B, C) -> predicted noise (B, T, A)."""
        if sample.shape[1] % (2 ** (self.levels - 1)):
            raise ValueError(f"sequence length {sample.shape[1]} must be divisible by 2^{self.levels - 1}")
        k = torch.as_tensor(k, device=sample.device).reshape(-1).expand(sample.shape[0])
        g = torch.cat([self.step_embedding(k), cond], dim=-1)
        x = sample.transpose(1, 2)
        skips: list[torch.Tensor] = []
        for level in self.down:
            first, second, downsample = cast(nn.ModuleList, level)
            x = second(first(x, g), g)
            skips.append(x)
            x = downsample(x)
        for block in self.mid:
            x = block(x, g)
        for level in self.up:
            first, second, upsample = cast(nn.ModuleList, level)
            x = torch.cat([x, skips.pop()], dim=1)
            x = upsample(second(first(x, g), g))
        # skips[0], the first level's output, is left unused, as in the reference network
        return self.final(x).transpose(1, 2)
