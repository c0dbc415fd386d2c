"""Multi-layer perceptrons with ReLU activations (paper appendix, network architecture).

The layers are `models.linear.Linear` (`nn.Linear` with its fp32 CPU products on oneDNN); each
Linear-ReLU pair runs as one oneDNN product with the ReLU fused in (`onednn_linear(relu=True)`).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from demolearn.models.linear import Linear, onednn_linear


def _hooked(m: nn.Module) -> bool:
    return bool(m._forward_hooks or m._forward_pre_hooks)


class MLP(nn.Sequential):
    """`nn.Sequential` of Linear and ReLU layers (the same modules and state dict keys) whose
    forward runs each Linear followed by a ReLU as one fused product. A pair with forward hooks
    on either module (or any global module hook) runs module by module, so the hooks still see
    their calls."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        mods = list(self)
        no_global = not (nn.modules.module._global_forward_hooks or nn.modules.module._global_forward_pre_hooks)
        i = 0
        while i < len(mods):
            m = mods[i]
            if (
                no_global
                and isinstance(m, Linear)
                and i + 1 < len(mods)
                and type(mods[i + 1]) is nn.ReLU
                and not (_hooked(m) or _hooked(mods[i + 1]))
            ):
                x = onednn_linear(x, m.weight, m.bias, relu=True)
                i += 2
            else:
                x = m(x)
                i += 1
        return x


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int | None = None) -> MLP:
    """Linear-ReLU stack; with `out_dim` a final linear layer without activation."""
    layers: list[nn.Module] = []
    dim = in_dim
    for width in hidden:
        layers += [Linear(dim, width), nn.ReLU()]
        dim = width
    if out_dim is not None:
        layers.append(Linear(dim, out_dim))
    return MLP(*layers)


def mlp_out_dim(in_dim: int, hidden: Sequence[int], out_dim: int | None = None) -> int:
    if out_dim is not None:
        return out_dim
    return hidden[-1] if hidden else in_dim
