"""`demolearn eval`: a checkpoint alone rebuilds its policy and env and is rolled out."""

from __future__ import annotations

from pathlib import Path

import torch

from demolearn.algos.base import Algo
from demolearn.envs.env_args import for_rollouts
from demolearn.envs.pool import EnvPool
from demolearn.errors import DemolearnError
from demolearn.train.build import algo_from_checkpoint
from demolearn.train.checkpoint import load_checkpoint
from demolearn.train.config import RunConfig
from demolearn.train.evaluate import EvalResult, rollout_threads, run_rollouts


def evaluate_checkpoint(
    path: Path,
    *,
    episodes: int = 50,
    horizon: int | None = None,
    workers: int = 1,
    seed: int = 1000,
    video: Path | None = None,
    video_episodes: int = 0,
    video_skip: int | None = None,
    show_progress: bool = True,
    policy: Algo | None = None,
) -> EvalResult:
    """Roll out the checkpoint's policy, or `policy` (e.g. the same networks with another test-time
    setting) on the checkpoint's env. `video_skip` None: the run's `eval.video_skip`."""
    ckpt = load_checkpoint(path)
    if ckpt.env_args is None:
        raise DemolearnError(
            "checkpoint has no env metadata (trained without a simulator)",
            "use it for inference only",
            path=ckpt.path,
            key="env_args",
        )
    config = RunConfig.from_json(ckpt.metadata["config"])
    algo = policy if policy is not None else algo_from_checkpoint(ckpt)
    torch.manual_seed(seed)
    render = (config.eval.video_camera, config.eval.video_size) if video else None
    with EnvPool(for_rollouts(ckpt.env_args, config.obs.rgb), workers, render=render) as pool, rollout_threads(pool):
        if pool.action_dim != algo.action_dim:
            raise DemolearnError(
                f"policy outputs {algo.action_dim}-dim actions, the env takes {pool.action_dim}",
                "evaluate on the task the policy was trained on",
                path=ckpt.path,
                key="action_dim",
            )
        return run_rollouts(
            algo,
            pool,
            episodes=episodes,
            horizon=horizon or config.eval.horizon,
            seed=seed,
            video_path=video,
            video_episodes=video_episodes,
            video_skip=config.eval.video_skip if video_skip is None else video_skip,
            show_progress=show_progress,
        )
