"""The algorithm contract, for every algorithm: train a few steps, save, reload, act identically.

Low-dim for every algorithm; image observations (a small camera, shallow conv trunk) for the four
the paper trains on images (BC, BC-RNN, BCQ, CQL), for BC-Transformer, IQL and TD3-BC, which robomimic trains on
either, and for Diffusion Policy. The round trip goes through the real checkpoint files:
`save_checkpoint` -> `load_checkpoint` (weights_only) -> `build_algo` from the file alone.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from demolearn.algos.base import Algo, algo_names
from demolearn.configs import apply_override
from demolearn.data.arrays import DemoArrays, low_dim_stats
from demolearn.data.sampler import SequenceSampler
from demolearn.train.build import algo_from_checkpoint, build_algo
from demolearn.train.checkpoint import load_checkpoint, save_checkpoint
from demolearn.train.config import ObsConfig, resolve_config

SIDE = 48
"""Image side for the image variant (crop 42)."""
SMALL: dict[str, list[tuple[str, str]]] = {
    # shrink each algorithm so a few steps take well under a second; the structure stays the paper's
    "bc": [("algo_config.actor_layers", "[32, 32]")],
    "bc_rnn": [("algo_config.rnn_hidden", "32")],
    "bc_transformer": [("algo_config.transformer.embed_dim", "32")],
    "hbc": [
        ("algo_config.actor.rnn_hidden", "32"),
        ("algo_config.planner.vae.encoder_layers", "[32]"),
        ("algo_config.planner.vae.decoder_layers", "[32]"),
        ("algo_config.planner.vae.prior_layers", "[32]"),
    ],
    "bcq": [
        ("algo_config.critic_layers", "[32]"),
        ("algo_config.vae.encoder_layers", "[32]"),
        ("algo_config.vae.decoder_layers", "[32]"),
    ],
    "cql": [("algo_config.critic_layers", "[32]"), ("algo_config.actor_layers", "[32]")],
    "iris": [
        ("algo_config.actor.rnn_hidden", "32"),
        ("algo_config.planner.vae.encoder_layers", "[32]"),
        ("algo_config.planner.vae.decoder_layers", "[32]"),
        ("algo_config.value.critic_layers", "[32]"),
    ],
    "iql": [
        ("algo_config.critic_layers", "[32]"),
        ("algo_config.value_layers", "[32]"),
        ("algo_config.actor_layers", "[32]"),
    ],
    "td3_bc": [("algo_config.critic_layers", "[32]"), ("algo_config.actor_layers", "[32]")],
    "diffusion_policy": [("algo_config.unet.down_dims", "[16, 32]"), ("algo_config.unet.step_embed_dim", "16")],
}
IMAGE_ALGOS = ("bc", "bc_rnn", "bc_transformer", "bcq", "cql", "iql", "td3_bc", "diffusion_policy")
CASES = [(a, "low_dim") for a in SMALL] + [(a, "image") for a in IMAGE_ALGOS]


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def synthetic(image: bool, n_eps: int = 6, length: int = 12, seed: int = 0) -> DemoArrays:
    """Episodes of a point moving toward a goal; reward and done at the last step."""
    rng = np.random.default_rng(seed)
    n = n_eps * length
    pos = rng.normal(size=(n, 3)).astype(np.float32)
    obs: dict[str, np.ndarray] = {"robot0_eef_pos": pos, "object": rng.normal(size=(n, 4)).astype(np.float32)}
    if image:
        obs["agentview_image"] = rng.integers(0, 256, size=(n, SIDE, SIDE, 3), dtype=np.uint8)
    nxt = {k: np.roll(v, -1, axis=0) for k, v in obs.items()}
    rewards = np.zeros(n, np.float32)
    rewards[length - 1 :: length] = 1.0
    return DemoArrays(
        path=Path("synthetic"),
        demo_names=[f"demo_{i}" for i in range(n_eps)],
        starts=np.arange(0, n, length),
        lengths=np.full(n_eps, length),
        obs=obs,
        actions=np.tanh(rng.normal(size=(n, 7))).astype(np.float32),
        rewards=rewards,
        dones=rewards.copy(),
        env_args=None,
        next_obs=nxt,
    )


def config(name: str, obs_space: str) -> Any:
    rgb = ("agentview_image",) if obs_space == "image" else ()
    cfg = resolve_config(
        algo=name,
        dataset="synthetic.hdf5",
        obs_space=obs_space,
        obs=ObsConfig(low_dim=("robot0_eef_pos", "object"), rgb=rgb, image_encoder="shallow_conv"),
    )
    for key, value in SMALL[name]:
        cfg = apply_override(cfg, key, value)
    return cfg


def rollout(algo: Algo, obs: dict[str, torch.Tensor], steps: int = 3) -> torch.Tensor:
    torch.manual_seed(5)
    algo.reset(obs["robot0_eef_pos"].shape[0])
    return torch.stack([algo.act({k: v + 0 * i for k, v in obs.items()}) for i in range(steps)])


def test_every_registered_algorithm_is_covered() -> None:
    assert (
        set(SMALL)
        == set(algo_names())
        == {"bc", "bc_rnn", "bc_transformer", "hbc", "bcq", "cql", "iris", "iql", "td3_bc", "diffusion_policy"}
    )


@pytest.mark.parametrize(("name", "obs_space"), CASES, ids=[f"{a}-{o}" for a, o in CASES])
def test_train_save_reload_act_identically(name: str, obs_space: str, tmp_path: Path) -> None:
    data = synthetic(image=obs_space == "image")
    cfg = config(name, obs_space)
    torch.manual_seed(0)
    algo = build_algo(cfg, data.obs_specs(), data.action_dim, low_dim_stats(data))
    sampler = SequenceSampler(
        data, seq_length=algo.seq_length, batch_size=8, seed=0, goal_offset=algo.goal_offset, history=algo.seq_history
    )
    before = {k: v.detach().clone() for k, v in algo.nets.state_dict().items()}
    for _ in range(3):
        info = algo.train_step(sampler.sample())
        assert info and all(np.isfinite(v) for v in info.values()), info
    changed = [
        k for k, v in algo.nets.state_dict().items() if v.dtype.is_floating_point and not torch.equal(v, before[k])
    ]
    assert changed, "three training steps changed no weight"

    path = save_checkpoint(tmp_path / "ckpt.pt", algo, config=cfg.to_json(), env_args=None, epoch=1)
    restored = algo_from_checkpoint(load_checkpoint(path))
    assert type(restored) is type(algo)

    rng = np.random.default_rng(9)
    idx = rng.integers(0, data.num_samples, 4)
    obs = {k: torch.as_tensor(v[idx]) for k, v in data.obs.items()}
    algo.nets.eval()
    expected = rollout(algo, obs)
    assert expected.shape == (3, 4, data.action_dim) and torch.isfinite(expected).all()
    assert torch.equal(rollout(restored, obs), expected)
    assert expected.abs().max() <= 1.0 + 1e-6
