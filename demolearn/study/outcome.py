"""What a finished run hands back to the driver, read from its run folder by the worker.

The worker (in-process now, a Ray task later) turns the run folder into plain data, so the
driver, which alone writes the database, never needs the folder itself: on a cluster the folder
may live on another node's disk.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from demolearn.train.run_folder import read_run


@dataclass(frozen=True)
class Artifact:
    """A file a run produced (checkpoint, video) or its folder."""

    kind: str
    """`run_dir`, `checkpoint` or `video`."""
    path: str
    bytes: int | None = None


@dataclass(frozen=True)
class RunTask:
    """What an executor needs to train one run: picklable, JSON-only."""

    run_id: str
    config: dict[str, Any]
    """`RunConfig.to_json()`, with the run folder and the dataset's path on the worker."""
    resume: bool
    """Continue from `checkpoints/last.pt` (`train(cfg, resume=True)`)."""


@dataclass
class RunOutcome:
    """The result of one attempt at a run."""

    run_id: str
    ok: bool
    node: str
    """Host (and process) that ran it."""
    wall_s: float
    """Wall time of this attempt."""
    error: str | None = None
    """One line: exception type and the first line of its message."""
    summary: dict[str, Any] | None = None
    """`summary.json` (None when the run failed before writing it)."""
    epochs: list[dict[str, Any]] = field(default_factory=list)
    """`log.jsonl`, one dict per epoch (the last line wins for an epoch logged twice)."""
    artifacts: list[Artifact] = field(default_factory=list)
    busy: bool = False
    """The run did not start: another trainer holds its folder (the driver leaves the run as it was)."""
    version: str | None = None
    """demolearn's version that trained it (None: unknown, e.g. read back from a folder)."""
    commit: str | None = None
    """The git commit of the checkout that trained it (`-dirty`: with local changes)."""


def one_line(exc: BaseException, limit: int = 300) -> str:
    """`Type: first line of the message`, cut to `limit` characters."""
    text = str(exc).strip().splitlines()
    line = f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__
    return line if len(line) <= limit else line[: limit - 3] + "..."


def read_epochs(run_dir: Path, steps_per_epoch: int | None = None) -> list[dict[str, Any]]:
    """`log.jsonl` as one dict per epoch, in epoch order.

    A run killed between logging an epoch and checkpointing it logs that epoch again when
    resumed, so a later line replaces an earlier one; a torn last line (killed mid-write) is
    skipped. `train_s` is derived from the logged step rate when the schedule is known.
    """
    by_epoch: dict[int, dict[str, Any]] = {}
    for row in read_run(run_dir).epochs():
        if isinstance(row.get("epoch"), int):
            rate = row.get("train/steps_per_s")
            if steps_per_epoch and rate:
                row["train_s"] = steps_per_epoch / float(rate)
            by_epoch[row["epoch"]] = row
    return [by_epoch[e] for e in sorted(by_epoch)]


def read_artifacts(run_dir: Path) -> list[Artifact]:
    """The run folder, then its checkpoints and videos, each kind in file-name order."""
    record = read_run(run_dir)
    out = [Artifact("run_dir", str(record.path))]
    for kind, paths in (("checkpoint", record.checkpoints().values()), ("video", record.videos().values())):
        out.extend(Artifact(kind, str(p), os.path.getsize(p)) for p in sorted(paths))
    return out


def read_summary(run_dir: Path) -> dict[str, Any] | None:
    """`summary.json`, None when the run has not written it."""
    return read_run(run_dir).summary()
