"""BCQ, CQL, IRIS, IQL and TD3-BC: checkpoint round trips, presets, and learning on offline problems with a
known answer.

The learning problems mix rewarded and unrewarded behaviour in equal parts from the same states,
so that behavioral cloning (the control, `demolearn.algos.bc`) reproduces both about half the
time, while a value-based method has to pick the rewarded one. In both problems the reward comes
only at the end of an episode, so the decision at the first step is scored through bootstrapped
targets (target networks, `next_obs`, dones), not through the immediate reward.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from demolearn.algos.base import Algo, Stats, get_algo
from demolearn.algos.presets import ObsSpace, PresetKey, Profile, find_preset
from demolearn.configs import from_dict, merge_dict, to_dict
from demolearn.data.arrays import DemoArrays
from demolearn.data.sampler import Batch, SequenceSampler
from demolearn.envs.tasks import DatasetType

SMALL = (32, 32)
SMALL_VAE = {"latent_dim": 2, "encoder_layers": SMALL, "decoder_layers": SMALL, "prior_layers": SMALL}
# small networks, fast learning rates and fast targets so that a few hundred steps suffice
BCQ_FAST: dict[str, Any] = {
    "critic_layers": SMALL,
    "actor_layers": SMALL,
    "gmm_layers": SMALL,
    "critic_lr": 3e-3,
    "action_sampler_lr": 3e-3,
    "target_tau": 0.1,
    "vae": SMALL_VAE,
}
CQL_FAST: dict[str, Any] = {
    "critic_layers": SMALL,
    "actor_layers": SMALL,
    "critic_lr": 3e-3,
    "actor_lr": 3e-3,
    "target_tau": 0.1,
    "num_random_actions": 4,
}
HBC_FAST: dict[str, Any] = {
    "subgoal_update_interval": 3,
    "actor": {"seq_length": 3, "rnn_horizon": 3, "rnn_hidden": 32, "lr": 3e-3},
    "planner": {"lr": 3e-3, "vae": SMALL_VAE},
}
IRIS_FAST: dict[str, Any] = {
    **HBC_FAST,
    "num_subgoal_samples": 50,
    "value": {
        "critic_lr": 3e-3,
        "action_sampler_lr": 3e-3,
        "target_tau": 0.1,
        "critic_layers": SMALL,
        "vae": SMALL_VAE,
    },
}
BC_FAST: dict[str, Any] = {"actor_layers": SMALL, "lr": 3e-3}
IQL_FAST: dict[str, Any] = {
    "critic_layers": SMALL,
    "value_layers": SMALL,
    "actor_layers": SMALL,
    "critic_lr": 3e-3,
    "value_lr": 3e-3,
    "actor_lr": 3e-3,
    "target_tau": 0.1,
}
TD3_BC_FAST: dict[str, Any] = {
    "critic_layers": SMALL,
    "actor_layers": SMALL,
    "critic_lr": 3e-3,
    "actor_lr": 3e-3,
    "target_tau": 0.1,
}


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


# --------------------------------------------------------------------------- synthetic datasets
def _arrays(
    name: str,
    lengths: int,
    obs: list[np.ndarray],
    nxt: list[np.ndarray],
    acts: list[np.ndarray],
    rews: list[float],
    dns: list[float],
) -> DemoArrays:
    n_eps = len(obs) // lengths
    return DemoArrays(
        path=Path(name),
        demo_names=[f"demo_{i}" for i in range(n_eps)],
        starts=np.arange(0, len(obs), lengths),
        lengths=np.full(n_eps, lengths),
        obs={"state": np.asarray(obs, np.float32)},
        actions=np.clip(np.asarray(acts, np.float32), -1.0, 1.0),
        rewards=np.asarray(rews, np.float32),
        dones=np.asarray(dns, np.float32),
        env_args=None,
        next_obs={"state": np.asarray(nxt, np.float32)},
    )


def fork_data(n_eps: int = 400, seed: int = 0) -> DemoArrays:
    """Two-step episodes from state (c, 0, 0): the first action moves in direction sign(c) (half the
    episodes, rewarded at the second step) or the other way (half, unrewarded); the state after it
    records the move, and the second action is random. Only bootstrapping through Q(s1, .) can score
    the first action. Actions are 2-D; the second component is uniform noise."""
    rng = np.random.default_rng(seed)
    obs, nxt, acts, rews, dns = [], [], [], [], []
    for i in range(n_eps):
        c = rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 1.0)
        good = i % 2 == 0
        d = np.sign(c) * (1.0 if good else -1.0)
        a0 = np.array([0.6 * d + rng.normal(0, 0.1), rng.uniform(-0.5, 0.5)])
        a1 = np.array([rng.uniform(-0.8, 0.8), rng.uniform(-0.5, 0.5)])  # the second action does not matter
        o0, o1, o2 = np.array([c, 0.0, 0.0]), np.array([c, a0[0], 1.0]), np.array([c, a0[0] + a1[0], 2.0])
        obs += [o0, o1]
        nxt += [o1, o2]
        acts += [a0, a1]
        rews += [0.0, float(good)]
        dns += [0.0, 1.0]
    return _arrays("fork", 2, obs, nxt, acts, rews, dns)


WALK_LEN = 6


def walk_data(n_eps: int = 300, seed: int = 0) -> DemoArrays:
    """A 1-D point mass, state (x, c) with c = +-1: half the 6-step episodes walk in direction c and are
    rewarded at the end, half walk the other way and are not."""
    rng = np.random.default_rng(seed)
    obs, nxt, acts, rews, dns = [], [], [], [], []
    for i in range(n_eps):
        c = float(rng.choice([-1.0, 1.0]))
        d = c if i % 2 == 0 else -c
        x = rng.uniform(-0.2, 0.2)
        for t in range(WALK_LEN):
            a = np.array([0.5 * d + rng.normal(0, 0.05), rng.uniform(-0.3, 0.3)])
            obs.append(np.array([x, c]))
            x = x + 0.2 * a[0]
            nxt.append(np.array([x, c]))
            acts.append(a)
            rews.append(float(i % 2 == 0 and t == WALK_LEN - 1))
            dns.append(float(t == WALK_LEN - 1))
    return _arrays("walk", WALK_LEN, obs, nxt, acts, rews, dns)


def fork_test_states(n: int = 200) -> tuple[torch.Tensor, np.ndarray]:
    rng = np.random.default_rng(123)
    c = rng.choice([-1.0, 1.0], n) * rng.uniform(0.5, 1.0, n)
    return torch.tensor(np.stack([c, 0 * c, 0 * c], 1), dtype=torch.float32), np.sign(c)


def walk_test_states(n: int = 200) -> tuple[torch.Tensor, np.ndarray]:
    rng = np.random.default_rng(123)
    c, x = rng.choice([-1.0, 1.0], n), rng.uniform(-0.2, 0.2, n)
    return torch.tensor(np.stack([x, c], 1), dtype=torch.float32), c


# --------------------------------------------------------------------------- helpers
def stats(data: DemoArrays) -> Stats:
    o = data.obs["state"]
    return {"state": (o.mean(0).tolist(), (o.std(0) + 1e-6).tolist())}


def make_algo(name: str, overrides: dict[str, Any], data: DemoArrays) -> Algo:
    cls = get_algo(name)
    cfg: Any = from_dict(cls.config_cls, merge_dict(to_dict(cls.config_cls()), overrides))
    return cls(cfg, data.obs_specs(), data.action_dim, stats(data))


def train(
    name: str, overrides: dict[str, Any], data: DemoArrays, steps: int, seed: int = 0, batch_size: int = 64
) -> Algo:
    torch.manual_seed(seed)
    algo = make_algo(name, overrides, data)
    sampler = SequenceSampler(
        data, seq_length=algo.seq_length, batch_size=batch_size, seed=seed, goal_offset=algo.goal_offset
    )
    for _ in range(steps):
        info = algo.train_step(sampler.sample())
        assert all(np.isfinite(v) for v in info.values()), info
    return algo


def rewarded_rate(algo: Algo, states: torch.Tensor, rewarded_sign: np.ndarray) -> float:
    """Fraction of test states whose first action moves in the rewarded direction."""
    algo.reset(states.shape[0])
    actions = algo.act({"state": states}).numpy()
    return float(np.mean(np.sign(actions[:, 0]) == rewarded_sign))


# --------------------------------------------------------------------------- checkpoints
ROUND_TRIP = [
    ("bcq", BCQ_FAST),
    ("bcq", {**BCQ_FAST, "action_sampler": "gmm", "use_actor": True}),
    ("bcq", {**BCQ_FAST, "vae": {**SMALL_VAE, "prior": "gmm"}}),
    ("cql", CQL_FAST),
    ("cql", {**CQL_FAST, "bc_start_steps": 2, "lagrange_threshold": None}),
    ("iris", IRIS_FAST),
    ("iris", {**IRIS_FAST, "value": {**IRIS_FAST["value"], "use_actor": True}}),
    ("iql", IQL_FAST),
    ("iql", {**IQL_FAST, "head": {"kind": "gmm", "min_std": 1e-4}}),
    ("td3_bc", TD3_BC_FAST),
]


@pytest.mark.parametrize(("name", "overrides"), ROUND_TRIP, ids=lambda x: x if isinstance(x, str) else "")
def test_state_dict_round_trip_gives_identical_actions(name: str, overrides: dict[str, Any]) -> None:
    data = walk_data(n_eps=20)
    trained = train(name, overrides, data, steps=4, batch_size=16)
    buf = io.BytesIO()
    torch.save(trained.state_dict(), buf)
    buf.seek(0)
    state = torch.load(buf, weights_only=True)  # tensors and plain values only: nothing pickled

    torch.manual_seed(99)  # a different initialization
    fresh = make_algo(name, overrides, data)
    states, _ = walk_test_states(8)

    def two_steps(algo: Algo) -> torch.Tensor:
        torch.manual_seed(7)
        algo.reset(8)
        return torch.stack([algo.act({"state": states}), algo.act({"state": states + 0.01})])

    before = two_steps(fresh)
    fresh.load_state_dict(state)
    expected = two_steps(trained)
    assert torch.equal(two_steps(fresh), expected)
    assert not torch.equal(before, expected), "an untrained instance should act differently"
    # the optimizers came back too: one more identical step on both keeps them identical
    batch = SequenceSampler(
        data, seq_length=trained.seq_length, batch_size=16, seed=5, goal_offset=trained.goal_offset
    ).sample()
    for algo in (trained, fresh):
        torch.manual_seed(11)
        algo.train_step(batch)
    assert torch.equal(two_steps(fresh), two_steps(trained))


# --------------------------------------------------------------------------- presets and pieces
@pytest.mark.parametrize("name", ["bcq", "cql", "iris", "iql", "td3_bc"])
def test_every_preset_builds_a_valid_config(name: str) -> None:
    cls = get_algo(name)
    assert cls.presets, f"{name} has no paper presets"
    for key, preset in cls.presets.items():
        cfg: Any = from_dict(cls.config_cls, merge_dict(to_dict(cls.config_cls()), preset.algo))
        assert isinstance(cfg, cls.config_cls), key


def test_presets_carry_the_paper_values() -> None:
    bcq, cql, iris = get_algo("bcq"), get_algo("cql"), get_algo("iris")

    def cfg(cls: type[Algo], key: tuple[str, str]) -> Any:
        preset = cls.presets[PresetKey(ObsSpace(key[0]), DatasetType(key[1]), Profile.PAPER)]
        return from_dict(cls.config_cls, merge_dict(to_dict(cls.config_cls()), preset.algo))

    ph, mh, mg = (cfg(bcq, ("low_dim", d)) for d in ("ph", "mh", "mg"))
    assert (ph.critic_lr, ph.target_tau, ph.vae.kl_weight, ph.vae.latent_dim, ph.use_actor) == (
        1e-4,
        5e-4,
        0.05,
        14,
        False,
    )
    assert (mh.critic_layers, mh.vae.kl_weight, mh.vae.prior.value) == ((1024, 1024), 0.5, "gmm")
    assert (mg.critic_lr, mg.action_sampler_lr, mg.target_tau, mg.use_actor) == (1e-3, 1e-3, 5e-3, True)
    assert (ph.num_action_samples, ph.num_action_samples_rollout, ph.perturbation_scale) == (10, 100, 0.05)
    c = cfg(cql, ("image", "ph"))
    assert (c.critic_lr, c.actor_lr) == (1e-4, 1e-4)
    low = cfg(cql, ("low_dim", "mg"))
    assert (low.critic_lr, low.actor_lr, low.lagrange_threshold, low.deterministic_backup) == (1e-3, 3e-4, 5.0, True)
    assert find_preset(cql.presets, ObsSpace.LOW_DIM, DatasetType.PH, Profile.PAPER).train == {"batch_size": 1024}
    assert find_preset(cql.presets, ObsSpace.IMAGE, DatasetType.MH, Profile.PAPER).train == {"batch_size": 8}
    from demolearn.train.config import resolve_config

    def sched(**kw: str) -> tuple[int, int]:
        t = resolve_config(algo="cql", dataset="d.hdf5", **kw).train  # type: ignore[arg-type]
        return t.batch_size, t.num_epochs

    # the paper's batch on the paper's schedule; the quick profile's low-dim CQL: batch 256, 30 x 100 steps
    assert sched(profile="paper", preset="mg") == (1024, 2000) and sched(profile="paper", obs_space="image") == (8, 600)
    assert sched(preset="mh") == (256, 30) and sched(obs_space="image", preset="ph") == (8, 10)
    i_ph, i_mh, i_mg = (cfg(iris, ("low_dim", d)) for d in ("ph", "mh", "mg"))
    assert (i_ph.value.critic_lr, i_ph.value.vae.kl_weight, i_ph.num_subgoal_samples) == (1e-3, 0.5, 100)
    assert (i_mh.value.critic_lr, i_mh.value.vae.kl_weight) == (1e-4, 0.05)
    assert (i_mg.value.target_tau, i_mg.value.use_actor) == (5e-3, True)


def test_iris_high_level_transition_stops_at_the_first_done() -> None:
    data = walk_data(n_eps=4)
    iris = make_algo("iris", IRIS_FAST, data)
    b, t = 3, 3
    rewards = torch.tensor([[0.0, 1.0, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    dones = torch.tensor([[0.0, 1.0, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    mask = torch.tensor([[1.0, 1.0, 0.0], [1.0, 1.0, 1.0], [1.0, 1.0, 1.0]])  # row 0: episode ends at step 1
    obs = {"state": torch.zeros(b, t, 2)}
    batch = Batch(obs, torch.zeros(b, t, 2), rewards, dones, mask, obs, {"state": torch.ones(b, 2)})
    _, subgoal, reward, done, _ = iris.value_transition(batch)  # type: ignore[attr-defined]
    g = 0.99
    assert torch.allclose(reward, torch.tensor([g, 0.0, g**2]))
    assert torch.equal(done, torch.tensor([1.0, 0.0, 1.0]))
    assert subgoal.shape == (b, 2)
    assert iris.value_discount == pytest.approx(g**3)  # type: ignore[attr-defined]


# --------------------------------------------------------------------------- learning
@pytest.fixture(scope="module")
def fork() -> DemoArrays:
    return fork_data()


@pytest.fixture(scope="module")
def walk() -> DemoArrays:
    return walk_data()


@pytest.fixture(scope="module")
def bc_fork_rate(fork: DemoArrays) -> float:
    return rewarded_rate(train("bc", BC_FAST, fork, steps=300), *fork_test_states())


@pytest.mark.slow
def test_bc_control_cannot_separate_the_fork(bc_fork_rate: float) -> None:
    assert bc_fork_rate <= 0.7


@pytest.mark.slow
def test_bcq_picks_the_rewarded_branch(fork: DemoArrays, bc_fork_rate: float) -> None:
    rate = rewarded_rate(train("bcq", BCQ_FAST, fork, steps=200), *fork_test_states())
    assert rate >= 0.9, f"BCQ chose the rewarded branch in {rate:.0%} of states (BC: {bc_fork_rate:.0%})"


@pytest.mark.slow
def test_cql_picks_the_rewarded_branch(fork: DemoArrays, bc_fork_rate: float) -> None:
    rate = rewarded_rate(train("cql", CQL_FAST, fork, steps=200), *fork_test_states())
    assert rate >= 0.9, f"CQL chose the rewarded branch in {rate:.0%} of states (BC: {bc_fork_rate:.0%})"


@pytest.mark.slow
def test_iql_picks_the_rewarded_branch(fork: DemoArrays, bc_fork_rate: float) -> None:
    rate = rewarded_rate(train("iql", IQL_FAST, fork, steps=300), *fork_test_states())
    assert rate >= 0.9, f"IQL chose the rewarded branch in {rate:.0%} of states (BC: {bc_fork_rate:.0%})"


@pytest.mark.slow
def test_td3_bc_picks_the_rewarded_branch(fork: DemoArrays, bc_fork_rate: float) -> None:
    rate = rewarded_rate(train("td3_bc", TD3_BC_FAST, fork, steps=300), *fork_test_states())
    assert rate >= 0.9, f"TD3-BC chose the rewarded branch in {rate:.0%} of states (BC: {bc_fork_rate:.0%})"


@pytest.mark.slow
def test_iris_plans_towards_the_rewarded_side(walk: DemoArrays) -> None:
    bc_rate = rewarded_rate(train("bc", BC_FAST, walk, steps=300), *walk_test_states())
    assert bc_rate <= 0.7, f"control: BC moved the rewarded way in {bc_rate:.0%} of states"
    rate = rewarded_rate(train("iris", IRIS_FAST, walk, steps=250), *walk_test_states())
    assert rate >= 0.9, f"IRIS moved the rewarded way in {rate:.0%} of states (BC: {bc_rate:.0%})"
