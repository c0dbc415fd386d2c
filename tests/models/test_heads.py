from __future__ import annotations

import math

import torch

from demolearn.models.heads import ActionHead, HeadConfig, HeadKind


@torch.no_grad()
def test_gmm_log_likelihood_matches_hand_computation() -> None:
    torch.manual_seed(0)
    head = ActionHead(3, 2, HeadConfig(kind=HeadKind.GMM, num_modes=2, min_std=0.01))
    feats = torch.randn(1, 3)
    raw = head.out(feats)[0].detach()
    k, a = 2, 2
    means = torch.tanh(raw[: k * a].reshape(k, a))
    stds = torch.nn.functional.softplus(raw[k * a : 2 * k * a].reshape(k, a)) + 0.01
    logits = raw[2 * k * a :]
    action = torch.tensor([0.3, -0.2])
    # log sum_k w_k prod_d N(a_d; mu_kd, s_kd)
    weights = torch.softmax(logits, 0)
    total = 0.0
    for m in range(k):
        dens = 1.0
        for d in range(a):
            mu, s, x = means[m, d].item(), stds[m, d].item(), action[d].item()
            dens *= math.exp(-0.5 * ((x - mu) / s) ** 2) / (s * math.sqrt(2 * math.pi))
        total += weights[m].item() * dens
    expected = math.log(total)
    got = head.distribution(feats).log_prob(action[None]).item()
    assert abs(got - expected) < 1e-4
    assert abs(head.loss(feats, action[None]).item() + expected) < 1e-4


@torch.no_grad()
def test_low_noise_eval_returns_a_mode_mean() -> None:
    torch.manual_seed(1)
    head = ActionHead(4, 3, HeadConfig(num_modes=5))
    feats = torch.randn(8, 4)
    raw = head.out(feats)
    means = torch.tanh(raw[:, :15].reshape(8, 5, 3))
    acts = head.act(feats)
    dist_to_modes = (means - acts[:, None]).abs().amax(-1).amin(-1)
    assert float(dist_to_modes.max()) < 1e-3  # std 1e-4: every sample sits on one mode's mean
    assert float(acts.abs().max()) <= 1.0 + 1e-3


def test_deterministic_head_is_l2() -> None:
    head = ActionHead(2, 2, HeadConfig(kind=HeadKind.DETERMINISTIC))
    feats = torch.randn(5, 2)
    target = torch.zeros(5, 2)
    pred = torch.tanh(head.out(feats))
    torch.testing.assert_close(head.loss(feats, target), (pred**2).sum(-1).mean())


@torch.no_grad()
def test_fused_log_prob_equals_torch_distributions() -> None:
    """The training loss's written-out likelihood is torch.distributions' value, over (B, T) batches."""
    torch.manual_seed(2)
    for kind in (HeadKind.GMM, HeadKind.GAUSSIAN):
        head = ActionHead(16, 7, HeadConfig(kind=kind, num_modes=5))
        feats, actions = torch.randn(8, 10, 16), torch.rand(8, 10, 7) * 1.8 - 0.9
        want = head.distribution(feats).log_prob(actions)
        torch.testing.assert_close(head.log_prob(feats, actions), want, rtol=1e-5, atol=1e-4)


def test_actions_are_torch_distributions_samples_to_the_bit() -> None:
    """`act` draws without building torch.distributions objects, the same draws in the same order:
    the same generator state gives the same actions as `distribution(...).sample()`."""
    for kind in (HeadKind.GMM, HeadKind.GAUSSIAN):
        for low_noise in (True, False):
            head = ActionHead(16, 7, HeadConfig(kind=kind, num_modes=5, low_noise_eval=low_noise))
            for shape in ((3, 16), (2, 4, 16), (1, 16)):
                features = torch.randn(*shape)
                torch.manual_seed(11)
                expected = head.distribution(features, low_noise=low_noise).sample()
                after_expected = torch.rand(1)
                torch.manual_seed(11)
                got = head.act(features)
                torch.testing.assert_close(got, expected, rtol=0, atol=0)
                torch.testing.assert_close(torch.rand(1), after_expected, rtol=0, atol=0)  # same draws used
