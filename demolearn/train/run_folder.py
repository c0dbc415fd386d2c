"""A run's folder: owned by one trainer at a time, never mixed with another run, consistent after a kill.

Layout (`RunFiles`, its one home): `config.json`, `log.jsonl`, `tb/`, `checkpoints/{last,best,epoch_N}.pt`,
`videos/epoch_N.mp4`, `summary.json`, and `.lock` (held with `flock` while a trainer works in the folder).
`RunFolder` writes it, holding the lock; `read_run` reads it (`RunRecord`), taking none.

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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from demolearn.errors import DemolearnError
from demolearn.fileio import atomic_copy, atomic_write_text

_EPOCH_FILE = re.compile(r"epoch_(\d+)\.(pt|mp4)$")


class RunFiles:
    """The names of a run folder's files and folders."""

    CONFIG = "config.json"
    LOG = "log.jsonl"
    SUMMARY = "summary.json"
    TB = "tb"
    CHECKPOINTS = "checkpoints"
    BEST = "best.pt"
    LAST = "last.pt"
    VIDEOS = "videos"
    LOCK = ".lock"

    @staticmethod
    def epoch_checkpoint(epoch: int) -> str:
        return f"epoch_{epoch}.pt"

    @staticmethod
    def video(epoch: int) -> str:
        return f"epoch_{epoch}.mp4"


_NAMED = {"best": RunFiles.BEST, "last": RunFiles.LAST}
_EPOCH_CHECKPOINT = re.compile(r"epoch_(0|[1-9]\d*)\.pt")
_EPOCH_VIDEO = re.compile(r"epoch_(0|[1-9]\d*)\.mp4")


def read_run(path: str | Path) -> RunRecord:
    """A read-only view of the run folder at `path` (it need not exist); takes no lock."""
    return RunRecord(Path(path))


@dataclass(frozen=True)
class RunRecord:
    """A run folder as data: its paths, and what its files hold (None / empty where they are missing)."""

    path: Path

    @property
    def config_path(self) -> Path:
        return self.path / RunFiles.CONFIG

    @property
    def log_path(self) -> Path:
        return self.path / RunFiles.LOG

    @property
    def summary_path(self) -> Path:
        return self.path / RunFiles.SUMMARY

    @property
    def tb_dir(self) -> Path:
        return self.path / RunFiles.TB

    @property
    def checkpoints_dir(self) -> Path:
        return self.path / RunFiles.CHECKPOINTS

    @property
    def videos_dir(self) -> Path:
        return self.path / RunFiles.VIDEOS

    @property
    def lock_path(self) -> Path:
        return self.path / RunFiles.LOCK

    def checkpoint_path(self, which: str | int = "best") -> Path:
        """Where checkpoint `which` ("best", "last" or an epoch number) lives, whether or not it exists."""
        if isinstance(which, int) and not isinstance(which, bool):
            return self.checkpoints_dir / RunFiles.epoch_checkpoint(which)
        if which not in _NAMED:
            raise ValueError(f"checkpoint {which!r}: expected 'best', 'last' or an epoch number")
        return self.checkpoints_dir / _NAMED[which]

    def video_path(self, epoch: int) -> Path:
        return self.videos_dir / RunFiles.video(epoch)

    def config(self) -> dict[str, Any] | None:
        """`config.json` (`RunConfig.to_json()`), None if absent; a file that is not JSON raises ValueError."""
        return _read_json(self.config_path)

    def summary(self) -> dict[str, Any] | None:
        """`summary.json`, None if absent (the run has not finished); a file that is not JSON raises ValueError."""
        return _read_json(self.summary_path)

    @property
    def finished(self) -> bool:
        """The run wrote `summary.json` (its last write)."""
        return self.summary_path.is_file()

    def log_lines(self) -> list[tuple[str, dict[str, Any]]]:
        """`log.jsonl`'s rows with their text, in file order: a torn line (a kill mid-write) and rows
        that are not JSON objects are skipped."""
        if not self.log_path.is_file():
            return []
        rows = []
        for line in self.log_path.read_text().splitlines():
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(row, dict):
                rows.append((line, row))
        return rows

    def epochs(self) -> list[dict[str, Any]]:
        """`log.jsonl`'s rows in file order (a resumed run may log an epoch twice: the later one counts)."""
        return [row for _, row in self.log_lines()]

    def checkpoint(self, which: str | int = "best") -> Path | None:
        """Checkpoint `which` ("best", "last" or an epoch number), None if the file is missing."""
        path = self.checkpoint_path(which)
        return path if path.is_file() else None

    def checkpoints(self) -> dict[str | int, Path]:
        """Every checkpoint there is: "best", "last", then the epochs' in epoch order."""
        found: dict[str | int, Path] = {k: p for k in _NAMED if (p := self.checkpoint_path(k)).is_file()}
        found.update(sorted(_numbered(self.checkpoints_dir, _EPOCH_CHECKPOINT).items()))
        return found

    def best_or_last(self) -> Path | None:
        """The selected policy's checkpoint: `best.pt`, else `last.pt`, else None."""
        return self.checkpoint("best") or self.checkpoint("last")

    def videos(self) -> dict[int, Path]:
        """Every rollout video there is, by epoch, in epoch order."""
        return dict(sorted(_numbered(self.videos_dir, _EPOCH_VIDEO).items()))


def _read_json(path: Path) -> dict[str, Any] | None:
    if not path.is_file():
        return None
    data = json.loads(path.read_text())
    return data if isinstance(data, dict) else None


def _numbered(folder: Path, pattern: re.Pattern[str]) -> dict[int, Path]:
    """The files in `folder` named `pattern` (epoch_N.*), by N."""
    if not folder.is_dir():
        return {}
    return {int(m.group(1)): p for p in folder.iterdir() if (m := pattern.fullmatch(p.name)) and p.is_file()}


RUN_MARKERS = (RunFiles.CONFIG, f"{RunFiles.CHECKPOINTS}/{RunFiles.LAST}")
"""Files only a run folder holds: `--force` replaces a folder with one of them, and no other."""


def _holds_nothing(path: Path) -> bool:
    """Missing, empty, or holding only what a trainer that stopped before its config makes (`.lock`,
    an empty `checkpoints/`)."""
    if not path.is_dir():
        return True
    for child in path.iterdir():
        if child.name == RunFiles.LOCK and child.is_file():
            continue
        if (
            child.name == RunFiles.CHECKPOINTS
            and child.is_dir()
            and not child.is_symlink()
            and not any(child.iterdir())
        ):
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
    """Holds the folder's lock from construction to `release()`; `record` reads what it holds."""

    def __init__(self, path: Path, *, resume: bool, force: bool = False) -> None:
        self.path = Path(path)
        self.record = RunRecord(self.path)
        self._made = not self.path.exists()
        if not resume and not _holds_nothing(self.path):
            refuse_existing_run(self.path, force=force)
            self._lock_or_fail()  # never clear a folder another trainer is writing
            refuse_existing_run(self.path, force=force)  # what it holds now, with the lock held
            for child in self.path.iterdir():
                if child.name != RunFiles.LOCK:
                    shutil.rmtree(child) if child.is_dir() and not child.is_symlink() else child.unlink()
        else:
            self._lock_or_fail()
        self._fresh = not resume or not self.record.config_path.exists()
        self.checkpoints.mkdir(exist_ok=True)

    def _lock_or_fail(self) -> None:
        self.path.mkdir(parents=True, exist_ok=True)
        self._lock = open(self.record.lock_path, "a+")  # noqa: SIM115 - held until release()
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
        if not self._fresh or self.record.config_path.exists():
            return
        with contextlib.suppress(OSError):
            self.checkpoints.rmdir()  # only if empty
        if _holds_nothing(self.path):
            self.record.lock_path.unlink(missing_ok=True)
            if self._made:
                with contextlib.suppress(OSError):
                    self.path.rmdir()

    def release(self) -> None:
        if not self._lock.closed:
            fcntl.flock(self._lock, fcntl.LOCK_UN)
            self._lock.close()

    @property
    def checkpoints(self) -> Path:
        return self.record.checkpoints_dir

    @property
    def last(self) -> Path:
        return self.record.checkpoint_path("last")

    @property
    def best(self) -> Path:
        return self.record.checkpoint_path("best")

    def epoch_checkpoint(self, epoch: int) -> Path:
        return self.record.checkpoint_path(epoch)

    def video(self, epoch: int) -> Path:
        return self.record.video_path(epoch)

    def rewind(self, epoch: int, best_epoch: int | None) -> None:
        """Cut the folder back to the state after `epoch` (0: nothing trained).

        Drops log lines, evaluated checkpoints and videos of later epochs, and points `best.pt`
        at `best_epoch`'s checkpoint (the resumed timeline's best), or removes it.
        """
        log = self.record.log_path
        if log.is_file():  # a line torn by the kill is dropped
            kept = [
                line
                for line, row in self.record.log_lines()
                if isinstance(row.get("epoch"), int) and row["epoch"] <= epoch
            ]
            atomic_write_text(log, "".join(line + "\n" for line in kept))
        for folder in (self.checkpoints, self.record.videos_dir):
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
            shutil.rmtree(self.record.tb_dir, ignore_errors=True)
