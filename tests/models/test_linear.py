"""`models.linear.Linear` (fp32 products on oneDNN) computes what `nn.Linear` computes."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from demolearn.models import linear as L
from demolearn.models.mlp import mlp

pytestmark = pytest.mark.skipif(not L.ONEDNN, reason="this torch build has no oneDNN")


def _pair(in_dim: int, out_dim: int, bias: bool) -> tuple[L.Linear, nn.Linear]:
    torch.manual_seed(0)
    ours = L.Linear(in_dim, out_dim, bias=bias)
    ref = nn.Linear(in_dim, out_dim, bias=bias)
    ref.load_state_dict(ours.state_dict())
    return ours, ref


@pytest.mark.parametrize("shape", [(100, 19), (100, 1024), (7, 10, 400)])
@pytest.mark.parametrize("bias", [True, False])
def test_values_and_gradients_equal_nn_linear(shape: tuple[int, ...], bias: bool) -> None:
    ours, ref = _pair(shape[-1], 75, bias)
    x = torch.randn(*shape)
    grads = []
    for layer in (ours, ref):
        xi = x.clone().requires_grad_(True)
        y = layer(xi)
        (y * torch.linspace(-1, 1, y.numel()).view_as(y)).sum().backward()
        grads.append((y.detach(), xi.grad, *(p.grad for p in layer.parameters())))
    for a, b in zip(*grads, strict=True):
        assert a.shape == b.shape
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)


def test_takes_the_onednn_path_for_batches_and_not_for_rollouts() -> None:
    ours, _ = _pair(64, 32, True)
    batch = ours(torch.randn(100, 64, requires_grad=True))
    assert type(batch.grad_fn).__name__ == "_OneDNNLinearBackward"
    one = ours(torch.randn(1, 64, requires_grad=True))  # a rollout's env: MKL is faster at 1 row
    assert type(one.grad_fn).__name__ == "AddmmBackward0"


def test_bf16_autocast_and_float64_keep_torch_linear() -> None:
    ours, ref = _pair(64, 32, True)
    x = torch.randn(100, 64)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert ours(x).dtype == torch.bfloat16
        torch.testing.assert_close(ours(x), ref(x))
    d = ours.double()
    assert d(x.double()).dtype == torch.float64


def test_mlp_state_dict_is_unchanged() -> None:
    """Checkpoints written before the change load: the layers are still `nn.Linear` with the same keys."""
    net = mlp(19, (1024, 1024), 75)
    assert all(isinstance(m, nn.Linear) for m in net if not isinstance(m, nn.ReLU))
    assert list(net.state_dict()) == ["0.weight", "0.bias", "2.weight", "2.bias", "4.weight", "4.bias"]


@pytest.mark.parametrize("shape", [(100, 19), (4, 10, 19), (3, 19)])
def test_mlp_fused_relu_equals_linear_then_relu(shape: tuple[int, ...]) -> None:
    """Each Linear-ReLU pair runs as one oneDNN product with the ReLU fused (`MLP.forward`): the
    same values and gradients as the modules run one after another (`nn.Sequential.forward`),
    for batches (the fused path) and for a rollout's few rows (F.linear then F.relu)."""
    torch.manual_seed(0)
    net = mlp(19, (64, 64), 7)
    x = torch.randn(*shape)
    results = []
    for forward in (net.forward, lambda t: nn.Sequential.forward(net, t)):
        xi = x.clone().requires_grad_(True)
        net.zero_grad()
        y = forward(xi)
        (y * torch.linspace(-1, 1, y.numel()).view_as(y)).sum().backward()
        results.append((y.detach(), xi.grad, *(p.grad.clone() for p in net.parameters())))
    for a, b in zip(*results, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    if shape[0] >= L.MIN_ROWS:
        y = net(torch.randn(*shape, requires_grad=True))
        assert type(y.grad_fn).__name__ == "_OneDNNLinearBackward"  # the head; its input came fused
        assert type(y.grad_fn.next_functions[0][0]).__name__ == "_OneDNNLinearBackward"  # no ReluBackward between


def test_mlp_slices_keep_the_fused_forward() -> None:
    net = mlp(19, (64, 64), 1)
    assert type(net[:-1]).__name__ == "MLP"
    x = torch.randn(32, 19)
    torch.testing.assert_close(net[:-1](x), torch.relu(net[2](torch.relu(net[0](x)))), rtol=1e-5, atol=1e-6)
