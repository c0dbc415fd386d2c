"""Soft resets (no model recompile between episodes) start episodes as hard resets do.

`RobosuiteEnv.reset` recompiles the model only where something in it can change. Over 500
resets each on Can (a fixed scene; the hard ones in two processes of 250, seeds 11 and 13), the initial object poses and robot joint positions of soft
resets and of robosuite's hard resets follow the same distribution: a two-sample
Kolmogorov-Smirnov test per coordinate. Lift's model load draws the cube's size, so Lift keeps
recompiling.
"""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numpy as np
from scipy.stats import ks_2samp

from demolearn.envs.robosuite_env import RobosuiteEnv, make_env_args

RESETS = 500


def _initial_poses(env: RobosuiteEnv, hard: bool, seed: int, resets: int = RESETS) -> np.ndarray:
    env.seed(seed)
    rows = []
    for _ in range(resets):
        obs = env.reset(hard=hard)
        rows.append(np.concatenate([obs["object"][:7], obs["robot0_joint_pos"]]))
    return np.asarray(rows)


def _hard_poses(seed: int) -> np.ndarray:
    """Half of the hard resets, in a process of its own (a hard reset recompiles: 0.25 s each)."""
    env = RobosuiteEnv(make_env_args("can"))
    try:
        return _initial_poses(env, True, seed, RESETS // 2)
    finally:
        env.close()


def test_soft_resets_follow_the_hard_resets_distribution() -> None:
    env = RobosuiteEnv(make_env_args("can"))
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        halves = pool.map(_hard_poses, (11, 13))
        for _ in range(2):  # two hard resets: the env learns that Can's scene is fixed (`envs.sim_model`)
            env.reset(hard=True)
        soft = _initial_poses(env, False, seed=12)
        hard = np.concatenate(list(halves))
    assert hard.shape == soft.shape == (RESETS, 14)
    assert soft[:, :2].std(axis=0).min() > 0.005, "the can's placement must be resampled"
    sim = env.sim
    env.reset()
    assert env.sim is sim, "Can's scene is fixed: reset keeps the compiled model"
    p_values = [ks_2samp(hard[:, j], soft[:, j]).pvalue for j in range(hard.shape[1])]
    # 14 coordinates: with the same distribution, the smallest p-value is below 1e-3 with
    # probability ~1.4%; the seeds are fixed, so the outcome is too
    assert min(p_values) > 1e-3, [f"{p:.2g}" for p in p_values]
    env.close()


def test_a_scene_drawn_at_model_load_keeps_recompiling() -> None:
    env = RobosuiteEnv(make_env_args("lift"))
    sizes = set()
    for _ in range(4):
        env.reset()
        sizes.add(float(env.sim.model.geom_size[env.sim.model.geom_name2id("cube_g0")][0]))
    assert len(sizes) == 4, "Lift's cube size is drawn at every model load"
    env.close()


def test_reset_after_a_foreign_model_recompiles() -> None:
    """After `reset_to` loads a file's xml that is not the env's own scene, `reset` is hard;
    after reloading its own scene's xml, it is soft."""
    env = RobosuiteEnv(make_env_args("can"))
    env.reset()
    env.reset()
    own = env.model_xml()
    env.reset_to(env.get_state(), own)
    sim = env.sim
    env.reset()
    assert env.sim is sim, "own xml reloaded: the next reset keeps the compiled model"
    foreign = own + "\n"
    env.reset_to(env.get_state(), foreign)
    sim = env.sim
    env.reset()
    assert env.sim is not sim, "a foreign model: the next reset recompiles the task's own"
    env.close()
