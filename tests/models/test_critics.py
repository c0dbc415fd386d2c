"""The Q-network's per-state / per-action split of its first layer gives the tiled value."""

from __future__ import annotations

import torch
from torch import nn

from demolearn.models.critics import QNetwork


@torch.no_grad()
def test_scoring_many_actions_equals_tiling_the_features() -> None:
    torch.manual_seed(0)
    q = QNetwork(nn.Identity(), 20, 7, (300, 400))
    feats, actions = torch.randn(64, 20), torch.rand(64, 30, 7) * 2 - 1
    tiled = q.trunk(torch.cat([feats.unsqueeze(1).expand(-1, 30, -1), actions], -1)).squeeze(-1)
    torch.testing.assert_close(q.score(feats, actions), tiled, rtol=1e-5, atol=1e-5)
    one = q.score(feats, actions[:, 3])  # (B, A): the plain path
    torch.testing.assert_close(one, tiled[:, 3], rtol=1e-5, atol=1e-5)
