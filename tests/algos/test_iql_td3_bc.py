"""IQL and TD3-BC pieces with known answers: the expectile loss and its minimizer, the advantage
weights, TD3-BC's normalized alpha, target policy smoothing, the ensemble mix, and the delayed
actor / target updates (which must stay in phase through a checkpoint).

Learning on offline problems and the checkpoint round trips are in `test_value_algos.py`, next to
BCQ's and CQL's; the contract (save, reload, act identically) in `test_contract.py`.
"""

from __future__ import annotations

import math
from typing import Any

import pytest
import torch

from demolearn.algos.base import Algo, get_algo
from demolearn.algos.iql import advantage_weights, expectile_loss
from demolearn.algos.presets import ObsSpace, PresetKey, Profile
from demolearn.algos.td3_bc import actor_objective, smoothed_actions
from demolearn.configs import from_dict, merge_dict, to_dict
from demolearn.data.sampler import SequenceSampler
from demolearn.envs.tasks import DatasetType
from demolearn.errors import DemolearnError
from demolearn.models.critics import Transition, mix_min_max
from demolearn.train.config import resolve_config
from tests.algos.test_value_algos import make_algo, walk_data

SMALL = (16,)


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


# --------------------------------------------------------------------------- IQL
def test_expectile_loss_on_hand_computed_residuals() -> None:
    u = torch.tensor([2.0, -1.0, 0.5, -3.0])  # target - prediction
    # tau = 0.9 on positive residuals, 0.1 on negative: (0.9*4 + 0.1*1 + 0.9*0.25 + 0.1*9) / 4
    assert float(expectile_loss(u, 0.9)) == pytest.approx(4.825 / 4)
    # tau = 0.5 is half the mean squared error
    assert float(expectile_loss(u, 0.5)) == pytest.approx(0.5 * float(u.square().mean()))


def test_expectile_regression_finds_the_expectile() -> None:
    """Targets 0 and 1 in equal parts: the tau-expectile v solves tau (1 - v) = (1 - tau) v, so v = tau."""
    targets = torch.tensor([0.0, 1.0])
    grid = torch.linspace(0.0, 1.0, 1001)
    losses = torch.stack([expectile_loss(targets - v, 0.9) for v in grid])
    assert float(grid[losses.argmin()]) == pytest.approx(0.9, abs=1e-3)
    # and gradient descent on a scalar V gets there too
    v = torch.zeros((), requires_grad=True)
    opt = torch.optim.SGD([v], lr=0.5)
    for _ in range(300):
        opt.zero_grad()
        expectile_loss(targets - v, 0.7).backward()
        opt.step()
    assert float(v.detach()) == pytest.approx(0.7, abs=1e-4)


def test_advantage_weights_exp_then_clip() -> None:
    adv = torch.tensor([0.0, math.log(2.0), 10.0, -1.0])
    w = advantage_weights(adv, beta=1.0, max_weight=100.0)
    torch.testing.assert_close(w, torch.tensor([1.0, 2.0, 100.0, math.exp(-1.0)]))
    torch.testing.assert_close(advantage_weights(adv[:2], beta=0.5), torch.tensor([1.0, 4.0]))
    # clipping the raw advantage at 0 caps every weight at 1
    assert float(advantage_weights(adv, beta=1.0, adv_clip=0.0).max()) == pytest.approx(1.0)
    # no final clip: exp(10)
    assert float(advantage_weights(adv, beta=1.0)[2]) == pytest.approx(math.exp(10.0), rel=1e-5)


def test_iql_policy_starts_at_mean_zero_and_std_init_std() -> None:
    data = walk_data(n_eps=20)
    torch.manual_seed(0)
    algo: Any = make_algo("iql", {"actor_layers": SMALL, "critic_layers": SMALL, "value_layers": SMALL}, data)
    with torch.no_grad():
        feats = algo.actor.features({"state": torch.as_tensor(data.obs["state"][:64])})
        dist = algo.actor.head.distribution(feats)
    assert float(dist.mean.abs().max()) < 0.05
    torch.testing.assert_close(dist.stddev, torch.full_like(dist.stddev, 0.3), rtol=0.05, atol=0.0)


def test_iql_losses_follow_the_equations() -> None:
    """Q regresses onto r + gamma (1 - d) V(s'); V onto min_j Q'_j(s, a); the actor's weights use both."""
    data = walk_data(n_eps=20)
    torch.manual_seed(0)
    algo: Any = make_algo(
        "iql", {"actor_layers": SMALL, "critic_layers": SMALL, "value_layers": SMALL, "beta": 0.5}, data
    )
    batch = SequenceSampler(data, seq_length=1, batch_size=16, seed=0).sample()
    tr = Transition.first_step(batch)
    with torch.no_grad():
        losses = algo.compute_losses(batch)
        y = tr.rewards + 0.99 * (1 - tr.dones) * algo.value(tr.next_obs)
        q = algo.critic(tr.obs, tr.actions)
        q_min = algo.critic.target(tr.obs, tr.actions).min(0).values
        v = algo.value(tr.obs)
        u = q_min - v
        lp = algo.actor.head.log_prob(algo.actor.features(tr.obs), tr.actions)
    assert float(losses["critic/loss"]) == pytest.approx(float(((q - y) ** 2).mean(1).sum()), rel=1e-5)
    expected_v = float((torch.where(u > 0, 0.9, 0.1) * u**2).mean())
    assert float(losses["value/loss"]) == pytest.approx(expected_v, rel=1e-5)
    expected_pi = float(-(torch.exp(u / 0.5).clamp(max=100.0) * lp).mean())
    assert float(losses["actor/loss"]) == pytest.approx(expected_pi, rel=1e-5)


# --------------------------------------------------------------------------- TD3-BC
def test_normalized_alpha_on_hand_computed_values() -> None:
    q = torch.tensor([2.0, -4.0], requires_grad=True)
    pi, a = torch.tensor([[0.5], [0.0]]), torch.zeros(2, 1)
    loss, lam = actor_objective(q, pi, a, alpha=2.5)
    # lambda = 2.5 / mean|Q| = 2.5 / 3; -lambda * mean Q = 2.5 / 3; BC = (0.25 + 0) / 2
    assert float(lam) == pytest.approx(2.5 / 3)
    assert float(loss.detach()) == pytest.approx(2.5 / 3 + 0.125)
    loss.backward()
    # the normalizer is held fixed: dL/dQ_i = -lambda / N, not the gradient of alpha * mean Q / mean |Q|
    assert q.grad is not None
    torch.testing.assert_close(q.grad, torch.full((2,), -(2.5 / 3) / 2))
    # the Q term does not depend on the scale of Q
    loss10, _ = actor_objective(10 * q.detach(), pi, a, alpha=2.5)
    assert float(loss10.detach()) == pytest.approx(float(loss.detach()))


def test_target_policy_smoothing_clips_noise_then_actions() -> None:
    a = torch.tensor([[0.0, 0.9, -0.2]]).expand(20000, -1)
    torch.manual_seed(0)
    assert torch.equal(smoothed_actions(a, 0.0, 0.5), a)
    # huge noise: every draw is clipped to +-c, then the action to [-1, 1]
    out = smoothed_actions(a, 1e9, 0.5)
    assert out[:, 0].unique().tolist() == [-0.5, 0.5]
    assert out[:, 1].unique().tolist() == pytest.approx([0.4, 1.0])
    assert out[:, 2].unique().tolist() == pytest.approx([-0.7, 0.3])
    # the paper's noise: N(0, 0.2^2) clipped at 2.5 sigma
    noise = smoothed_actions(torch.zeros(200000, 1), 0.2, 0.5)
    assert float(noise.abs().max()) <= 0.5
    assert abs(float(noise.mean())) < 3e-3
    assert 0.19 < float(noise.std()) < 0.2


def test_ensemble_mix_min_and_soft_clipped() -> None:
    values = torch.tensor([[1.0, 5.0], [3.0, 2.0]])  # (critics, batch)
    torch.testing.assert_close(mix_min_max(values, 1.0), torch.tensor([1.0, 2.0]))
    torch.testing.assert_close(mix_min_max(values, 0.75), torch.tensor([1.5, 2.75]))


def _params(module: torch.nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def _same(a: list[torch.Tensor], b: list[torch.Tensor]) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a, b, strict=True))


def test_td3_bc_actor_and_targets_update_every_second_step() -> None:
    data = walk_data(n_eps=10)
    tau = 0.3
    torch.manual_seed(0)
    algo: Any = make_algo("td3_bc", {"actor_layers": SMALL, "critic_layers": SMALL, "target_tau": tau}, data)
    sampler = SequenceSampler(data, seq_length=1, batch_size=16, seed=0)
    actor0, actor_t0 = _params(algo.actor), _params(algo.actor_target)
    critic_t0 = _params(algo.critic.targets)
    assert _same(actor0, actor_t0)

    algo.train_step(sampler.sample())  # step 1: critics only
    assert _same(_params(algo.actor), actor0) and _same(_params(algo.actor_target), actor_t0)
    assert _same(_params(algo.critic.targets), critic_t0)
    critic1 = _params(algo.critic.critics)
    assert not _same(critic1, _params(algo.critic.targets))

    algo.train_step(sampler.sample())  # step 2: critics, actor, then every target by Polyak tau
    actor2, critic2 = _params(algo.actor), _params(algo.critic.critics)
    assert not _same(actor2, actor0)
    for t, t0, p in zip(_params(algo.actor_target), actor_t0, actor2, strict=True):
        torch.testing.assert_close(t, (1 - tau) * t0 + tau * p)
    for t, t0, p in zip(_params(algo.critic.targets), critic_t0, critic2, strict=True):
        torch.testing.assert_close(t, (1 - tau) * t0 + tau * p)
    assert int(algo.steps_done.count) == 2

    # the phase is part of the state: a copy loaded after step 1 skips the actor at its next step too
    torch.manual_seed(1)
    fresh: Any = make_algo("td3_bc", {"actor_layers": SMALL, "critic_layers": SMALL, "target_tau": tau}, data)
    algo.nets["step"].count.fill_(1)
    fresh.load_state_dict(algo.state_dict())
    before = _params(fresh.actor)
    fresh.train_step(sampler.sample())  # its step 2: the actor moves
    assert not _same(_params(fresh.actor), before)
    before = _params(fresh.actor)
    fresh.train_step(sampler.sample())  # its step 3: it does not
    assert _same(_params(fresh.actor), before)


# --------------------------------------------------------------------------- presets
def _preset(cls: type[Algo], key: tuple[str, str]) -> Any:
    preset = cls.presets[PresetKey(ObsSpace(key[0]), DatasetType(key[1]), Profile.PAPER)]
    return from_dict(cls.config_cls, merge_dict(to_dict(cls.config_cls()), preset.algo))


@pytest.mark.parametrize("key", [(s, d) for s in ("low_dim", "image") for d in ("ph", "mh", "mg")])
def test_presets_carry_robomimic_values(key: tuple[str, str]) -> None:
    iql = _preset(get_algo("iql"), key)
    assert (iql.critic_lr, iql.value_lr, iql.actor_lr, iql.discount, iql.target_tau) == (1e-4, 1e-4, 1e-4, 0.99, 0.01)
    assert (iql.critic_layers, iql.value_layers, iql.actor_layers, iql.num_critics) == ((300, 400),) * 3 + (2,)
    assert (iql.expectile, iql.beta, iql.adv_clip, iql.max_weight) == (0.9, 1.0, None, 100.0)
    assert (iql.head.kind.value, iql.init_std, iql.init_last_fc_weight) == ("gaussian", 0.3, 1e-3)
    td3 = _preset(get_algo("td3_bc"), key)
    assert (td3.critic_lr, td3.actor_lr, td3.alpha, td3.discount, td3.target_tau) == (3e-4, 3e-4, 2.5, 0.99, 5e-3)
    assert (td3.critic_layers, td3.actor_layers, td3.num_critics, td3.ensemble_weight) == ((256, 256),) * 2 + (2, 1.0)
    assert (td3.policy_freq, td3.target_noise, td3.noise_clip) == (2, 0.2, 0.5)


def test_td3_bc_trains_at_batch_256_on_low_dim() -> None:
    low = resolve_config(algo="td3_bc", dataset="x.hdf5", preset="mh", obs_space="low_dim")
    assert low.train.batch_size == 256
    assert resolve_config(algo="iql", dataset="x.hdf5").train.batch_size == 100  # robomimic's default


@pytest.mark.parametrize(
    ("overrides", "fix"),
    [({"expectile": 1.0}, "expectile"), ({"beta": 0.0}, "beta"), ({"head": {"kind": "deterministic"}}, "likelihood")],
)
def test_iql_config_refuses_bad_values(overrides: dict[str, Any], fix: str) -> None:
    cls = get_algo("iql")
    with pytest.raises(DemolearnError, match=fix):
        from_dict(cls.config_cls, merge_dict(to_dict(cls.config_cls()), overrides))
