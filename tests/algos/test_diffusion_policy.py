"""Diffusion Policy's parts with known answers: schedules, the receding horizon, the checkpointed
noise schedule, and a tiny model whose learned action chunk comes back through both real samplers."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from demolearn.algos.diffusion_policy import DiffusionPolicy, lr_factor
from demolearn.configs import apply_override
from demolearn.data.arrays import DemoArrays, low_dim_stats
from demolearn.data.sampler import SequenceSampler
from demolearn.errors import DemolearnError
from demolearn.train.build import build_algo
from demolearn.train.checkpoint import load_checkpoint, save_checkpoint
from demolearn.train.config import ObsConfig, RunConfig, resolve_config

TINY = [("algo_config.unet.down_dims", "[16, 32]"), ("algo_config.unet.step_embed_dim", "16")]
FAST = [
    ("algo_config.prediction_type", "sample"),
    ("algo_config.lr", "3e-3"),
    ("algo_config.lr_warmup_steps", "10"),
    ("algo_config.lr_decay_steps", "150"),
    ("algo_config.ema_power", "0.9"),
]
"""Settings under which a tiny model learns a constant chunk in 150 steps (regressing the clean
actions; noise prediction needs far longer to be precise at the low-noise steps)."""


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def arrays(actions: np.ndarray | None = None, n_eps: int = 4, length: int = 20, seed: int = 0) -> DemoArrays:
    rng = np.random.default_rng(seed)
    n = n_eps * length
    acts = np.tanh(rng.normal(size=(n, 7))).astype(np.float32) if actions is None else actions
    return DemoArrays(
        path=Path("synthetic"),
        demo_names=[f"demo_{i}" for i in range(n_eps)],
        starts=np.arange(0, n, length),
        lengths=np.full(n_eps, length),
        obs={"object": rng.normal(size=(n, 4)).astype(np.float32)},
        actions=acts,
        rewards=np.zeros(n, np.float32),
        dones=np.zeros(n, np.float32),
        env_args=None,
    )


def config(overrides: list[tuple[str, str]] = ()) -> RunConfig:  # type: ignore[assignment]
    cfg = resolve_config(algo="diffusion_policy", dataset="synthetic.hdf5", obs=ObsConfig(low_dim=("object",)))
    for key, value in [*TINY, *overrides]:
        cfg = apply_override(cfg, key, value)
    return cfg


def make(data: DemoArrays, overrides: list[tuple[str, str]] = ()) -> DiffusionPolicy:  # type: ignore[assignment]
    torch.manual_seed(0)
    algo = build_algo(config(overrides), data.obs_specs(), data.action_dim, low_dim_stats(data))
    assert isinstance(algo, DiffusionPolicy)
    return algo


def test_quick_profile_is_cpu_sized_and_paper_profile_is_robomimic() -> None:
    quick = config().algo_config
    assert quick.sampler.value == "ddim" and quick.num_inference_steps == 10
    paper = resolve_config(algo="diffusion_policy", dataset="x.hdf5", profile="paper").algo_config
    assert paper.unet.down_dims == (256, 512, 1024) and paper.sampler.value == "ddpm"
    assert (paper.obs_horizon, paper.prediction_horizon, paper.action_horizon) == (2, 16, 8)
    assert paper.num_inference_steps == paper.num_train_timesteps == 100


def test_horizons_are_checked() -> None:
    with pytest.raises(DemolearnError, match="action_horizon"):
        config([("algo_config.action_horizon", "16")])
    with pytest.raises(DemolearnError, match="prediction_horizon"):
        config([("algo_config.prediction_horizon", "15")])


def test_lr_schedule_warms_up_then_decays_to_zero() -> None:
    assert lr_factor(0, 10, 110) == 0.0
    assert lr_factor(5, 10, 110) == 0.5
    assert lr_factor(10, 10, 110) == 1.0
    assert math.isclose(lr_factor(60, 10, 110), 0.5)
    assert lr_factor(110, 10, 110) == lr_factor(500, 10, 110) == 0.0
    assert lr_factor(500, 10, None) == 1.0


def test_batches_carry_the_window_of_the_reference() -> None:
    # To = 2, Tp = 16: observations t-1, t and actions t-1 .. t+14 (the first step repeated at a start)
    algo = make(arrays())
    assert (algo.seq_history, algo.seq_length) == (1, 15)
    data = arrays()
    s = SequenceSampler(data, seq_length=algo.seq_length, batch_size=2, seed=0, history=algo.seq_history)
    b = s.gather(np.array([0, 5]))
    assert b.actions.shape == (2, 16, 7)
    torch.testing.assert_close(b.obs["object"][0, :2], torch.as_tensor(data.obs["object"][[0, 0]]))
    torch.testing.assert_close(b.obs["object"][1, :2], torch.as_tensor(data.obs["object"][[4, 5]]))


def test_receding_horizon_samples_every_ta_steps_per_env() -> None:
    algo = make(arrays())
    calls: list[int] = []
    inner = algo.sample_chunks

    def counting(obs: dict[str, torch.Tensor]) -> torch.Tensor:
        calls.append(next(iter(obs.values())).shape[0])
        return inner(obs)

    algo.sample_chunks = counting  # type: ignore[method-assign]
    torch.manual_seed(3)
    steps = [{"object": torch.randn(3, 4)} for _ in range(13)]
    algo.reset(3)
    for obs in steps[:8]:  # Ta = 8: one chunk for all three envs
        algo.act(obs)
    assert calls == [3]
    algo.reset_env(1)
    algo.act(steps[8])  # env 1 restarts; envs 0 and 2 start their second chunk: one batch of 3
    assert calls == [3, 3]
    for obs in steps[9:12]:
        algo.act(obs)
    algo.reset_env(2)
    algo.act(steps[12])  # only env 2 samples
    assert calls == [3, 3, 1]
    horizon = algo._horizon
    assert horizon is not None
    history = horizon.history["object"]
    torch.testing.assert_close(history[2], steps[12]["object"][2].expand(2, 4))  # a new episode: repeated
    torch.testing.assert_close(history[0], torch.stack([steps[11]["object"][0], steps[12]["object"][0]]))


def test_policy_checkpoints_carry_the_ema_and_the_noise_schedule(tmp_path: Path) -> None:
    data = arrays()
    algo = make(data)
    algo.train_step(SequenceSampler(data, seq_length=algo.seq_length, batch_size=4, seed=0, history=1).sample())
    cfg = config()
    path = save_checkpoint(
        tmp_path / "best.pt", algo, config=cfg.to_json(), env_args=None, epoch=1, with_optimizers=False
    )  # what best.pt and the evaluated checkpoints hold
    state = load_checkpoint(path).algo_state
    assert "optimizers" not in state and int(state["nets"]["ema.steps"]) == 1
    torch.testing.assert_close(state["noise_schedule"]["alphas_cumprod"], algo.train_schedule.alphas_cumprod)
    assert torch.equal(state["noise_schedule"]["sampler_timesteps"], torch.arange(90, -1, -10))  # DDIM, 10 steps
    other = make(data, [("algo_config.beta_schedule", "linear")])
    with pytest.raises(DemolearnError, match="noise schedule"):
        other.load_state_dict(state)


def test_actions_outside_unit_box_are_refused() -> None:
    data = arrays(actions=np.full((80, 7), 1.5, np.float32))
    algo = make(data)
    batch = SequenceSampler(data, seq_length=algo.seq_length, batch_size=4, seed=0, history=1).sample()
    with pytest.raises(DemolearnError, match=r"\[-1, 1\]"):
        algo.train_step(batch)


TARGET = np.array([0.5, -0.3, 0.8, 0.0, -0.7, 0.2, 0.9], np.float32)


@pytest.fixture(scope="module")
def constant_policy() -> tuple[DemoArrays, dict[str, Any]]:
    """A tiny model trained on data whose every action is TARGET (it predicts the clean chunk)."""
    torch.set_num_threads(1)
    data = arrays(actions=np.tile(TARGET, (80, 1)))
    algo = make(data, [*FAST, ("algo_config.sampler", "ddim"), ("algo_config.num_inference_steps", "10")])
    s = SequenceSampler(data, seq_length=algo.seq_length, batch_size=32, seed=0, history=algo.seq_history)
    for _ in range(150):
        algo.train_step(s.sample())
    return data, algo.state_dict()


@pytest.mark.parametrize(("sampler", "steps"), [("ddim", 10), ("ddpm", 100), ("ddpm", 20)])
def test_both_samplers_return_the_learned_chunk(
    sampler: str, steps: int, constant_policy: tuple[DemoArrays, dict[str, Any]]
) -> None:
    """The same weights through diffusers' DDIM and DDPM reverse processes give back TARGET."""
    data, state = constant_policy
    algo = make(data, [*FAST, ("algo_config.sampler", sampler), ("algo_config.num_inference_steps", str(steps))])
    algo.load_state_dict(state)
    torch.manual_seed(1)
    actions = algo.sample_chunks({"object": torch.as_tensor(data.obs["object"][:8, None]).expand(8, 2, 4)})
    assert actions.shape == (8, 16, 7)
    err = float((actions - torch.as_tensor(TARGET)).abs().max())
    untrained = make(data, [*FAST, ("algo_config.sampler", sampler), ("algo_config.num_inference_steps", str(steps))])
    torch.manual_seed(1)
    err0 = float((untrained.sample_chunks({"object": torch.zeros(8, 2, 4)}) - torch.as_tensor(TARGET)).abs().max())
    # measured: 0.14 for all three samplers, untrained 1.65 (the error of the model at k = 0)
    assert err < 0.3 < err0, f"{sampler} x {steps}: max error {err:.3f} (untrained {err0:.3f})"
