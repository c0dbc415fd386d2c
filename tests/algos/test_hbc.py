"""HBC (demolearn/algos/hbc.py) and its cVAE (demolearn/models/vae.py).

The learning tests use a 2-D point mass, p' = p + 0.1 a, whose demonstrator drives toward a
target, a = clip(5 (target - p)) + noise; rollouts use the same known dynamics.
"""

from __future__ import annotations

import dataclasses
import io
from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np
import pytest
import torch

from demolearn.algos.base import get_algo
from demolearn.algos.hbc import HBC, HBCConfig, PlannerConfig, default_actor
from demolearn.algos.presets import ObsSpace
from demolearn.data.arrays import DemoArrays, Modality, ObsKeySpec, low_dim_stats
from demolearn.data.sampler import SequenceSampler
from demolearn.errors import DemolearnError
from demolearn.models.heads import HeadKind
from demolearn.models.vae import ConditionalVAE, PriorKind, VAEConfig, log_normal
from demolearn.train.config import resolve_config

STEP = 0.1
"""Point-mass displacement per unit action."""
REACHED = 0.1
"""Success: the point comes this close to its target."""


def pointmass(num_demos: int = 200, length: int = 40, *, observe_target: bool, seed: int = 0) -> DemoArrays:
    """Demos from uniform starts to uniform targets in [-1, 1]^2; obs `pos` (and `target`)."""
    rng = np.random.default_rng(seed)
    pos, tgt, act = [], [], []
    for _ in range(num_demos):
        p, g = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2)
        for _ in range(length):
            a = np.clip(np.clip(5.0 * (g - p), -1, 1) + rng.normal(0.0, 0.1, 2), -1, 1)
            pos.append(p.copy())
            tgt.append(g)
            act.append(a)
            p = p + STEP * a
    n = num_demos * length
    obs = {"pos": np.asarray(pos, np.float32)}
    if observe_target:
        obs["target"] = np.asarray(tgt, np.float32)
    return DemoArrays(
        path=Path("pointmass"),
        demo_names=[f"demo_{i}" for i in range(num_demos)],
        starts=np.arange(0, n, length),
        lengths=np.full(num_demos, length),
        obs=obs,
        actions=np.asarray(act, np.float32),
        rewards=np.zeros(n, np.float32),
        dones=np.zeros(n, np.float32),
        env_args=None,
    )


def small_config(**vae: object) -> HBCConfig:
    """The paper's HBC with networks shrunk to run in seconds on one core."""
    vae_cfg = VAEConfig(
        **{
            "latent_dim": 4,
            "encoder_layers": (64, 64),
            "decoder_layers": (64, 64),
            "prior_layers": (64, 64),
            "prior_modes": 3,
            **vae,
        }
    )  # type: ignore[arg-type]
    return HBCConfig(planner=PlannerConfig(vae=vae_cfg), actor=dataclasses.replace(default_actor(), rnn_hidden=64))


def make_hbc(arrays: DemoArrays, cfg: HBCConfig) -> HBC:
    return HBC(cfg, arrays.obs_specs(), arrays.action_dim, low_dim_stats(arrays))


def train(algo: HBC, arrays: DemoArrays, steps: int, batch_size: int = 32) -> dict[str, float]:
    sampler = SequenceSampler(
        arrays, seq_length=algo.seq_length, batch_size=batch_size, seed=0, goal_offset=algo.goal_offset
    )
    metrics: dict[str, float] = {}
    for _ in range(steps):
        metrics = algo.train_step(sampler.sample())
    return metrics


def rollout(algo: HBC, start: np.ndarray, target: np.ndarray, *, observe_target: bool, horizon: int = 60) -> np.ndarray:
    """Closed-loop point-mass episodes in parallel envs; which ones reached their target."""
    p = start.astype(np.float32)
    reached = np.zeros(len(p), bool)
    algo.reset(len(p))
    for _ in range(horizon):
        obs = {"pos": torch.from_numpy(p)}
        if observe_target:
            obs["target"] = torch.from_numpy(target.astype(np.float32))
        p = p + STEP * np.clip(algo.act(obs).numpy(), -1, 1)
        reached |= np.linalg.norm(p - target, axis=-1) < REACHED
    return reached


@pytest.fixture(autouse=True, scope="module")
def one_thread() -> Iterator[None]:
    """The learning tests are sized for one core."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


# ---------------------------------------------------------------------------------- config


def test_defaults_and_presets_match_the_paper_table() -> None:
    ph = resolve_config(algo="hbc", dataset="", preset="ph").algo_config
    assert isinstance(ph, HBCConfig)
    vae = ph.planner.vae
    assert (ph.planner.lr, vae.kl_weight, vae.latent_dim, vae.prior) == (1e-3, 5e-4, 16, PriorKind.GMM)
    assert vae.encoder_layers == vae.decoder_layers == vae.prior_layers == (1024, 1024)
    assert (ph.actor.lr, ph.actor.rnn_hidden, ph.actor.actor_layers) == (1e-3, 400, ())
    assert ph.actor.head.kind is HeadKind.DETERMINISTIC  # unimodal low-level policy (robomimic)
    assert ph.subgoal_horizon == ph.subgoal_update_interval == 10
    mg = resolve_config(algo="hbc", dataset="", preset="mg").algo_config
    assert (mg.actor.rnn_hidden, mg.actor.actor_layers) == (100, (1024, 1024))
    assert get_algo("hbc") is HBC
    assert not any(key.obs is ObsSpace.IMAGE for key in HBC.presets)


def test_image_observations_are_refused() -> None:
    specs = [
        ObsKeySpec("robot0_eef_pos", (3,), Modality.LOW_DIM),
        ObsKeySpec("agentview_image", (84, 84, 3), Modality.RGB),
    ]
    with pytest.raises(DemolearnError, match="low-dim"):
        HBC(small_config(), specs, 7, {}, image_encoder_factory=lambda spec: None)


# ---------------------------------------------------------------------------------- cVAE


@pytest.mark.parametrize("prior", [PriorKind.STANDARD, PriorKind.GMM])
def test_cvae_shapes_and_kl(prior: PriorKind) -> None:
    torch.manual_seed(0)
    vae = ConditionalVAE(
        3,
        2,
        VAEConfig(
            latent_dim=2, encoder_layers=(16,), decoder_layers=(16,), prior_layers=(16,), prior=prior, prior_modes=1
        ),
    )
    x, c = torch.randn(5, 3), torch.randn(5, 2)
    losses = vae.loss(x, c)
    assert set(losses) == {"loss", "reconstruction", "kl"}
    assert vae.sample(c, 7).shape == (5, 7, 3)
    # the KL estimate log q(z) - log p(z), averaged over many z ~ q, matches the closed form
    mean, logvar = vae.encode(x, c)
    if prior is PriorKind.GMM:
        pm, plv, _ = vae.prior_params(c)
        pm, plv = pm[:, 0], plv[:, 0]
    else:
        pm, plv = torch.zeros_like(mean), torch.zeros_like(mean)
    closed = 0.5 * (plv - logvar + (logvar.exp() + (mean - pm) ** 2) / plv.exp() - 1).sum(-1)
    z = mean + torch.randn(20000, *mean.shape) * (0.5 * logvar).exp()  # (S, B, L) samples of q
    if prior is PriorKind.GMM:
        estimate = vae.kl(mean, logvar, z, c).mean(0)  # one-sample estimates, averaged
    else:
        torch.testing.assert_close(vae.kl(mean, logvar, z[0], c), closed)  # closed form used directly
        estimate = (log_normal(z, mean, logvar) - log_normal(z, pm, plv)).mean(0)
    torch.testing.assert_close(estimate, closed, atol=0.05, rtol=0.05)


def test_gmm_prior_samples_come_from_its_modes(monkeypatch: pytest.MonkeyPatch) -> None:
    vae = ConditionalVAE(
        3, 2, VAEConfig(latent_dim=2, encoder_layers=(8,), decoder_layers=(8,), prior_layers=(8,), prior_modes=3)
    )
    means = torch.tensor([[[5.0, 5.0], [-5.0, 0.0], [0.0, -5.0]]]).expand(4, 3, 2)
    logvars = torch.full((4, 3, 2), -8.0)
    logw = torch.log(torch.tensor([[0.5, 0.5, 1e-9]])).expand(4, 3)
    monkeypatch.setattr(vae, "prior_params", lambda cond: (means, logvars, logw))
    torch.manual_seed(0)
    z = vae.sample_latent(torch.zeros(4, 2), 400)  # (B, n, L)
    nearest = (z[:, :, None] - means[:, None]).norm(dim=-1).min(-1)
    assert float(nearest.values.max()) < 0.2  # every draw sits on a mode (std 0.018)
    share = torch.stack([(nearest.indices == k).float().mean() for k in range(3)])
    torch.testing.assert_close(share, torch.tensor([0.5, 0.5, 0.0]), atol=0.06, rtol=0)


# ---------------------------------------------------------------------------------- persistence, resets


def test_trained_state_roundtrip_gives_identical_actions() -> None:
    torch.manual_seed(0)
    data = pointmass(20, 20, observe_target=True)
    algo = make_hbc(data, small_config())
    metrics = train(algo, data, steps=3, batch_size=8)
    assert {"loss", "planner_loss", "planner_reconstruction", "planner_kl", "actor_loss"} <= set(metrics)
    assert metrics["loss"] == pytest.approx(metrics["planner_loss"] + metrics["actor_loss"], rel=1e-5)
    buf = io.BytesIO()
    torch.save(algo.state_dict(), buf)
    buf.seek(0)
    torch.manual_seed(123)  # a different initialization
    clone = make_hbc(data, small_config())
    clone.load_state_dict(torch.load(buf, weights_only=True))

    obs = {"pos": torch.rand(4, 2) * 2 - 1, "target": torch.rand(4, 2) * 2 - 1}
    runs = []
    for model in (algo, clone):
        torch.manual_seed(7)
        model.reset(4)
        runs.append(torch.stack([model.act(obs) for _ in range(12)]))  # crosses a replanning step
    torch.testing.assert_close(runs[0], runs[1], rtol=0, atol=0)
    for name, param in algo.nets.state_dict().items():
        torch.testing.assert_close(param, clone.nets.state_dict()[name], rtol=0, atol=0)


def test_reset_env_replans_only_that_env() -> None:
    torch.manual_seed(0)
    data = pointmass(10, 20, observe_target=True)
    algo = make_hbc(data, small_config())
    obs = {"pos": torch.zeros(3, 2), "target": torch.ones(3, 2)}
    algo.reset(3)
    algo.act(obs)
    first = algo.current_subgoals
    for _ in range(3):
        algo.act(obs)
    assert torch.equal(algo.current_subgoals, first)  # no replanning before the interval
    algo.reset_env(1)
    algo.act(obs)
    now = algo.current_subgoals
    assert torch.equal(now[[0, 2]], first[[0, 2]])
    assert not torch.equal(now[1], first[1])  # env 1 restarted and drew a new subgoal


# ---------------------------------------------------------------------------------- learning


@pytest.fixture(scope="module")
def reacher() -> HBC:
    """HBC trained on demos whose observations include the target."""
    torch.manual_seed(0)
    data = pointmass(observe_target=True)
    algo = make_hbc(data, small_config())
    train(algo, data, steps=400)
    return algo


@pytest.mark.slow
def test_planner_subgoals_head_for_the_target(reacher: HBC) -> None:
    rng = np.random.default_rng(1)
    pos, tgt = (torch.tensor(rng.uniform(-1, 1, (200, 2)), dtype=torch.float32) for _ in range(2))
    torch.manual_seed(0)
    subgoal = reacher.planner.to_obs(reacher.plan({"pos": pos, "target": tgt}))
    far = (tgt - pos).norm(dim=-1) > 0.3
    cos = torch.nn.functional.cosine_similarity(subgoal["pos"] - pos, tgt - pos, dim=-1)[far]
    assert float((cos > 0.9).float().mean()) >= 0.9
    # a subgoal 10 steps ahead moves about min(1, distance) along each axis: not a tiny step
    moved = (subgoal["pos"] - pos).norm(dim=-1)[far]
    assert float(moved.median()) > 0.3
    assert float((subgoal["target"] - tgt).abs().max()) < 0.3  # the constant target is predicted too


@pytest.mark.slow
def test_closed_loop_reaches_the_target(reacher: HBC) -> None:
    rng = np.random.default_rng(2)
    start, target = rng.uniform(-1, 1, (100, 2)), rng.uniform(-1, 1, (100, 2))
    torch.manual_seed(0)
    reached = rollout(reacher, start, target, observe_target=True)
    assert reached.mean() >= 0.8


class OracleChooser(HBC):
    """IRIS-style subgoal selection: N candidates, kept is the one a value function ranks best;
    here the "value" is minus the distance to a target the policy itself never observes."""

    targets = torch.zeros(0, 2)

    @property
    def num_subgoal_samples(self) -> int:
        return 64

    def choose_subgoal(self, obs: Mapping[str, torch.Tensor], candidates: torch.Tensor) -> torch.Tensor:
        value = -(self.planner.to_obs(candidates)["pos"] - self.targets[:, None]).norm(dim=-1)
        return candidates[torch.arange(candidates.shape[0]), value.argmax(1)]


@pytest.mark.slow
def test_actor_follows_chosen_subgoals_when_the_target_is_hidden() -> None:
    """With the target unobserved only subgoal selection can steer: an oracle chooser reaches it,
    HBC's single planner sample wanders (so the actor really follows its subgoals)."""
    torch.manual_seed(0)
    data = pointmass(observe_target=False)
    algo = OracleChooser(small_config(), data.obs_specs(), data.action_dim, low_dim_stats(data))
    train(algo, data, steps=400)
    rng = np.random.default_rng(3)
    start, target = rng.uniform(-1, 1, (100, 2)), rng.uniform(-1, 1, (100, 2))
    algo.targets = torch.tensor(target, dtype=torch.float32)  # every env replans at the same steps
    torch.manual_seed(0)
    oracle = rollout(algo, start, target, observe_target=False)
    plain = HBC(algo.config, algo.obs_specs, algo.action_dim, algo.obs_stats)
    plain.load_state_dict(algo.state_dict())
    torch.manual_seed(0)
    single = rollout(plain, start, target, observe_target=False)
    assert oracle.mean() >= 0.8
    assert single.mean() <= 0.3
