"""The conditional 1-D U-Net, the EMA and the BatchNorm -> GroupNorm swap (Diffusion Policy's parts)."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from demolearn.models.ema import EMA
from demolearn.models.unet1d import ConditionalUNet1D
from demolearn.models.vision import batch_norm_to_group_norm, resnet18_trunk


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


@pytest.mark.parametrize("down_dims", [(16,), (16, 32), (16, 32, 64)])
def test_unet_maps_a_chunk_to_a_chunk_and_uses_step_and_condition(down_dims: tuple[int, ...]) -> None:
    torch.manual_seed(0)
    net = ConditionalUNet1D(
        action_dim=7, cond_dim=10, down_dims=down_dims, step_embed_dim=16, kernel_size=5, n_groups=8
    )
    x, cond = torch.randn(4, 16, 7), torch.randn(4, 10)
    k = torch.tensor([0, 5, 50, 99])
    out = net(x, k, cond)
    assert out.shape == x.shape
    assert not torch.allclose(out, net(x, k.flip(0), cond))  # the step matters
    assert not torch.allclose(out, net(x, k, cond.flip(0)))  # the condition matters (FiLM)
    # each sample's output depends on its own inputs only (GroupNorm normalizes per sample)
    torch.testing.assert_close(net(x[:1], k[:1], cond[:1]), out[:1])


def test_unet_rejects_a_length_the_levels_cannot_halve() -> None:
    net = ConditionalUNet1D(7, 10, (16, 32, 64), 16, 5, 8)
    with pytest.raises(ValueError, match="divisible"):
        net(torch.randn(1, 10, 7), torch.tensor([1]), torch.randn(1, 10))


def test_ema_copies_first_then_averages_with_the_power_warmup() -> None:
    online = nn.Linear(3, 2)
    ema = EMA(online, power=0.75, max_decay=0.9999)
    assert ema.decay(1) == ema.decay(2) == 0.0
    assert math.isclose(ema.decay(3), 1 - 2**-0.75)
    assert ema.decay(10**9) == 0.9999
    with torch.no_grad():
        online.weight.fill_(1.0)
    ema.update(online)
    assert torch.equal(ema.averaged.weight, online.weight)  # decay 0: a copy
    ema.update(online)
    before = ema.averaged.weight.clone()
    with torch.no_grad():
        online.weight.fill_(3.0)
    d = ema.update(online)
    torch.testing.assert_close(ema.averaged.weight, d * before + (1 - d) * 3.0)
    assert int(ema.steps) == 3 and "steps" in ema.state_dict()
    assert not any(p.requires_grad for p in ema.averaged.parameters())


def test_resnet18_batch_norms_become_group_norms() -> None:
    trunk = batch_norm_to_group_norm(resnet18_trunk())
    norms = [m for m in trunk.modules() if isinstance(m, nn.GroupNorm)]
    assert not any(isinstance(m, nn.BatchNorm2d) for m in trunk.modules())
    assert len(norms) == 20 and {m.num_channels // m.num_groups for m in norms} == {16}
    assert trunk(torch.zeros(2, 3, 32, 32)).shape == (2, 512, 1, 1)
