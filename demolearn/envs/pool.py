"""Parallel rollout workers: one env per worker process, created once and reused.

The parent keeps the policy and batches inference across workers; workers only step their
env. Workers are started with the `spawn` method so each gets a fresh offscreen GL context.
A simulation that raises (MuJoCo instability) is reported as a crashed step, never an
exception in the parent. `workers=1` runs the env in-process with the same interface.
"""

from __future__ import annotations

import multiprocessing as mp
import traceback
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any, Self

import numpy as np

from demolearn.envs.robosuite_env import Obs, RobosuiteEnv


@dataclass
class StepResult:
    obs: Obs | None
    success: bool
    crashed: str | None = None
    frame: np.ndarray | None = None


class _LocalEnv:
    """The env with the worker protocol, run in this process."""

    def __init__(self, env_args: dict[str, Any], render: tuple[str, int] | None,
                 torch_in_process: bool = True) -> None:
        self.env = RobosuiteEnv(env_args, render_size=render[1] if render else None,
                                torch_in_process=torch_in_process)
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
            if cmd == "reset_to":
                state, xml, want_frame = arg
                obs = self.env.reset_to(state, xml)
                return StepResult(obs, self.env.is_success(), frame=self._frame(want_frame))
            if cmd == "step":
                action, want_frame = arg
                obs, _, success, _ = self.env.step(action)
                return StepResult(obs, success, frame=self._frame(want_frame))
        except Exception as exc:  # noqa: BLE001 - an unstable simulation ends the episode, not the run
            return StepResult(None, False, crashed=f"{type(exc).__name__}: {exc}")
        raise ValueError(f"unknown command {cmd}")


def _worker(conn: Connection, env_args: dict[str, Any], render: tuple[str, int] | None) -> None:
    """Serve one env. No torch in here: the parent runs the policy, a worker only steps."""
    try:
        env = _LocalEnv(env_args, render, torch_in_process=False)
        conn.send(("ready", env.env.action_dim))
    except Exception:  # noqa: BLE001 - report construction failures to the parent
        conn.send(("error", traceback.format_exc()))
        return
    while True:
        cmd, arg = conn.recv()
        if cmd == "close":
            env.env.close()
            return
        conn.send(env.handle(cmd, arg))


class EnvPool:
    """`num_workers` envs of one task, addressed by index."""

    def __init__(self, env_args: dict[str, Any], num_workers: int = 1, render: tuple[str, int] | None = None):
        if num_workers < 1:
            raise ValueError("EnvPool: num_workers must be >= 1")
        self.num_workers = num_workers
        self._local: _LocalEnv | None = None
        self._conns: list[Connection] = []
        self._procs: list[mp.process.BaseProcess] = []
        if num_workers == 1:
            self._local = _LocalEnv(env_args, render)
            self.action_dim = self._local.env.action_dim
            return
        ctx = mp.get_context("spawn")
        for _ in range(num_workers):
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_worker, args=(child, env_args, render), daemon=True)
            proc.start()
            self._conns.append(parent)
            self._procs.append(proc)
        dims = []
        for conn in self._conns:
            status, payload = conn.recv()
            if status != "ready":
                self.close()
                raise RuntimeError(f"rollout worker failed to build its env:\n{payload}")
            dims.append(payload)
        self.action_dim = dims[0]

    def call(self, jobs: dict[int, tuple[str, Any]]) -> dict[int, StepResult]:
        """Send one command to each listed worker, then gather all replies (they run in parallel)."""
        if self._local is not None:
            return {i: self._local.handle(c, a) for i, (c, a) in jobs.items()}
        for i, (cmd, arg) in jobs.items():
            self._conns[i].send((cmd, arg))
        return {i: self._conns[i].recv() for i in jobs}

    def close(self) -> None:
        if self._local is not None:
            self._local.env.close()
            self._local = None
        for conn in self._conns:
            try:
                conn.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
        for proc in self._procs:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()
        self._conns, self._procs = [], []

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
