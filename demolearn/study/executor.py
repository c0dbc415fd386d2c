"""Executors: where runs train. The driver only calls `submit(task) -> handle` and `wait(handles, timeout)`.

The interface is Ray's fan-out pattern (`ray.remote` tasks, `ray.wait` for the first finished),
and `study.ray_executor.RayExecutor` is that pattern itself (`study run`'s default). Two local
executors, for tests and debugging:

- `InlineExecutor`: trains in the driver's own process, one run at a time (`--max-parallel 1`);
  nothing to pickle, tracebacks stay readable.
- `ProcessExecutor`: a pool of K spawned worker processes (`--max-parallel K`); spawned, not
  forked, because torch and MuJoCo do not survive a fork of an initialised parent.

A run that raises is an outcome (`ok=False` with a one-line error), never an executor failure;
its full traceback is kept in the run folder as `failure.txt`.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
import socket
import sys
import time
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Protocol

from demolearn.fileio import atomic_write_text
from demolearn.study.outcome import (
    RunOutcome,
    RunTask,
    one_line,
    read_artifacts,
    read_epochs,
    read_summary,
)

FAILURE_FILE = "failure.txt"
"""A failed run's traceback, in its run folder (the database keeps the one-line error)."""


def worker_node() -> str:
    """Where this worker runs: `host:pid`, or `host:ray-<node id>` inside a Ray task.

    The Ray node id, not the host, because two Ray nodes can share one machine (and one IP);
    its first 12 hex digits tell the nodes of a cluster apart.
    """
    host = socket.gethostname()
    ray = sys.modules.get("ray")  # imported by the Ray worker itself; never imported here
    if ray is not None and ray.is_initialized():
        return f"{host}:ray-{ray.get_runtime_context().get_node_id()[:12]}"
    return f"{host}:{os.getpid()}"


def execute_run(task: RunTask) -> RunOutcome:
    """Train one run (or resume it) and read its folder back: the function a worker runs."""
    from demolearn.train.config import RunConfig
    from demolearn.train.loop import train

    t0 = time.time()
    node = worker_node()
    run_dir = task.config.get("out_dir", "")
    steps = task.config.get("train", {}).get("steps_per_epoch")
    try:
        config = RunConfig.from_json(task.config)
        train(config, resume=task.resume, show_progress=False)
    except Exception as exc:  # noqa: BLE001 - the run failed, not the study: record it, go on
        if run_dir and Path(run_dir).is_dir():
            atomic_write_text(Path(run_dir) / FAILURE_FILE, f"{node}\n{traceback.format_exc()}")
        return RunOutcome(task.run_id, ok=False, node=node, wall_s=time.time() - t0, error=one_line(exc),
                          epochs=read_epochs(run_dir, steps) if run_dir else [],
                          artifacts=read_artifacts(run_dir) if run_dir else [])
    return finished_outcome(task.run_id, Path(run_dir), steps, node=node, wall_s=time.time() - t0)


def finished_outcome(run_id: str, run_dir: Path, steps_per_epoch: int | None, *, node: str,
                     wall_s: float | None = None) -> RunOutcome:
    """The outcome of a run that finished in `run_dir`, read back from its files.

    Without `wall_s` (a run read back, not timed here) it is the logged training and rollout time.
    """
    epochs = read_epochs(run_dir, steps_per_epoch)
    if wall_s is None:
        wall_s = sum(float(e.get("train_s") or 0.0) + float(e.get("eval/wall_s") or 0.0) for e in epochs)
    return RunOutcome(run_id, ok=True, node=node, wall_s=wall_s, summary=read_summary(run_dir), epochs=epochs,
                      artifacts=read_artifacts(run_dir))


class Executor(Protocol):
    """Runs tasks somewhere; `wait` returns the outcomes of handles that have finished."""

    def submit(self, task: RunTask) -> object: ...

    def wait(self, handles: Sequence[object], timeout: float | None = None) -> list[tuple[object, RunOutcome]]:
        """(handle, outcome) of the finished handles (at least one unless the timeout passed)."""
        ...

    def close(self) -> None: ...


class InlineExecutor:
    """Trains in this process; `wait` runs the oldest submitted task to its end."""

    def __init__(self) -> None:
        self._queue: dict[int, RunTask] = {}
        self._next = 0

    def submit(self, task: RunTask) -> object:
        handle = self._next
        self._next += 1
        self._queue[handle] = task
        return handle

    def wait(self, handles: Sequence[object], timeout: float | None = None) -> list[tuple[object, RunOutcome]]:
        for handle in handles:
            if handle in self._queue:
                return [(handle, execute_run(self._queue.pop(handle)))]
        return []

    def close(self) -> None:
        self._queue.clear()


class ProcessExecutor:
    """K spawned worker processes (`concurrent.futures`), each training one run at a time."""

    def __init__(self, max_parallel: int) -> None:
        self._pool = cf.ProcessPoolExecutor(max_workers=max_parallel,
                                            mp_context=multiprocessing.get_context("spawn"))
        self._run_ids: dict[cf.Future[RunOutcome], str] = {}

    def submit(self, task: RunTask) -> object:
        fut = self._pool.submit(execute_run, task)
        self._run_ids[fut] = task.run_id
        return fut

    def wait(self, handles: Sequence[object], timeout: float | None = None) -> list[tuple[object, RunOutcome]]:
        futures = [h for h in handles if isinstance(h, cf.Future)]
        done, _ = cf.wait(futures, timeout=timeout, return_when=cf.FIRST_COMPLETED)
        out: list[tuple[object, RunOutcome]] = []
        for fut in done:
            run_id = self._run_ids.pop(fut)
            try:
                out.append((fut, fut.result()))
            except Exception as exc:  # noqa: BLE001 - the worker died (e.g. out of memory)
                out.append((fut, RunOutcome(run_id, ok=False, node="?", wall_s=0.0, error=one_line(exc))))
        return out

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)


def make_executor(max_parallel: int) -> Executor:
    """The local executor for `--max-parallel K`."""
    return InlineExecutor() if max_parallel <= 1 else ProcessExecutor(max_parallel)
