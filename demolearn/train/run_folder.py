"""A run's folder: owned by one trainer at a time, never mixed with another run, consistent after a kill.

Layout: `config.json`, `log.jsonl`, `tb/`, `checkpoints/{last,best,epoch_N}.pt`, `videos/epoch_N.mp4`,
`summary.json`, and `.lock` (held with `flock` while a trainer works in the folder).

The checkpoint `last.pt` is the timeline: a run killed anywhere resumes from it, and whatever the
killed process wrote after it (a log line, an evaluated checkpoint, a new `best.pt`, a video) is
cut back on resume (`rewind`), so the resumed run rewrites those epochs exactly once.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import re
import shutil
from pathlib import Path

from demolearn.errors import DemolearnError
from demolearn.fileio import atomic_copy, atomic_write_text

_EPOCH_FILE = re.compile(r"epoch_(\d+)\.(pt|mp4)$")


RUN_MARKERS = ("config.json", "checkpoints/last.pt")
"""Files only a run folder holds: `--force` replaces a folder with one of them, and no other."""


def _holds_nothing(path: Path) -> bool:
    """Missing, empty, or holding only what a trainer that stopped before its config makes (`.lock`,
    an empty `checkpoints/`)."""
    if not path.is_dir():
        return True
    for child in path.iterdir():
        if child.name == ".lock" and child.is_file():
            continue
        if child.name == "checkpoints" and child.is_dir() and not child.is_symlink() and not any(child.iterdir()):
            continue
        return False
    return True


def refuse_existing_run(path: Path, *, force: bool) -> None:
    """A new run needs an empty (or missing) folder; `force` replaces a run folder, and nothing else."""
    if _holds_nothing(path):
        return
    if not force:
        raise DemolearnError(
            "run folder already holds a run",
            "continue it with --resume, pick another --out, or replace it with --force",
            path=path,
        )
    if not any((path / m).is_file() for m in RUN_MARKERS):
        raise DemolearnError(
            f"is not empty and holds no run ({' or '.join(RUN_MARKERS)}): --force replaces only a run folder",
            "pass a new or empty folder as --out",
            path=path,
        )


class RunFolder:
    """Holds the folder's lock from construction to `release()`."""

    def __init__(self, path: Path, *, resume: bool, force: bool = False) -> None:
        self.path = Path(path)
        self._made = not self.path.exists()
        if not resume and not _holds_nothing(self.path):
            refuse_existing_run(self.path, force=force)
            self._lock_or_fail()  # never clear a folder another trainer is writing
            refuse_existing_run(self.path, force=force)  # what it holds now, with the lock held
            for child in self.path.iterdir():
                if child.name != ".lock":
                    shutil.rmtree(child) if child.is_dir() and not child.is_symlink() else child.unlink()
        else:
            self._lock_or_fail()
        self._fresh = not resume or not (self.path / "config.json").exists()
        self.checkpoints.mkdir(exist_ok=True)

    def _lock_or_fail(self) -> None:
        self.path.mkdir(parents=True, exist_ok=True)
        self._lock = open(self.path / ".lock", "a+")  # noqa: SIM115 - held until release()
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._lock.seek(0)
            holder = self._lock.read().strip() or "?"
            self._lock.close()
            raise DemolearnError(
                f"another trainer (pid {holder}) is using this run folder",
                "wait for it to finish, or train into another --out",
                path=self.path,
            ) from None
        self._lock.seek(0)
        self._lock.truncate()
        self._lock.write(str(os.getpid()))
        self._lock.flush()

    def discard_if_unstarted(self) -> None:
        """After a failure before the run wrote its config: remove what this trainer made (the lock,
        an empty `checkpoints/`, the folder if it made it), so the next `train` starts here."""
        if not self._fresh or (self.path / "config.json").exists():
            return
        with contextlib.suppress(OSError):
            self.checkpoints.rmdir()  # only if empty
        if _holds_nothing(self.path):
            (self.path / ".lock").unlink(missing_ok=True)
            if self._made:
                with contextlib.suppress(OSError):
                    self.path.rmdir()

    def release(self) -> None:
        if not self._lock.closed:
            fcntl.flock(self._lock, fcntl.LOCK_UN)
            self._lock.close()

    @property
    def checkpoints(self) -> Path:
        return self.path / "checkpoints"

    @property
    def last(self) -> Path:
        return self.checkpoints / "last.pt"

    @property
    def best(self) -> Path:
        return self.checkpoints / "best.pt"

    def epoch_checkpoint(self, epoch: int) -> Path:
        return self.checkpoints / f"epoch_{epoch}.pt"

    def video(self, epoch: int) -> Path:
        return self.path / "videos" / f"epoch_{epoch}.mp4"

    def rewind(self, epoch: int, best_epoch: int | None) -> None:
        """Cut the folder back to the state after `epoch` (0: nothing trained).

        Drops log lines, evaluated checkpoints and videos of later epochs, and points `best.pt`
        at `best_epoch`'s checkpoint (the resumed timeline's best), or removes it.
        """
        log = self.path / "log.jsonl"
        if log.is_file():
            kept = []
            for line in log.read_text().splitlines():
                try:
                    row = json.loads(line)
                except json.JSONDecodeError:
                    continue  # a line torn by the kill
                if isinstance(row, dict) and isinstance(row.get("epoch"), int) and row["epoch"] <= epoch:
                    kept.append(line)
            atomic_write_text(log, "".join(line + "\n" for line in kept))
        for folder in (self.checkpoints, self.path / "videos"):
            for p in folder.glob("epoch_*") if folder.is_dir() else ():
                m = _EPOCH_FILE.search(p.name)
                if m and int(m.group(1)) > epoch:
                    p.unlink()
            for p in folder.glob(".*.tmp-*") if folder.is_dir() else ():
                p.unlink()  # temp files of writes the kill interrupted
        if best_epoch is not None and self.epoch_checkpoint(best_epoch).is_file():
            atomic_copy(self.epoch_checkpoint(best_epoch), self.best)
        else:
            self.best.unlink(missing_ok=True)
        if epoch == 0:
            shutil.rmtree(self.path / "tb", ignore_errors=True)
