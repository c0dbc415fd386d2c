"""Evaluation rollouts: K episodes over a pool of envs, policy inference batched across them."""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from demolearn.algos.base import Algo
from demolearn.envs.pool import EnvPool
from demolearn.errors import DemolearnError
from demolearn.fileio import write_video
from demolearn.progress import progress

log = logging.getLogger(__name__)

RESET_OVERLAP_STEPS = 20
"""Loop steps the other envs take while one env resets, before its reset is waited for.

A hard reset rebuilds the model (0.15-0.2 s on Lift), about 20 steps of the other envs (5-9 ms
each with the policy's forward pass), so the pool keeps stepping instead of waiting for it. The
schedule is a fixed count, not a race: the same seed gives the same episodes for any timing.
"""


class EvaluationCrashed(DemolearnError):
    """Most episodes of an evaluation crashed the simulation. The input was fine, the run failed: exit 1."""

    exit_code = 1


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

    @property
    def success_length(self) -> float | None:
        """Mean steps of the successful episodes (None when none succeeded): the policy's pace."""
        done = [n for n, ok in zip(self.lengths, self.successes) if ok]
        return sum(done) / len(done) if done else None

    def to_json(self) -> dict[str, Any]:
        return {
            "success_rate": self.success_rate,
            "episodes": self.episodes,
            "successes": self.successes,
            "lengths": self.lengths,
            "crashes": self.crashes,
            "wall_s": self.wall_s,
            "env_steps": self.env_steps,
            "videos": self.videos,
        }


def _batch_obs(obs_list: list[dict[str, np.ndarray]], keys: list[str]) -> dict[str, torch.Tensor]:
    out = {}
    for k in keys:
        arr = np.stack([o[k] for o in obs_list])
        out[k] = torch.from_numpy(arr if arr.dtype == np.uint8 else arr.astype(np.float32))
    return out


def run_rollouts(
    algo: Algo,
    pool: EnvPool,
    *,
    episodes: int,
    horizon: int,
    seed: int = 0,
    video_path: Path | None = None,
    video_episodes: int = 0,
    video_skip: int = 1,
    desc: str = "eval",
    show_progress: bool = True,
) -> EvalResult:
    """Run `episodes` episodes of at most `horizon` steps; an episode ends at first success.

    An episode whose simulation becomes unstable, at its reset or at a step, is a failed episode
    counted in `crashes` (with a warning); the slot goes on with the next episode. Once more than
    half of the episodes have crashed no new episode starts, and the evaluation ends with
    `EvaluationCrashed` rather than a success rate that measures the simulator. A dead or hung
    worker, or a programming error in one, ends the evaluation with an error.

    The first `video_episodes` episodes are rendered into `video_path`: their first frame and
    one every `video_skip` steps; the others render nothing.
    """
    run = _Rollouts(
        algo,
        pool,
        episodes=episodes,
        horizon=horizon,
        seed=seed,
        video_episodes=video_episodes,
        video_skip=video_skip,
        bar=progress(total=episodes, desc=desc, enabled=show_progress),
    )
    run.run()
    if 2 * run.crashes > episodes:
        raise EvaluationCrashed(
            f"{run.crashes} of the {run.done} episodes run (of {episodes}) crashed the "
            "simulation (warnings above): a success rate would measure the simulator, not "
            "the policy",
            "check that the policy's actions suit the env (action scale, "
            "controller), or lower the learning rate if training diverged",
        )
    videos = []
    if video_path is not None and run.frames:
        try:
            videos.append(str(write_video(video_path, [f for ep in sorted(run.frames) for f in run.frames[ep]])))
        except OSError as exc:  # a video is a by-product: the episodes' results stand without it
            log.warning("video %s not written (%s); the evaluation's results are kept", video_path, exc)
    return EvalResult(
        success_rate=sum(run.successes) / max(episodes, 1),
        episodes=episodes,
        successes=run.successes,
        lengths=run.lengths,
        crashes=run.crashes,
        wall_s=time.time() - run.t0,
        env_steps=run.env_steps,
        videos=videos,
    )


class _Rollouts:
    """The state of one `run_rollouts`: which episode each pool slot holds, and the results.

    The loop steps every slot whose env is live with one batched `act`; a finished slot sends the
    next episode's reset, whose reply is collected `RESET_OVERLAP_STEPS` loop steps later (or as
    soon as no env can step), so the schedule never depends on timing."""

    def __init__(
        self,
        algo: Algo,
        pool: EnvPool,
        *,
        episodes: int,
        horizon: int,
        seed: int,
        video_episodes: int,
        video_skip: int,
        bar: Any,
    ) -> None:
        self.algo, self.pool, self.bar = algo, pool, bar
        self.episodes, self.horizon, self.seed = episodes, horizon, seed
        self.video_episodes, self.video_skip = video_episodes, video_skip
        self.keys = [s.key for s in algo.obs_specs]
        self.n = min(pool.num_workers, episodes)
        self.t0 = time.time()
        self.next_ep = 0
        self.slot_ep: list[int | None] = [None] * self.n
        self.slot_t = [0] * self.n
        self.last_obs: list[dict[str, np.ndarray]] = [{}] * self.n
        self.successes = [False] * episodes
        self.lengths = [0] * episodes
        self.frames: dict[int, list[np.ndarray]] = {}
        self.crashes = self.env_steps = self.done = self.loop_step = 0
        self.pending: dict[int, int] = {}
        """Slot -> the loop step at which its reset's reply is collected (its env resets meanwhile)."""

    def run(self) -> None:
        self.algo.reset(self.n)
        self.begin(list(range(self.n)))
        while any(e is not None for e in self.slot_ep):
            stepping = [s for s in range(self.n) if self.slot_ep[s] is not None and s not in self.pending]
            due = [s for s in sorted(self.pending) if self.pending[s] <= self.loop_step or not stepping]
            if due:  # when no env can step, every pending reset is due: the order never depends on timing
                self.collect_resets(due)
            else:
                self.step(stepping)
        self.bar.close()

    def episode(self, slot: int) -> int:
        ep = self.slot_ep[slot]
        assert ep is not None
        return ep

    def finish(self, slot: int, success: bool) -> None:
        ep = self.episode(slot)
        self.successes[ep] = success
        self.lengths[ep] = self.slot_t[slot]
        self.done += 1
        self.bar.update(1)
        self.bar.set_postfix(success=f"{sum(self.successes)}/{self.done}")

    def labels(self, slots: Iterable[int]) -> dict[int, str]:
        return {s: f"episode {self.slot_ep[s]}" for s in slots}

    def begin(self, slots: list[int]) -> None:
        """Send `slots` their next episodes' resets (none once the episodes are out or most crashed)."""
        jobs = {}
        for slot in slots:
            if self.next_ep >= self.episodes or 2 * self.crashes > self.episodes:
                self.slot_ep[slot] = None
                continue
            self.slot_ep[slot], self.slot_t[slot] = self.next_ep, 0
            jobs[slot] = ("reset", (self.seed + self.next_ep, self.next_ep < self.video_episodes))
            self.pending[slot] = self.loop_step + RESET_OVERLAP_STEPS
            self.next_ep += 1
        self.pool.submit(jobs, self.labels(jobs))

    def collect_resets(self, slots: list[int]) -> None:
        """Take the reset replies of `slots`; a slot whose reset crashed fails that episode and takes the next."""
        for slot in slots:
            del self.pending[slot]
        failed = []
        for slot, res in self.pool.collect(slots).items():
            if res.crashed:
                self.crashes += 1
                log.warning("episode %d: reset failed (%s); counted as a failure", self.slot_ep[slot], res.crashed)
                self.finish(slot, False)
                failed.append(slot)
                continue
            assert res.obs is not None
            self.algo.reset_env(slot)  # its row held another env's obs while it reset
            self.last_obs[slot] = res.obs
            if res.frame is not None:
                self.frames.setdefault(self.episode(slot), []).append(res.frame)
        if failed:
            self.begin(failed)

    def step(self, stepping: list[int]) -> None:
        """One batched `act` and one env step of every slot in `stepping`; ended episodes start the next."""
        live = self.last_obs[stepping[0]]  # a slot that is done or resetting repeats it: act wants all n
        obs = _batch_obs([self.last_obs[s] if s in stepping else live for s in range(self.n)], self.keys)
        actions = self.algo.act(obs).cpu().numpy().astype(np.float64)
        jobs = {
            s: (
                "step",
                (actions[s], self.episode(s) < self.video_episodes and (self.slot_t[s] + 1) % self.video_skip == 0),
            )
            for s in stepping
        }
        results = self.pool.call(jobs, self.labels(jobs))
        self.loop_step += 1
        ended = []
        for slot, res in results.items():
            ep = self.episode(slot)
            self.slot_t[slot] += 1
            self.env_steps += 1
            if res.crashed:
                self.crashes += 1
                log.warning("episode %d: simulation crashed (%s); counted as a failure", ep, res.crashed)
            else:
                assert res.obs is not None
                self.last_obs[slot] = res.obs
                if res.frame is not None:
                    self.frames.setdefault(ep, []).append(res.frame)
            if res.crashed is not None or res.success or self.slot_t[slot] >= self.horizon:
                self.finish(slot, bool(res.success and not res.crashed))
                ended.append(slot)
        self.begin(ended)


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
