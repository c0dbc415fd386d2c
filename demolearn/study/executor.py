"""Executors: where runs train. The driver only calls `submit(task) -> handle` and `wait(handles, timeout)`.

The interface is Ray's fan-out pattern (`ray.remote` tasks, `ray.wait` for the first finished),
and `study.ray_executor.RayExecutor` is that pattern itself (`study run`'s default). Two local
executors, for tests and debugging (`make_executor` builds any of the three):

- `InlineExecutor`: trains in the driver's own process, one run at a time (`--max-parallel 1`);
  nothing to pickle, tracebacks stay readable.
- `ProcessExecutor`: each run in its own spawned process, K at once (`--max-parallel K`);
  spawned, not forked, because torch and MuJoCo do not survive a fork of an initialised parent.

Each runs `study.worker.execute_run`: a run that raises is an outcome (`ok=False`, one line),
never an executor failure, and a run whose folder another trainer holds (a second study
database in the same folder training the same run) comes back `busy`.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import socket
import time
from collections import deque
from collections.abc import Sequence
from enum import StrEnum
from multiprocessing.connection import Connection
from multiprocessing.connection import wait as connection_wait
from multiprocessing.context import BaseContext
from typing import Protocol

from demolearn.envs.workers import describe_exit, die_with_parent
from demolearn.errors import DemolearnError
from demolearn.study.outcome import RunOutcome, RunTask, read_artifacts, read_epochs
from demolearn.study.worker import execute_run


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


class _RunProcess:
    """One spawned process training one run, and the driver's end of its pipe."""

    def __init__(self, ctx: BaseContext, task: RunTask) -> None:
        parent, child = ctx.Pipe(duplex=False)
        self.task = task
        self.started = time.time()
        self.proc = ctx.Process(  # type: ignore[attr-defined]
            target=_serve_run,
            args=(child, os.getpid(), task),
            daemon=False,
            name=f"run {task.run_id}",
        )
        self.proc.start()
        child.close()  # the pipe reads EOF once the process is gone
        self.conn: Connection = parent

    def outcome(self) -> RunOutcome:
        """What the process sent, or a failed outcome naming how it died (out of memory: SIGKILL)."""
        try:
            if self.conn.poll():
                outcome: RunOutcome = self.conn.recv()
                self.proc.join(10)
                return outcome
        except (EOFError, OSError):
            pass
        finally:
            self.conn.close()
        self.proc.join(10)
        run_dir = self.task.config.get("out_dir", "")
        steps = self.task.config.get("train", {}).get("steps_per_epoch")
        return RunOutcome(
            self.task.run_id,
            ok=False,
            node=f"{socket.gethostname()}:{self.proc.pid}",
            wall_s=time.time() - self.started,
            error=f"WorkerError: the run's process (pid {self.proc.pid}) {describe_exit(self.proc.exitcode)}",
            epochs=read_epochs(run_dir, steps) if run_dir else [],
            artifacts=read_artifacts(run_dir) if run_dir else [],
        )

    def stop(self, grace_s: float = 10.0) -> None:
        """SIGTERM the run's process group (the run and its rollout workers), then SIGKILL it."""
        for sig in (signal.SIGTERM, signal.SIGKILL):
            if not self.proc.is_alive():
                break
            try:
                os.killpg(self.proc.pid, sig)
            except (ProcessLookupError, PermissionError):  # gone, or not yet in its own group
                self.proc.kill() if sig == signal.SIGKILL else self.proc.terminate()
            self.proc.join(grace_s)
        self.conn.close()


def _serve_run(conn: Connection, parent_pid: int, task: RunTask) -> None:
    """A run's process: die with the driver, leave the terminal's process group, train, reply."""
    die_with_parent(parent_pid)
    os.setpgid(0, 0)  # Ctrl-C reaches the driver only, which stops its runs (no traceback per run)
    conn.send(execute_run(task))
    conn.close()


class ProcessExecutor:
    """Each run in its own spawned process, at most `max_parallel` at once.

    One process per run, not a pool: a run's process that dies (the OOM killer, a segfault)
    fails that run alone, with one line naming the signal, while the other runs go on (a
    `ProcessPoolExecutor` breaks as a whole and kills every other worker). A process per run
    also returns each run's memory to the system when it ends. Each process dies with the driver
    (`die_with_parent`) and leads its own process group, which `close` stops as a whole.
    """

    def __init__(self, max_parallel: int) -> None:
        self._ctx = multiprocessing.get_context("spawn")
        self._max = max(1, max_parallel)
        self._queue: deque[tuple[int, RunTask]] = deque()
        self._live: dict[int, _RunProcess] = {}
        self._next = 0

    def submit(self, task: RunTask) -> object:
        handle = self._next
        self._next += 1
        self._queue.append((handle, task))
        self._start_queued()
        return handle

    def _start_queued(self) -> None:
        while self._queue and len(self._live) < self._max:
            handle, task = self._queue.popleft()
            self._live[handle] = _RunProcess(self._ctx, task)

    def wait(self, handles: Sequence[object], timeout: float | None = None) -> list[tuple[object, RunOutcome]]:
        live = {h: self._live[h] for h in handles if isinstance(h, int) and h in self._live}
        if not live:
            return []
        ready = set(
            connection_wait([p.conn for p in live.values()] + [p.proc.sentinel for p in live.values()], timeout=timeout)
        )
        out: list[tuple[object, RunOutcome]] = []
        for handle, p in live.items():
            if p.conn in ready or p.proc.sentinel in ready:
                out.append((handle, p.outcome()))
                del self._live[handle]
        self._start_queued()
        return out

    def close(self) -> None:
        """Stop every run still training (its `last.pt` stays: the next `study run` resumes it)."""
        self._queue.clear()
        for p in self._live.values():
            p.stop()
        self._live.clear()


class ExecutorKind(StrEnum):
    """`study run --executor`: Ray (default), spawned processes, or this process."""

    RAY = "ray"
    PROCESS = "process"
    INLINE = "inline"


def make_executor(max_parallel: int, kind: ExecutorKind | str | None = None, *, address: str | None = None) -> Executor:
    """The executor of `study run --executor KIND` (`address`, a Ray cluster's, is for Ray only);
    without a kind, the local one for `--max-parallel K` (this process for 1, else K processes).

    Ray is imported here, not at the top: it takes a second to import and the local executors
    do not need it.
    """
    if kind is None:
        kind = ExecutorKind.INLINE if max_parallel <= 1 else ExecutorKind.PROCESS
    if kind == ExecutorKind.RAY:
        from demolearn.study.ray_executor import RayExecutor

        return RayExecutor(address)
    if kind == ExecutorKind.PROCESS:
        return ProcessExecutor(max_parallel)
    if kind == ExecutorKind.INLINE:
        if max_parallel > 1:
            raise DemolearnError(
                f"--max-parallel {max_parallel} with --executor inline",
                "use --executor process or ray to train runs at once",
            )
        return InlineExecutor()
    raise DemolearnError(f"--executor {kind}", f"use one of {[k.value for k in ExecutorKind]}")
