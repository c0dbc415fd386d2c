"""What a worker runs: train one run, read its folder back into a `RunOutcome`.

Every executor (`study.executor`'s local ones, `study.ray_executor.RayExecutor`) hands a
`RunTask` to `execute_run`, in this process, a spawned one or a Ray task. A run that raises is an
outcome (`ok=False` with a one-line error), never an executor failure; its full traceback is
kept in the run folder as `failure.txt`. A run refused because another trainer holds its
folder's lock comes back `busy`: the driver leaves it as it was, neither failed nor written into.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
import traceback
from functools import lru_cache
from pathlib import Path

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
