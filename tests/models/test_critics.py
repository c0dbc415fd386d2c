"""The Q-network's per-state / per-action split of its first layer gives the tiled value."""

from __future__ import annotations

from collections.abc import Callable

import pytest
import torch
from torch import nn

from demolearn.models.critics import QNetwork, ValueNetwork


@torch.no_grad()
def test_scoring_many_actions_equals_tiling_the_features() -> None:
    torch.manual_seed(0)
    q = QNetwork(nn.Identity(), 20, 7, (300, 400))
    feats, actions = torch.randn(64, 20), torch.rand(64, 30, 7) * 2 - 1
    tiled = q.trunk(torch.cat([feats.unsqueeze(1).expand(-1, 30, -1), actions], -1)).squeeze(-1)
    torch.testing.assert_close(q.score(feats, actions), tiled, rtol=1e-5, atol=1e-5)
    one = q.score(feats, actions[:, 3])  # (B, A): the plain path
    torch.testing.assert_close(one, tiled[:, 3], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("layers", [(64, 64), ()])
def test_bf16_critics_compute_their_output_layer_in_fp32(layers: tuple[int, ...]) -> None:
    """Under bf16 autocast the hidden layers run in bf16 and the scalar output layer in fp32, outside
    autocast (a bf16 Q keeps 8 bits of mantissa, too coarse for TD targets); both score paths."""
    torch.manual_seed(0)
    q = QNetwork(nn.Identity(), 20, 7, layers, bf16=True)
    v = ValueNetwork(nn.Identity(), 20, layers, bf16=True)
    seen: list[tuple[str, torch.dtype, torch.dtype, bool]] = []

    def spy(name: str) -> Callable[..., None]:
        def hook(mod: nn.Module, args: tuple[torch.Tensor, ...], out: torch.Tensor) -> None:
            seen.append((name, args[0].dtype, out.dtype, torch.is_autocast_enabled("cpu")))

        return hook

    for net in (q, v):
        linears = [m for m in net.trunk if isinstance(m, nn.Linear)]
        for i, m in enumerate(linears):
            m.register_forward_hook(spy("out" if i == len(linears) - 1 else "hidden"))
    feats = torch.randn(8, 20)
    for value, shape in (
        (q.score(feats, torch.rand(8, 7)), (8,)),
        (v(feats), (8,)),  # type: ignore[arg-type]
        (q.score(feats, torch.rand(8, 5, 7)), (8, 5)),
    ):
        assert value.dtype == torch.float32 and value.shape == shape
    outs, hidden = [s for s in seen if s[0] == "out"], [s for s in seen if s[0] == "hidden"]
    assert outs and all(s[1] == s[2] == torch.float32 and not s[3] for s in outs), seen
    assert all(s[2] == torch.bfloat16 for s in hidden) and bool(hidden) == bool(layers), seen
