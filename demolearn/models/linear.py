"""`Linear`: `nn.Linear` whose fp32 products run on oneDNN instead of MKL on a CPU.

The same layer (same parameters, names and state dict, the same y = x W^T + b), with its
forward and backward products routed to oneDNN's fp32 GEMM when the input is an fp32 CPU tensor
outside autocast. Why: torch's CPU fp32 products go to MKL, which on AMD CPUs runs a code path
that leaves AVX-512 unused; oneDNN picks its kernels from the CPU's flags. On the 2-core AMD
EPYC (Zen 5, family 26) of issue 28, BC's products (batch 100, widths 1024) ran about 2x faster
on oneDNN. Everywhere else (CUDA, bf16 autocast, float64, a torch build without oneDNN) the layer
is `nn.Linear` unchanged. The results equal `F.linear`'s within float rounding (the products sum
in another order); `tests/models/test_linear.py` checks values and gradients.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn
from torch.nn import functional as F


def _onednn_available() -> bool:
    try:
        probe = torch.ones(1, 1)
        torch.ops.mkldnn._linear_pointwise(probe, probe, None, "none", [], "")
    except (RuntimeError, AttributeError):  # a build without oneDNN
        return False
    return True


ONEDNN = _onednn_available()

MIN_ROWS = 16
"""Fewer input rows than this (a rollout's one or two envs) stay on `F.linear`: measured on the
same CPU, oneDNN took 83 / 174 us against MKL's 71 / 130 us for 1 / 2 rows at width 1024, and
1.2 against 2.6 ms for 100 rows."""


def _mm_t(a: torch.Tensor, b: torch.Tensor, bias: torch.Tensor | None = None, post: str = "none") -> torch.Tensor:
    """a @ b^T (+ bias), then `post` ("none" or "relu", oneDNN's fused post-op), on oneDNN, for
    2-D fp32 a (M, K) and b (N, K), either of them a transposed view (oneDNN reads the strides;
    measured faster than copying them contiguous first)."""
    return torch.ops.mkldnn._linear_pointwise(a, b, bias, post, [], "")


class _OneDNNLinear(torch.autograd.Function):
    """y = x W^T + b, or relu(x W^T + b) with the ReLU fused into the product, with all three
    products (forward, d input, d weight) on oneDNN. The fused ReLU's backward masks the gradient
    where the output is 0, as `threshold_backward` does for `nn.ReLU`."""

    @staticmethod
    def forward(
        ctx: Any, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None, relu: bool = False
    ) -> torch.Tensor:
        x2 = x.reshape(-1, x.shape[-1]).contiguous()
        y = _mm_t(x2, weight, bias, "relu" if relu else "none")
        ctx.save_for_backward(x2, weight, y if relu else None)
        ctx.in_shape = x.shape
        ctx.has_bias = bias is not None
        return y.reshape(*x.shape[:-1], weight.shape[0])

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        x2, weight, y = ctx.saved_tensors
        g2 = grad.reshape(-1, grad.shape[-1]).contiguous()
        if y is not None:
            g2 = torch.ops.aten.threshold_backward(g2, y, 0)
        dx = dw = db = None
        if ctx.needs_input_grad[0]:
            dx = _mm_t(g2, weight.t()).reshape(ctx.in_shape)  # g W
        if ctx.needs_input_grad[1]:
            dw = _mm_t(g2.t(), x2.t())  # g^T x
        if ctx.has_bias and ctx.needs_input_grad[2]:
            db = g2.sum(0)
        return dx, dw, db, None


def onednn_linear(
    x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None, *, relu: bool = False
) -> torch.Tensor:
    """`F.linear(x, weight, bias)` (then `F.relu` with `relu=True`), on oneDNN where that is the
    faster fp32 path (see the module doc)."""
    if (
        ONEDNN
        and x.device.type == "cpu"
        and x.dtype == torch.float32
        and weight.dtype == torch.float32
        and x.shape[-1] > 0
        and x.numel() >= MIN_ROWS * x.shape[-1]
        and not torch.is_autocast_enabled("cpu")
    ):
        return _OneDNNLinear.apply(x, weight, bias, relu)
    y = F.linear(x, weight, bias)
    return F.relu(y) if relu else y


class Linear(nn.Linear):
    """`nn.Linear` with `onednn_linear` as its forward (a drop-in: same state dict)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return onednn_linear(x, self.weight, self.bias)
