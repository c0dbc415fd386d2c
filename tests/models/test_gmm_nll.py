"""`models.gmm_nll`: the GMM head's loss with its gradient written out equals autograd through
the written-out likelihood (`ActionHead.log_prob`), and torch.distributions' mixture."""

from __future__ import annotations

import pytest
import torch

from demolearn.models.gmm_nll import gmm_nll
from demolearn.models.heads import ActionHead, HeadConfig


@pytest.mark.parametrize("shape", [(100,), (8, 10), (1,)])
@pytest.mark.parametrize("min_std", [1e-4, 0.01])
def test_value_and_gradients_equal_autograd_through_log_prob(shape: tuple[int, ...], min_std: float) -> None:
    torch.manual_seed(0)
    head = ActionHead(32, 7, HeadConfig(min_std=min_std))
    feats = torch.randn(*shape, 32, requires_grad=True)
    actions = torch.rand(*shape, 7) * 2 - 1
    ref = -head.log_prob(feats, actions).mean()
    ref_grads = torch.autograd.grad(ref, [feats, *head.parameters()])
    ours = head.loss(feats, actions)
    assert type(ours.grad_fn).__name__ == "_GMMNLLBackward"
    ours_grads = torch.autograd.grad(ours, [feats, *head.parameters()])
    torch.testing.assert_close(ours, ref, rtol=1e-6, atol=1e-6)
    for a, b in zip(ours_grads, ref_grads, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    dist = head.distribution(feats.detach())
    torch.testing.assert_close(ours.detach(), -dist.log_prob(actions).mean(), rtol=1e-5, atol=1e-5)


def test_gradcheck_in_float64() -> None:
    torch.manual_seed(1)
    raw = torch.randn(6, 3, 5 * (2 * 4 + 1), dtype=torch.float64, requires_grad=True)
    raw.data[..., 40:] *= 30.0  # logits and stds far apart, softplus past its linear threshold
    actions = torch.rand(6, 3, 4, dtype=torch.float64) * 2 - 1
    assert torch.autograd.gradcheck(lambda r: gmm_nll(r, actions, 5, 1e-4), (raw,))


def test_actions_that_need_a_gradient_go_through_log_prob() -> None:
    head = ActionHead(16, 3, HeadConfig())
    actions = torch.zeros(4, 3, requires_grad=True)
    loss = head.loss(torch.randn(4, 16), actions)
    assert type(loss.grad_fn).__name__ != "_GMMNLLBackward"
    loss.backward()
    assert actions.grad is not None
