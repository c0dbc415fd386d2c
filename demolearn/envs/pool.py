"""Parallel rollout workers: one env per worker process, created once and reused.

The parent keeps the policy and batches inference across workers; workers only step their
env. Workers are started with the `spawn` method so each gets a fresh offscreen GL context.
A simulation that becomes unstable (`SimulationError`: MuJoCo's warnings, a non-finite state, a
failed reset) is reported as a crashed step, never an exception in the parent; any other
exception in a worker (a programming error) is raised in the parent. A worker that dies or
sends nothing for `timeout_s` raises `WorkerError` (`envs.workers`). `workers=1` runs the
env in-process with the same interface.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any, Self

import numpy as np

from demolearn.envs.robosuite_env import Obs, RobosuiteEnv, SimulationError
from demolearn.envs.workers import Worker, pack_exception, replies

REPLY_TIMEOUT_S = 300.0
"""Seconds a rollout worker may take to answer one command before it counts as hung."""


@dataclass
class StepResult:
    obs: Obs | None
    success: bool
    crashed: str | None = None
    frame: np.ndarray | None = None


class _LocalEnv:
    """The env with the worker protocol, run in this process."""

    def __init__(self, env_args: dict[str, Any], render: tuple[str, int] | None, torch_in_process: bool = True) -> None:
        self.env = RobosuiteEnv(env_args, render_size=render[1] if render else None, torch_in_process=torch_in_process)
        self.render = render

    def _frame(self, want: bool) -> np.ndarray | None:
        return self.env.render(self.render[0], self.render[1]) if (want and self.render) else None

    def handle(self, cmd: str, arg: Any) -> StepResult:
        try:
            if cmd == "reset":
                seed, want_frame = arg
                if seed is not None:
                    self.env.seed(seed)
                obs = self.env.reset()
                return StepResult(obs, False, frame=self._frame(want_frame))
            if cmd == "step":
                action, want_frame = arg
                obs, _, success, _ = self.env.step(action)
                return StepResult(obs, success, frame=self._frame(want_frame))
        except SimulationError as exc:  # an unstable simulation ends the episode, not the run
            return StepResult(None, False, crashed=str(exc))
        raise ValueError(f"unknown command {cmd}")


def _worker(conn: Connection, env_args: dict[str, Any], render: tuple[str, int] | None) -> None:
    """Serve one env. No torch in here: the parent runs the policy, a worker only steps."""
    try:
        env = _LocalEnv(env_args, render, torch_in_process=False)
    except Exception as exc:  # noqa: BLE001 - raised in the parent
        conn.send(("init_error", pack_exception(exc)))
        return
    conn.send(("ok", env.env.action_dim))
    while (msg := conn.recv()) is not None:
        cmd, arg = msg
        reply: tuple[str, Any]
        try:
            reply = ("ok", env.handle(cmd, arg))
        except Exception as exc:  # noqa: BLE001 - a programming error, raised in the parent
            reply = ("error", pack_exception(exc))
        conn.send(reply)
    env.env.close()


class EnvPool:
    """`num_workers` envs of one task, addressed by index."""

    def __init__(
        self,
        env_args: dict[str, Any],
        num_workers: int = 1,
        render: tuple[str, int] | None = None,
        timeout_s: float = REPLY_TIMEOUT_S,
    ):
        if num_workers < 1:
            raise ValueError("EnvPool: num_workers must be >= 1")
        self.num_workers = num_workers
        self.timeout_s = timeout_s
        self._local: _LocalEnv | None = None
        self._held: dict[int, StepResult] = {}
        """The in-process env's replies, from `submit` until `collect`."""
        self._workers: list[Worker] = []
        if num_workers == 1:
            self._local = _LocalEnv(env_args, render)
            self.action_dim = self._local.env.action_dim
            return
        ctx = mp.get_context("spawn")
        self._workers = [Worker(ctx, _worker, (env_args, render), f"rollout worker {k}") for k in range(num_workers)]
        try:
            dims = self._gather(dict(enumerate(self._workers)))
        except BaseException:
            self.close()
            raise
        self.action_dim = dims[0]

    def _gather(self, waiting: dict[int, Worker]) -> dict[int, Any]:
        """The reply of every worker in `waiting` (each holding a task), in the order of `waiting`.

        Not in the order they arrive: callers walk the replies, e.g. giving the next episode to
        each env that finished, and that order must not depend on timing."""
        index = {w: i for i, w in waiting.items()}
        out: dict[int, Any] = {}
        while len(out) < len(index):
            for w, (_, payload) in replies([w for w, i in index.items() if i not in out]):
                out[index[w]] = payload
        return {i: out[i] for i in waiting}

    def submit(self, jobs: dict[int, tuple[str, Any]], labels: Mapping[int, str] | None = None) -> None:
        """Send one command to each listed worker without waiting; `collect` takes the replies.

        `labels[i]` names worker i's job in errors (e.g. "episode 3").
        """
        if self._local is not None:
            self._held.update({i: self._local.handle(c, a) for i, (c, a) in jobs.items()})
            return
        try:
            for i, (cmd, arg) in jobs.items():
                label = f" ({labels[i]})" if labels and i in labels else ""
                self._workers[i].send((cmd, arg), f"running '{cmd}'{label}", self.timeout_s)
        except BaseException:
            self.close()  # a dead worker ends the pool: nothing waits on it later
            raise

    def collect(self, indices: Iterable[int]) -> dict[int, StepResult]:
        """The replies to the commands `submit` gave these workers, waiting for each."""
        if self._local is not None:
            return {i: self._held.pop(i) for i in indices}
        try:
            return self._gather({i: self._workers[i] for i in indices})
        except BaseException:
            self.close()  # a dead or hung worker ends the pool: nothing waits on it later
            raise

    def call(self, jobs: dict[int, tuple[str, Any]], labels: Mapping[int, str] | None = None) -> dict[int, StepResult]:
        """Send one command to each listed worker, then gather all replies (they run in parallel)."""
        self.submit(jobs, labels)
        return self.collect(jobs)

    def close(self) -> None:
        if self._local is not None:
            self._local.env.close()
            self._local = None
        for w in self._workers:
            w.stop()
        self._workers = []

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
