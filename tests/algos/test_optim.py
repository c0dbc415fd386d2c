"""`algos.optim.Adam`'s lean step is `torch.optim.Adam(fused=True)`'s update to the bit."""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from demolearn.algos.optim import Adam


def _nets() -> tuple[nn.Module, nn.Module]:
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(5, 16), nn.ReLU(), nn.Linear(16, 3), nn.Linear(3, 2))
    return net, copy.deepcopy(net)


def _step(net: nn.Module, opt: torch.optim.Optimizer, x: torch.Tensor, frozen_last: bool) -> None:
    opt.zero_grad(set_to_none=True)
    net[-1].requires_grad_(not frozen_last)  # some steps leave a layer without a gradient
    net(x).square().mean().backward()
    opt.step()


@pytest.mark.parametrize("weight_decay", [0.0, 0.1])
def test_trajectory_equals_torch_adam_to_the_bit(weight_decay: float) -> None:
    ours_net, ref_net = _nets()
    ours = Adam(ours_net.parameters(), lr=1e-2, weight_decay=weight_decay)
    ref = torch.optim.Adam(ref_net.parameters(), lr=1e-2, weight_decay=weight_decay, fused=True)
    gen = torch.Generator().manual_seed(1)
    for i in range(40):
        x = torch.randn(8, 5, generator=gen)
        if i == 20:  # a schedule changes the rate mid-run
            for opt in (ours, ref):
                opt.param_groups[0]["lr"] = 3e-3
        for net, opt in ((ours_net, ours), (ref_net, ref)):
            _step(net, opt, x, frozen_last=i % 3 == 1)
    for a, b in zip(ours_net.parameters(), ref_net.parameters(), strict=True):
        assert torch.equal(a, b)
    sa, sb = ours.state_dict()["state"], ref.state_dict()["state"]
    assert sa.keys() == sb.keys()
    for k in sa:
        for name in ("step", "exp_avg", "exp_avg_sq"):
            assert torch.equal(sa[k][name], sb[k][name]), (k, name)


def test_state_dict_moves_between_it_and_torch_adam() -> None:
    """A checkpoint written with either loads into the other and the runs stay equal."""
    ours_net, ref_net = _nets()
    ours = Adam(ours_net.parameters(), lr=1e-2)
    x = torch.randn(8, 5)
    for _ in range(3):
        _step(ours_net, ours, x, frozen_last=False)
    ref_net.load_state_dict(ours_net.state_dict())
    ref = torch.optim.Adam(ref_net.parameters(), lr=1e-2, fused=True)
    ref.load_state_dict(copy.deepcopy(ours.state_dict()))  # as a checkpoint file would give it
    for _ in range(3):
        for net, opt in ((ours_net, ours), (ref_net, ref)):
            _step(net, opt, x, frozen_last=False)
    for a, b in zip(ours_net.parameters(), ref_net.parameters(), strict=True):
        assert torch.equal(a, b)


def test_closures_and_first_steps_go_to_torch(monkeypatch: pytest.MonkeyPatch) -> None:
    net, _ = _nets()
    opt = Adam(net.parameters(), lr=1e-2)
    calls = []
    real = torch.optim.Adam.step

    def counting(self: torch.optim.Adam, closure: object = None) -> object:
        calls.append(closure is not None)
        return real(self, closure)  # type: ignore[arg-type]

    monkeypatch.setattr(torch.optim.Adam, "step", counting)
    x = torch.randn(8, 5)
    _step(net, opt, x, frozen_last=False)  # no state yet: torch creates it
    assert calls == [False]
    _step(net, opt, x, frozen_last=False)  # the lean path
    assert calls == [False]

    def closure() -> float:
        opt.zero_grad()
        loss = net(x).square().mean()
        loss.backward()
        return float(loss.detach())

    opt.step(closure)
    assert calls == [False, True]
    _step(net, opt, x, frozen_last=True)  # the frozen layer already has state: still lean
    assert calls == [False, True]
