"""Multi-layer perceptrons with ReLU activations (paper appendix, network architecture)."""

from __future__ import annotations

from collections.abc import Sequence

from torch import nn


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int | None = None) -> nn.Sequential:
    """Linear-ReLU stack; with `out_dim` a final linear layer without activation."""
    layers: list[nn.Module] = []
    dim = in_dim
    for width in hidden:
        layers += [nn.Linear(dim, width), nn.ReLU()]
        dim = width
    if out_dim is not None:
        layers.append(nn.Linear(dim, out_dim))
    return nn.Sequential(*layers)


def mlp_out_dim(in_dim: int, hidden: Sequence[int], out_dim: int | None = None) -> int:
    if out_dim is not None:
        return out_dim
    return hidden[-1] if hidden else in_dim
