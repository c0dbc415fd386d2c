"""Who owns what on disk while a study runs: the database, a cached dataset, a run folder.

Each is owned through an advisory `flock` on a lock file, which the kernel releases when its
holder dies (SIGKILL and the OOM killer included), so a stale lock never needs clearing by hand:

- `<db>.lock`: held by the one driver of a database for its whole life (`DriverLock`); a second
  driver refuses at once, naming the first one's pid and host (written into the file).
- `<dataset>.lock`: held while a cached dataset is generated (`hold`), so two drivers sharing a
  folder generate it once and never replace it under runs that use it.
- `<run dir>/.lock`: held by the trainer working in a run folder (`train.run_folder.RunFolder`);
  the driver reads it (`folder_locked`) and takes it before it clears the folder
  (`clear_run_folder`), so it never deletes a folder a trainer is writing.

Lock files are never deleted (a deleted lock file would let two holders lock two inodes).
"""

from __future__ import annotations

import fcntl
import os
import shutil
import socket
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import TracebackType
from typing import Self

from demolearn.errors import DemolearnError
from demolearn.train.run_folder import RunFiles

RUN_LOCK = RunFiles.LOCK
"""A run folder's lock file (the trainer's: `train.run_folder`)."""


def _who() -> str:
    return f"pid {os.getpid()} on {socket.gethostname()}"


def _try_lock(fd: int) -> bool:
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    return True


def _holder(fd: int) -> str:
    os.lseek(fd, 0, os.SEEK_SET)
    return os.read(fd, 256).decode("utf-8", "replace").strip() or "pid ? on ?"


def _stamp(fd: int) -> None:
    os.ftruncate(fd, 0)
    os.pwrite(fd, _who().encode(), 0)


class DriverLock:
    """The lock of the one driver of a database, held from construction to `release()`."""

    def __init__(self, db: Path) -> None:
        self.path = Path(db).with_name(Path(db).name + ".lock")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fd: int | None = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        if not _try_lock(self._fd):
            holder = _holder(self._fd)
            os.close(self._fd)
            self._fd = None
            raise DemolearnError(
                f"another study driver ({holder}) is running on this database",
                "wait for it to finish, or stop it and run again",
                path=db,
            )
        _stamp(self._fd)

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the only descriptor drops the flock
            self._fd = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, typ: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.release()


@contextmanager
def hold(lock_path: Path, *, on_wait: Callable[[str], None] | None = None) -> Iterator[None]:
    """Hold `lock_path`'s flock for the block, waiting for another holder (`on_wait(holder)` says so)."""
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        if not _try_lock(fd):
            if on_wait is not None:
                on_wait(_holder(fd))
            fcntl.flock(fd, fcntl.LOCK_EX)
        _stamp(fd)
        yield
    finally:
        os.close(fd)


def folder_locked(run_dir: Path) -> bool:
    """Whether a trainer (this process's included) holds the run folder's `.lock` now."""
    try:
        fd = os.open(Path(run_dir) / RUN_LOCK, os.O_RDONLY)
    except (FileNotFoundError, NotADirectoryError):
        return False
    try:
        return not _try_lock(fd)
    finally:
        os.close(fd)  # drops the probe's lock, if it took one


def lock_holder(run_dir: Path) -> str:
    """What the trainer wrote into the run folder's `.lock` (its pid), or '?'."""
    try:
        return (Path(run_dir) / RUN_LOCK).read_text().strip() or "?"
    except OSError:
        return "?"


def clear_run_folder(run_dir: Path) -> bool:
    """Delete the run folder, holding its `.lock` while doing so; False (nothing deleted) if a
    trainer holds the lock. The caller checks first that it holds no finished run. Anything but a
    folder at that path (a file, a symlink) is left for the trainer to refuse."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir() or run_dir.is_symlink():  # nothing, or not a folder this driver made: left alone
        return True
    lock = run_dir / RUN_LOCK
    if not lock.is_file():
        shutil.rmtree(run_dir)
        return True
    fd = os.open(lock, os.O_RDONLY)
    try:
        if not _try_lock(fd):
            return False
        shutil.rmtree(run_dir)  # the lock file goes last with its folder, still locked by us
        return True
    finally:
        os.close(fd)
