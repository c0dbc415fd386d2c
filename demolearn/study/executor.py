"""Executors: where runs train. The driver only calls `submit(task) -> handle` and `wait(handles, timeout)`.

The interface is Ray's fan-out pattern (`ray.remote` tasks, `ray.wait` for the first finished),
and `study.ray_executor.RayExecutor` is that pattern itself (`study run`'s default). Two local
executors, for tests and debugging:

- `InlineExecutor`: trains in the driver's own process, one run at a time (`--max-parallel 1`);
  nothing to pickle, tracebacks stay readable.
- `ProcessExecutor`: each run in its own spawned process, K at once (`--max-parallel K`);
  spawned, not forked, because torch and MuJoCo do not survive a fork of an initialised parent.

A run that raises is an outcome (`ok=False` with a one-line error), never an executor failure;
its full traceback is kept in the run folder as `failure.txt`. A run refused because another
trainer holds its folder's lock (a second study database in the same folder training the same
run) comes back `busy`: the driver leaves it as it was, neither failed nor written into.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import socket
import subprocess
import sys
import time
import traceback
from collections import deque
from collections.abc import Sequence
from functools import lru_cache
from multiprocessing.connection import Connection
from multiprocessing.connection import wait as connection_wait
from multiprocessing.context import BaseContext
from pathlib import Path
from typing import Protocol

from demolearn.envs.workers import describe_exit, die_with_parent
from demolearn.fileio import atomic_write_text
from demolearn.study.locks import folder_locked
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


@lru_cache(maxsize=1)
def code_identity() -> tuple[str, str | None]:
    """(demolearn's version, the git commit of its checkout, `-dirty` if tracked files differ from it).

    The commit is None for an installed (not checked out) package or without git.
    """
    import demolearn

    root = Path(demolearn.__file__).resolve().parent.parent
    if not (root / ".git").exists():
        return demolearn.__version__, None
    try:
        head = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        dirty = (
            subprocess.run(
                ["git", "-C", str(root), "diff", "--quiet", "HEAD", "--"], capture_output=True, timeout=30, check=False
            ).returncode
            == 1
        )
    except (OSError, subprocess.SubprocessError):
        return demolearn.__version__, None
    return demolearn.__version__, head + ("-dirty" if dirty else "") if head else None


def execute_run(task: RunTask) -> RunOutcome:
    """Train one run (or resume it) and read its folder back: the function a worker runs."""
    from demolearn.train.config import RunConfig
    from demolearn.train.loop import train

    t0 = time.time()
    node = worker_node()
    version, commit = code_identity()
    run_dir = task.config.get("out_dir", "")
    steps = task.config.get("train", {}).get("steps_per_epoch")
    try:
        config = RunConfig.from_json(task.config)
        train(config, resume=task.resume, show_progress=False)
    except Exception as exc:  # noqa: BLE001 - the run failed, not the study: record it, go on
        if run_dir and folder_locked(Path(run_dir)):  # another trainer owns the folder: not ours to touch
            return RunOutcome(task.run_id, ok=False, node=node, wall_s=time.time() - t0, error=one_line(exc), busy=True)
        if run_dir and Path(run_dir).is_dir():
            atomic_write_text(Path(run_dir) / FAILURE_FILE, f"{node}\n{traceback.format_exc()}")
        return RunOutcome(
            task.run_id,
            ok=False,
            node=node,
            wall_s=time.time() - t0,
            error=one_line(exc),
            epochs=read_epochs(run_dir, steps) if run_dir else [],
            artifacts=read_artifacts(run_dir) if run_dir else [],
            version=version,
            commit=commit,
        )
    (Path(run_dir) / FAILURE_FILE).unlink(missing_ok=True)  # an earlier attempt's, now resumed to the end
    outcome = finished_outcome(task.run_id, Path(run_dir), steps, node=node, wall_s=time.time() - t0)
    outcome.version, outcome.commit = version, commit
    return outcome


def finished_outcome(
    run_id: str, run_dir: Path, steps_per_epoch: int | None, *, node: str, wall_s: float | None = None
) -> RunOutcome:
    """The outcome of a run that finished in `run_dir`, read back from its files.

    Without `wall_s` (a run read back, not timed here) it is the logged training and rollout time.
    """
    epochs = read_epochs(run_dir, steps_per_epoch)
    if wall_s is None:
        wall_s = sum(float(e.get("train_s") or 0.0) + float(e.get("eval/wall_s") or 0.0) for e in epochs)
    return RunOutcome(
        run_id,
        ok=True,
        node=node,
        wall_s=wall_s,
        summary=read_summary(run_dir),
        epochs=epochs,
        artifacts=read_artifacts(run_dir),
    )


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


def make_executor(max_parallel: int) -> Executor:
    """The local executor for `--max-parallel K`."""
    return InlineExecutor() if max_parallel <= 1 else ProcessExecutor(max_parallel)
