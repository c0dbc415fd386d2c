"""MG checkpoints (`demos.mg`): graded noise and plan errors, Gaussian residuals, the paper's mix.

The residual tests run the real Lift demonstrator in robosuite and compare each recorded action
with the demonstrator's own; the mix tests generate small MG datasets through `build_dataset`.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import h5py
import numpy as np
import pytest

from demolearn.data.info import dataset_info
from demolearn.demos.cli import build_dataset
from demolearn.demos.mg import MG_TASKS, ActionSampler, CheckpointPolicy, Ramp
from demolearn.demos.recipes import make_jobs
from demolearn.demos.scripted.base import gripper_dims
from demolearn.demos.scripted.lift import LiftDemonstrator
from demolearn.envs.robosuite_env import RobosuiteEnv

MIX_BAND = 0.2
"""Half-width of the accepted band around the target mix. The files are small (2 rollouts per
checkpoint), so one binomial std of their mix is ~0.08 (Can) to 0.14 (Lift); the seed is fixed."""


def test_noise_and_plan_errors_fall_with_skill_across_the_checkpoints() -> None:
    for task, mg in MG_TASKS.items():
        ckpts = [mg.checkpoint(i) for i in range(len(mg.skills))]
        stds = [c.noise_std for c in ckpts]
        assert stds == sorted(stds, reverse=True) and len(set(stds)) == len(stds), task
        assert all(c.profile.miss_grasp_prob == 0 for c in ckpts)  # zero-mean plan errors only
        for name in ("grasp_offset", "release_prob"):
            values = [getattr(c.profile, name) for c in ckpts]
            assert values == sorted(values, reverse=True) and values[0] > values[-1], (task, name)
        speeds = [c.profile.speed for c in ckpts]
        assert speeds == sorted(speeds) and speeds[0] < speeds[-1], task
    assert len(MG_TASKS["lift"].skills) == 5 and len(MG_TASKS["can"].skills) == 13  # the paper's counts
    assert Ramp(0.6, 0.06, geometric=True)(0.5) == pytest.approx(0.6 * 0.1**0.5)


def test_action_sampler_is_stationary_ar1_with_the_stated_std_and_correlation() -> None:
    sampler = ActionSampler(0.2, 0.3, np.random.default_rng(0), 7)
    eps = np.stack([sampler(np.zeros(7)) for _ in range(6000)])
    assert np.std(eps[:100]) == pytest.approx(0.2, rel=0.2)  # stationary from the first step
    assert np.std(eps) == pytest.approx(0.2, rel=0.05)
    lag1 = np.mean([np.corrcoef(eps[:-1, d], eps[1:, d])[0, 1] for d in range(7)])
    assert lag1 == pytest.approx(0.3, abs=0.05)


@pytest.fixture(scope="module")
def lift_env() -> Iterator[RobosuiteEnv]:
    env = RobosuiteEnv.for_task("lift")
    yield env
    env.close()


def _residuals(env: RobosuiteEnv, policy: CheckpointPolicy, seeds: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(recorded action - demonstrator action) / sigma on real rollouts, where the clip cannot bind;
    and the lag-one pairs of those residuals."""
    margin = 1.0 - 3.5 * policy.noise_std
    res: list[np.ndarray] = []
    pairs: list[tuple[float, float]] = []
    for seed in seeds:
        env.seed(seed)
        rng = np.random.default_rng(seed)
        obs = env.reset()
        demo = LiftDemonstrator(env, policy.profile, rng)
        sample = policy.sampler(rng, env.action_dim)
        prev: np.ndarray | None = None
        for _ in range(150):
            mean = demo.act(obs)
            action = sample(mean)
            r = np.where(np.abs(mean) < margin, (action - mean) / policy.noise_std, np.nan)
            res.append(r[np.isfinite(r)])
            if prev is not None:
                both = np.isfinite(r) & np.isfinite(prev)
                pairs += list(zip(prev[both], r[both], strict=True))
            prev = r
            obs, _, _, _ = env.step(action)
    return np.concatenate(res), np.asarray(pairs)


def _modes(x: np.ndarray, bandwidth: float = 0.35) -> int:
    """Local maxima of a Gaussian kernel density estimate of `x` on [-3, 3]."""
    grid = np.linspace(-3.0, 3.0, 121)
    density = np.exp(-0.5 * ((grid[:, None] - x[None, :]) / bandwidth) ** 2).sum(axis=1)
    inner = density[1:-1]
    return int(np.sum((inner > density[:-2]) & (inner > density[2:])))


def test_recorded_actions_are_unimodal_gaussian_around_the_demonstrators(lift_env: RobosuiteEnv) -> None:
    model = MG_TASKS["lift"].model
    # a mid-skill policy (its clip leaves room to see the noise) and a fully trained one
    noisy, clean = model.policy(0.5, 0), model.policy(1.0, 1)
    assert noisy.noise_std > 2 * clean.noise_std
    r, pairs = _residuals(lift_env, noisy, (1, 2))
    assert r.size > 500
    assert abs(float(r.mean())) < 0.1 and float(r.std()) == pytest.approx(1.0, abs=0.1)
    kurtosis = float(np.mean((r - r.mean()) ** 4) / r.var() ** 2)
    assert 2.5 < kurtosis < 3.6  # a Gaussian's is 3; the old random-motion bursts were far off
    assert _modes(r) == 1
    assert float(np.corrcoef(pairs[:, 0], pairs[:, 1])[0, 1]) == pytest.approx(noisy.noise_corr, abs=0.12)
    # the measured scale falls with the checkpoint's skill
    r_clean, _ = _residuals(lift_env, clean, (3,))
    assert float(r_clean.std()) * clean.noise_std < 0.5 * float(r.std()) * noisy.noise_std
    assert gripper_dims(1) == (6,)  # the gripper is noised too (it is excluded above only where clipped)


def _mg_file(tmp_path_factory: pytest.TempPathFactory, task: str, n: int, seed: int) -> Path:
    out = tmp_path_factory.mktemp("mg") / f"{task}_mg_{seed}.hdf5"
    build_dataset(task=task, recipe="mg", num_demos=n, out=out, seed=seed, workers=1, show_progress=False)
    return out


@pytest.fixture(scope="module")
def lift_mg(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _mg_file(tmp_path_factory, "lift", 10, seed=0)


@pytest.fixture(scope="module")
def can_mg(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _mg_file(tmp_path_factory, "can", 26, seed=0)


def _per_checkpoint(path: Path) -> dict[int, list[bool]]:
    out: dict[int, list[bool]] = {}
    with h5py.File(path) as f:
        for name in f["data"]:
            attrs = f["data"][name].attrs
            out.setdefault(int(attrs["checkpoint"]), []).append(bool(attrs["success"]))
    return dict(sorted(out.items()))


@pytest.mark.slow
@pytest.mark.parametrize("task", ["lift", "can"])
def test_generated_mg_success_mix_is_in_a_band_around_the_papers(task: str, request: pytest.FixtureRequest) -> None:
    path: Path = request.getfixturevalue(f"{task}_mg")
    mg = MG_TASKS[task]
    by_ckpt = _per_checkpoint(path)
    assert list(by_ckpt) == list(range(len(mg.skills)))
    mix = float(np.mean([s for v in by_ckpt.values() for s in v]))
    assert abs(mix - mg.target_mix) <= MIX_BAND, (mix, mg.target_mix, by_ckpt)
    assert sum(by_ckpt[0]) == 0  # the first checkpoint never succeeds (paper: most are at 0%)
    late = [s for c, target in enumerate(mg.target_success) if target > 0 for s in by_ckpt[c]]
    assert np.mean(late) >= 0.5  # the last few mostly do (paper: ~70-80%)
    info = dataset_info(path)
    assert info["length"]["all"]["min"] == info["length"]["all"]["max"] == 150
    assert [float(k) for k in info["success"]["by_skill"]] == list(mg.skills)
    assert not info["generation"]  # every MG rollout is kept: success is reported per skill instead
    with h5py.File(path) as f:  # subsets keep the mix of checkpoints
        ckpts = {int(f["data"][n.decode()].attrs["checkpoint"]) for n in f["mask"]["20_percent"][()]}
    assert ckpts == set(range(len(mg.skills)))


@pytest.mark.slow
def test_mg_generation_is_deterministic_given_the_seed(tmp_path_factory: pytest.TempPathFactory, lift_mg: Path) -> None:
    assert [j.checkpoint for j in make_jobs("lift", "mg", 2)] == [0, 2]
    a, b = (_mg_file(tmp_path_factory, "lift", 2, seed=7) for _ in range(2))
    with h5py.File(a) as fa, h5py.File(b) as fb, h5py.File(lift_mg) as fc:
        for name in fa["data"]:
            for key in ("actions", "states"):
                np.testing.assert_array_equal(fa["data"][name][key][()], fb["data"][name][key][()])
        # demo_0 of both files comes from checkpoint 0; another seed gives another rollout
        assert fa["data/demo_0"].attrs["checkpoint"] == fc["data/demo_0"].attrs["checkpoint"] == 0
        assert not np.array_equal(fa["data/demo_0/actions"][()], fc["data/demo_0/actions"][()])


def test_mg_recipe_hashes_carry_the_model_version_and_ph_hashes_do_not() -> None:
    from demolearn.demos.mg import MG_MODEL_VERSION
    from demolearn.demos.recipes import Recipe
    from demolearn.study.datasets import DatasetRecipe

    mg = DatasetRecipe(task="can", recipe=Recipe.MG, num_demos=300, seed=0, cameras=(), image_size=None)
    ph = DatasetRecipe(task="can", recipe=Recipe.PH, num_demos=200, seed=0, cameras=(), image_size=None)
    assert mg.to_json()["mg_model"] == MG_MODEL_VERSION and "mg_model" not in ph.to_json()
