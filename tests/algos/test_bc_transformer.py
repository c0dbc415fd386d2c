"""BC-Transformer's own parts: causality, rollout windows that match training windows, the supervised
targets of each mode, the learning-rate schedule and its resume, and the config checks."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from demolearn.algos.bc_transformer import BCTransformer, ContextWindows
from demolearn.configs import apply_override
from demolearn.data.arrays import low_dim_stats
from demolearn.data.sampler import SequenceSampler
from demolearn.errors import DemolearnError
from demolearn.models.heads import HeadKind
from demolearn.models.transformer import CausalTransformer, PositionEncoding, TransformerConfig
from demolearn.train.build import build_algo
from tests.algos.test_contract import config, synthetic


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def small(*overrides: tuple[str, str]) -> BCTransformer:
    cfg = config("bc_transformer", "low_dim")
    for key, value in (("algo_config.transformer.context_length", "3"), *overrides):
        cfg = apply_override(cfg, key, value)
    data = synthetic(image=False)
    torch.manual_seed(0)
    algo = build_algo(cfg, data.obs_specs(), data.action_dim, low_dim_stats(data))
    assert isinstance(algo, BCTransformer)
    return algo


@pytest.mark.parametrize("position", list(PositionEncoding))
def test_output_at_step_t_depends_on_steps_up_to_t_only(position: PositionEncoding) -> None:
    torch.manual_seed(0)
    net = CausalTransformer(
        5, TransformerConfig(context_length=6, embed_dim=16, num_layers=2, num_heads=4, position=position)
    ).eval()
    x = torch.randn(2, 6, 5)
    y = x.clone()
    y[:, 4:] += 3.0
    a, b = net(x), net(y)
    torch.testing.assert_close(a[:, :4], b[:, :4])
    assert not torch.allclose(a[:, 4:], b[:, 4:])
    # a shorter sequence is the prefix of a longer one
    torch.testing.assert_close(net(x[:, :3]), a[:, :3])


def test_rollout_windows_are_the_training_windows() -> None:
    """Two envs; env 1 restarts mid-way. Each window it acts on is the sampler's window at that step."""
    data = synthetic(image=False)  # 6 demos of 12 steps
    t = 4
    sampler = SequenceSampler(data, seq_length=1, batch_size=1, seed=0, history=t - 1)
    obs = {k: torch.as_tensor(v) for k, v in data.obs.items()}
    windows = ContextWindows(t, num_envs=2)
    # env 0 plays demo 0 throughout; env 1 plays 7 steps of demo 2, then restarts on demo 3
    steps = [(i, 24 + i) for i in range(7)] + [(7 + i, 36 + i) for i in range(5)]
    for n, (s0, s1) in enumerate(steps):
        if n == 7:
            windows.clear(1)
        got = windows.push({k: v[[s0, s1]] for k, v in obs.items()})
        want = sampler.gather(np.array([s0, s1])).obs
        for k in obs:
            torch.testing.assert_close(got[k], want[k][:, :t])


@pytest.mark.parametrize(
    ("overrides", "obs_len", "target"),
    [
        ((), 3, [2]),  # last step: the window (t-2, t-1, t), target a_t
        ((("algo_config.supervise_all_steps", "true"),), 3, [0, 1, 2]),
        ((("algo_config.supervise_all_steps", "true"), ("algo_config.pred_future_acs", "true")), 5, [2, 3, 4]),
    ],
)
def test_each_mode_supervises_its_actions(
    overrides: tuple[tuple[str, str], ...], obs_len: int, target: list[int]
) -> None:
    algo = small(("algo_config.head.kind", HeadKind.DETERMINISTIC.value), *overrides)
    data = synthetic(image=False)
    assert algo.seq_history + algo.seq_length == obs_len
    batch = SequenceSampler(data, seq_length=algo.seq_length, batch_size=5, seed=1, history=algo.seq_history).sample()
    policy = algo.nets["policy"].eval()
    with torch.no_grad():
        feats = policy.features({k: v[:, :3] for k, v in batch.obs.items()})
        pred = torch.tanh(policy.head.out(feats))
        positions = [2] if len(target) == 1 else [0, 1, 2]
        want = ((pred[:, positions] - batch.actions[:, target]) ** 2).sum(-1).mean()
        got = algo.compute_losses(batch)["loss"]
    torch.testing.assert_close(got, want)


def test_learning_rate_decays_linearly_and_resumes() -> None:
    algo = small(
        ("algo_config.lr", "1e-3"), ("algo_config.lr_decay_steps", "4"), ("algo_config.lr_decay_factor", "0.5")
    )
    assert [algo.learning_rate(s) for s in range(6)] == pytest.approx([1e-3, 8.75e-4, 7.5e-4, 6.25e-4, 5e-4, 5e-4])
    data = synthetic(image=False)
    sampler = SequenceSampler(data, seq_length=1, batch_size=4, seed=0, history=algo.seq_history)
    lrs = [algo.train_step(sampler.sample())["lr"] for _ in range(3)]
    assert lrs == pytest.approx([1e-3, 8.75e-4, 7.5e-4])
    again = small(
        ("algo_config.lr", "1e-3"), ("algo_config.lr_decay_steps", "4"), ("algo_config.lr_decay_factor", "0.5")
    )
    again.load_state_dict(algo.state_dict())
    assert again.train_step(sampler.sample())["lr"] == pytest.approx(6.25e-4)


@pytest.mark.parametrize(
    ("key", "value", "says"),
    [
        ("algo_config.pred_future_acs", "true", "supervise_all_steps"),
        ("algo_config.transformer.num_heads", "3", "num_heads"),
        ("algo_config.transformer.attn_dropout", "1.5", "attn_dropout"),
    ],
)
def test_bad_settings_name_the_field(key: str, value: str, says: str) -> None:
    with pytest.raises(DemolearnError, match=says):
        apply_override(config("bc_transformer", "low_dim"), key, value)
