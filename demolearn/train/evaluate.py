"""Evaluation rollouts: K episodes over a pool of envs, policy inference batched across them."""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from demolearn.algos.base import Algo
from demolearn.envs.pool import EnvPool, StepResult
from demolearn.fileio import write_video
from demolearn.progress import progress

log = logging.getLogger(__name__)


@dataclass
class EvalResult:
    """Outcome of one evaluation."""

    success_rate: float
    episodes: int
    successes: list[bool]
    lengths: list[int]
    crashes: int
    wall_s: float
    env_steps: int
    videos: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {"success_rate": self.success_rate, "episodes": self.episodes, "successes": self.successes,
                "lengths": self.lengths, "crashes": self.crashes, "wall_s": self.wall_s,
                "env_steps": self.env_steps, "videos": self.videos}


def _batch_obs(obs_list: list[dict[str, np.ndarray]], keys: list[str]) -> dict[str, torch.Tensor]:
    out = {}
    for k in keys:
        arr = np.stack([o[k] for o in obs_list])
        out[k] = torch.from_numpy(arr if arr.dtype == np.uint8 else arr.astype(np.float32))
    return out


def run_rollouts(algo: Algo, pool: EnvPool, *, episodes: int, horizon: int, seed: int = 0,
                 video_path: Path | None = None, video_episodes: int = 0, desc: str = "eval",
                 show_progress: bool = True) -> EvalResult:
    """Run `episodes` episodes of at most `horizon` steps; an episode ends at first success."""
    keys = [s.key for s in algo.obs_specs]
    n = min(pool.num_workers, episodes)
    t0 = time.time()
    next_ep = 0
    slot_ep: list[int | None] = [None] * n
    slot_t = [0] * n
    last_obs: list[dict[str, np.ndarray]] = [{}] * n
    successes = [False] * episodes
    lengths = [0] * episodes
    frames: dict[int, list[np.ndarray]] = {}
    crashes = 0
    env_steps = 0

    def start(slot: int, result: StepResult) -> None:
        ep = slot_ep[slot]
        assert ep is not None and result.obs is not None
        last_obs[slot] = result.obs
        if result.frame is not None:
            frames.setdefault(ep, []).append(result.frame)

    algo.reset(n)
    jobs = {}
    for slot in range(n):
        slot_ep[slot] = next_ep
        jobs[slot] = ("reset", (seed + next_ep, next_ep < video_episodes))
        next_ep += 1
    for slot, res in pool.call(jobs).items():
        if res.crashed:
            raise RuntimeError(f"env reset failed: {res.crashed}")
        start(slot, res)
    bar = progress(total=episodes, desc=desc, enabled=show_progress)
    done_count = 0
    while any(e is not None for e in slot_ep):
        actions = algo.act(_batch_obs(last_obs, keys)).cpu().numpy().astype(np.float64)
        jobs = {s: ("step", (actions[s], slot_ep[s] is not None and slot_ep[s] < video_episodes))  # type: ignore[operator]
                for s in range(n) if slot_ep[s] is not None}
        results = pool.call(jobs)
        resets = {}
        for slot, res in results.items():
            ep = slot_ep[slot]
            assert ep is not None
            slot_t[slot] += 1
            env_steps += 1
            if res.crashed:
                crashes += 1
                log.warning("episode %d: simulation crashed (%s); counted as a failure", ep, res.crashed)
            else:
                last_obs[slot] = res.obs  # type: ignore[assignment]
                if res.frame is not None:
                    frames.setdefault(ep, []).append(res.frame)
            finished = res.crashed is not None or res.success or slot_t[slot] >= horizon
            if not finished:
                continue
            successes[ep] = bool(res.success and not res.crashed)
            lengths[ep] = slot_t[slot]
            done_count += 1
            bar.update(1)
            bar.set_postfix(success=f"{sum(successes)}/{done_count}")
            if next_ep < episodes:
                slot_ep[slot] = next_ep
                slot_t[slot] = 0
                resets[slot] = ("reset", (seed + next_ep, next_ep < video_episodes))
                algo.reset_env(slot)
                next_ep += 1
            else:
                slot_ep[slot] = None
        for slot, res in pool.call(resets).items():
            if res.crashed:
                raise RuntimeError(f"env reset failed: {res.crashed}")
            start(slot, res)
    bar.close()
    videos = []
    if video_path is not None and frames:
        videos.append(str(write_video(video_path, [f for ep in sorted(frames) for f in frames[ep]])))
    return EvalResult(success_rate=sum(successes) / max(episodes, 1), episodes=episodes, successes=successes,
                      lengths=lengths, crashes=crashes, wall_s=time.time() - t0, env_steps=env_steps, videos=videos)


@contextmanager
def rollout_threads(pool: EnvPool) -> Iterator[None]:
    """One torch thread for the policy while worker processes step the envs.

    The policy's forward pass is small, and torch's idle OpenMP threads spin-wait after each one,
    taking the cores the rollout workers need (2 workers + a 2-thread parent on 2 cores).
    """
    before = torch.get_num_threads()
    if pool.num_workers > 1:
        torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)
