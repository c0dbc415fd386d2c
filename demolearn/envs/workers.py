"""Worker processes whose failures reach the parent as one clear error, never as a hang.

Generation, extraction and evaluation run their simulators in child processes. Each child is a
`Worker`: a `multiprocessing.Process` and the parent's end of a pipe (the child's end is closed in
the parent right after the start, so the pipe reads EOF as soon as the child is gone). The parent
only ever waits through `replies`, i.e. `multiprocessing.connection.wait` on the pipes and the
process sentinels with a deadline, so that

- a worker that exits, is killed (SIGKILL, the OOM killer) or segfaults raises `WorkerError`
  naming the worker, its pid, the task it held and its exit code or signal;
- a worker that sends nothing for `timeout_s` while it holds a task raises `WorkerError` (hung);
- an exception inside a worker (its initializer included) is re-raised in the parent as the same
  exception, with the worker's traceback as a note: bad input stays a `DemolearnError`, a
  programming error stays a `TypeError` / `KeyError` with its traceback.

`ordered_map` runs a list of jobs over such workers and yields the results in job order
(as `Pool.imap`, whose lost tasks and respawned, failing initializers wait forever). A failed
worker stops the whole map: every worker is stopped before the error is raised.

Every worker dies with its parent: its first act is `die_with_parent`, which asks Linux to
SIGKILL it when the parent goes (`prctl(PR_SET_PDEATHSIG)`), so a SIGKILLed `generate`,
`extract-obs`, trainer or study driver leaves no worker behind. (Linux sends the signal when the
parent *thread* that started the worker ends: workers are started from the main thread here.)
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import pickle
import signal
import sys
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from multiprocessing.connection import Connection, wait
from multiprocessing.context import BaseContext
from typing import Any

from demolearn.errors import DemolearnError, WorkerError

STOP = None
"""What the parent sends a worker to make it leave its loop."""

START_TIMEOUT_S = 300.0
"""Seconds a worker may take to start (imports, building its env) before it counts as hung."""


PR_SET_PDEATHSIG = 1
"""`prctl` option: the signal this process gets when its parent ends (linux/prctl.h)."""


def die_with_parent(parent_pid: int) -> None:
    """Have the kernel SIGKILL this process when its parent (`parent_pid`) ends; exit now if it already has.

    Call it first thing in a child process. Linux only (elsewhere a no-op): no other system has a
    parent-death signal, and the process groups of `study.executor` cover the study's runs there.
    """
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):  # no libc prctl (a static or exotic build): stay unowned
            return
        if os.getppid() != parent_pid:  # the parent died before the request took effect
            os._exit(1)


def _owned(target: Callable[..., None], parent_pid: int, *args: Any) -> None:
    """A worker's entry point: tie it to its parent, then serve."""
    die_with_parent(parent_pid)
    target(*args)


def describe_exit(exitcode: int | None) -> str:
    """`-9` -> 'was killed by SIGKILL (out of memory, or killed)', `-11` -> 'crashed (SIGSEGV)'."""
    if exitcode is None:
        return "stopped answering"
    if exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = f"signal {-exitcode}"
        if -exitcode == signal.SIGKILL:
            return "was killed by SIGKILL (the out-of-memory killer, or a kill)"
        if -exitcode in (signal.SIGSEGV, signal.SIGBUS, signal.SIGABRT, signal.SIGFPE, signal.SIGILL):
            return f"crashed ({name})"
        return f"was killed by {name}"
    return f"exited with code {exitcode}"


def pack_exception(exc: BaseException) -> tuple[BaseException, str]:
    """The exception (or a RuntimeError with its text, if it does not pickle) and its traceback."""
    tb = traceback.format_exc()
    try:
        pickle.loads(pickle.dumps(exc))
    except Exception:  # noqa: BLE001 - any unpicklable exception is sent as text
        return RuntimeError(f"{type(exc).__name__}: {exc}"), tb
    return exc, tb


class Worker:
    """One child process running `target(conn, *args)`, and the parent's end of its pipe."""

    def __init__(
        self,
        ctx: BaseContext,
        target: Callable[..., None],
        args: tuple[Any, ...],
        name: str,
        start_timeout_s: float = START_TIMEOUT_S,
    ) -> None:
        parent, child = ctx.Pipe()
        self.name = name
        self.proc = ctx.Process(  # type: ignore[attr-defined]
            target=_owned,
            args=(target, os.getpid(), child, *args),
            daemon=True,
            name=name,
        )
        self.proc.start()
        child.close()  # the child holds its own copy: the pipe reads EOF once the child is gone
        self.conn: Connection = parent
        self.task = "starting"
        """What the worker is doing (for messages)."""
        self.busy = True
        """It holds a task (starting up counts) and owes a reply."""
        self.timeout_s = start_timeout_s
        self.deadline = time.monotonic() + start_timeout_s
        """When the reply to its task is due at the latest."""

    def __repr__(self) -> str:
        return f"{self.name} (pid {self.proc.pid})"

    def send(self, msg: Any, task: str, timeout_s: float) -> None:
        """Give it a task (`msg`, named `task` in errors) to answer within `timeout_s`."""
        try:
            self.conn.send(msg)
        except OSError:  # BrokenPipeError, ConnectionResetError: it is gone
            raise self.died() from None
        self.task, self.busy, self.timeout_s = task, True, timeout_s
        self.deadline = time.monotonic() + timeout_s

    def died(self) -> WorkerError:
        self.proc.join(timeout=2)
        return WorkerError(
            f"{self} {describe_exit(self.proc.exitcode)} while {self.task}",
            "see the worker's output above; rerun (seeded runs repeat exactly), with fewer workers if memory ran out",
        )

    def stop(self, timeout_s: float = 5.0) -> None:
        """Ask it to leave (a busy one is terminated at once), then terminate, then kill: it is
        gone when this returns."""
        if self.proc.is_alive() and not self.busy:
            try:
                self.conn.send(STOP)
            except OSError:
                pass
            self.proc.join(timeout_s)
        for end in (self.proc.terminate, self.proc.kill):
            if not self.proc.is_alive():
                break
            end()
            self.proc.join(timeout_s)
        self.conn.close()


def replies(workers: Sequence[Worker]) -> list[tuple[Worker, Any]]:
    """Wait until at least one of `workers` (each holding a task) replies; their replies.

    Raises `WorkerError` when one of them is gone, or when one's reply is past its deadline. A
    reply that is an exception packed by the worker is raised here.
    """
    late = min(workers, key=lambda w: w.deadline)
    ready = wait(
        [w.conn for w in workers] + [w.proc.sentinel for w in workers],
        timeout=max(0.0, late.deadline - time.monotonic()),
    )
    if not ready:
        raise WorkerError(
            f"{late} sent nothing for {late.timeout_s:.0f} s while {late.task}: it hung, and was stopped",
            "see the worker's output above; raise the timeout if the task is just slow",
        )
    out = []
    for w in workers:
        if w.conn in ready or (w.proc.sentinel in ready and w.conn.poll()):
            try:
                msg = w.conn.recv()
            except (EOFError, OSError):
                raise w.died() from None
            w.busy = False
            out.append((w, msg))
        elif w.proc.sentinel in ready:
            raise w.died()
    for w, (status, payload) in out:
        if status == "init_error":
            exc, tb = payload
            if isinstance(exc, DemolearnError):  # bad input: its message already says what to fix
                raise exc
            raise WorkerError(
                f"{w} could not start: {type(exc).__name__}: {' '.join(str(exc).split())}",
                "check the env metadata and the simulator / GL set-up (MUJOCO_GL)",
            ) from exc
        if status == "error":
            exc, tb = payload
            exc.add_note(f"raised in {w} while {w.task}; the worker's traceback:\n{tb}")
            raise exc
    return out


# ----------------------------------------------------------------------------- an ordered job map
def _serve(
    conn: Connection, fn: Callable[[Any], Any], initializer: Callable[..., None] | None, initargs: tuple[Any, ...]
) -> None:
    """A job worker: initialize, say ready, then answer each job with ("ok", fn(job)) or ("error", exc)."""
    try:
        if initializer is not None:
            initializer(*initargs)
    except Exception as exc:  # noqa: BLE001 - sent to the parent, which raises it
        conn.send(("init_error", pack_exception(exc)))
        return
    conn.send(("ready", None))
    while (job := conn.recv()) is not STOP:
        try:
            reply = ("ok", fn(job))
        except Exception as exc:  # noqa: BLE001 - sent to the parent, which raises it
            reply = ("error", pack_exception(exc))
        conn.send(reply)


def ordered_map(
    fn: Callable[[Any], Any],
    jobs: Sequence[Any],
    *,
    workers: int,
    start_method: str,
    initializer: Callable[..., None] | None = None,
    initargs: tuple[Any, ...] = (),
    timeout_s: float,
    name: str,
    label: Callable[[Any], str] = str,
    window: int | None = None,
) -> Iterator[Any]:
    """`fn(job)` for each job, computed by `workers` processes, yielded in job order.

    `timeout_s` bounds each job (`START_TIMEOUT_S` each worker's start); `label(job)` names a job in errors
    ("making demo 3"). At most `window` (default 4 per worker) jobs are dispatched past the
    oldest result not yet yielded, which bounds the results held in memory.
    """
    window = window or 4 * workers
    ctx = mp.get_context(start_method)
    pool = [Worker(ctx, _serve, (fn, initializer, initargs), f"{name} worker {k}") for k in range(workers)]
    holding: dict[Worker, int | None] = dict.fromkeys(pool)  # worker -> its job's index (None: starting)
    idle: deque[Worker] = deque()
    done: dict[int, Any] = {}
    sent = yielded = 0
    try:
        while yielded < len(jobs):
            while idle and sent < min(len(jobs), yielded + window):
                w = idle.popleft()
                w.send(jobs[sent], label(jobs[sent]), timeout_s)
                holding[w] = sent
                sent += 1
            if yielded in done:
                yielded += 1
                yield done.pop(yielded - 1)
                continue
            for w, (status, payload) in replies(list(holding)):
                index = holding.pop(w)
                if status == "ok" and index is not None:
                    done[index] = payload
                idle.append(w)
    finally:
        for w in pool:
            w.stop()
