"""Atomic, durable file writes: write a temp sibling, fsync it, rename it over the target, fsync the folder.

After a crash (a kill, a power cut) the target holds either its old bytes or the complete new
ones, and a finished write is on disk: the data is flushed before the rename, and the folder's
entry after it (POSIX makes a rename durable only once the directory is synced).
"""

from __future__ import annotations

import hashlib
import os
import shutil
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path
from typing import Any


def fsync_path(path: str | os.PathLike[str]) -> None:
    """Flush a file's (or a folder's) data and metadata to disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def temp_sibling(path: Path) -> Path:
    """The temp name a write to `path` goes through: hidden, per process, in the same folder, and
    ending in `path`'s suffix (writers such as imageio pick the format from it)."""
    return path.with_name(f".{path.stem}.tmp-{os.getpid()}{path.suffix}")


def atomic_save(path: str | os.PathLike[str], save: Callable[[Path], Any]) -> Path:
    """Call `save(tmp_path)`, then make the result durable and rename it onto `path`.

    A failure (or an interrupt) inside `save` removes the temp file and leaves `path` untouched.
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_sibling(p)
    try:
        save(tmp)
        fsync_path(tmp)
        os.replace(tmp, p)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_path(p.parent)
    return p


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    return atomic_save(path, lambda tmp: tmp.write_text(text))


def atomic_copy(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> Path:
    """Copy `src` to `dst` atomically and durably (`dst` is never seen half-written)."""
    return atomic_save(dst, lambda tmp: shutil.copyfile(src, tmp))


@lru_cache(maxsize=256)
def _sha256(path: str, size: int, mtime_ns: int) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def sha256_file(path: str | os.PathLike[str]) -> str:
    """Hex sha256 of a file's bytes (streamed at disk speed; memoized per path, size and mtime)."""
    st = os.stat(path)
    return _sha256(str(Path(path).resolve()), st.st_size, st.st_mtime_ns)


def write_video(path: str | os.PathLike[str], frames: list[Any], fps: int = 20) -> Path:
    """RGB frames (H, W, 3 uint8) to an mp4, atomically and durably (ffmpeg through imageio).

    imageio-ffmpeg starts ffmpeg with `preexec_fn=os.setpgrp` unless told not to, and a
    `preexec_fn` makes CPython fork the whole caller instead of vfork-ing it. A trainer holds GBs of
    reserved address space (torch, MuJoCo arenas: 21 GB of private writable mappings in a Can
    BC-RNN run), and that fork failed with ENOMEM with 16 GB free, at a study run's last
    evaluation. Without it ffmpeg shares the terminal's Ctrl-C, which only ends a write that
    `atomic_save` then discards.
    """
    import imageio

    os.environ.setdefault("IMAGEIO_FFMPEG_NO_PREVENT_SIGINT", "1")

    def save(tmp: Path) -> None:
        with imageio.get_writer(tmp, fps=fps, macro_block_size=1) as writer:
            for frame in frames:
                writer.append_data(frame)  # type: ignore[attr-defined]

    return atomic_save(path, save)


def _check_writable_ancestor(p: Path, what: str) -> None:
    """Refuse a path whose nearest existing ancestor is not a writable directory."""
    from demolearn.errors import DemolearnError

    ancestor = p.absolute().parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise DemolearnError(
            f"cannot create the {what}: {ancestor} is not a directory", "pass a path in a folder", path=p
        )
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise DemolearnError(
            f"cannot write the {what}: folder {ancestor} is not writable", "pass a path in a writable folder", path=p
        )


def check_output(path: str | os.PathLike[str], *, force: bool = False, what: str = "output") -> Path:
    """Refuse, before any work, an output that cannot or should not be written.

    A directory (or a path ending in `/`), an existing file without `force`, and a path whose
    nearest existing ancestor is not a writable directory are errors; missing parent folders
    are fine (writers create them). Returns the path.
    """
    from demolearn.errors import DemolearnError

    text = os.fspath(path)
    p = Path(text)
    if text.endswith(("/", os.sep)) or p.is_dir():
        raise DemolearnError(f"the {what} is a directory, not a file path", "name a file, e.g. DIR/out.hdf5", path=p)
    if p.exists() or p.is_symlink():
        if not force:
            raise DemolearnError(f"the {what} already exists", "pass --force to overwrite it, or a new path", path=p)
        if not p.is_file():
            raise DemolearnError(f"the {what} exists and is not a regular file", "pass a file path", path=p)
    _check_writable_ancestor(p, what)
    return p


def check_output_dir(
    path: str | os.PathLike[str], *, force: bool = False, what: str = "output folder", marker: str | None = None
) -> Path:
    """Refuse, before any work, an output folder that cannot or should not be written.

    An existing file is an error; an existing folder is one unless `force`, and even then unless it
    is empty or holds `marker` (a file a previous write of this kind left, e.g. `meta/info.json`):
    `--force` never deletes an unrelated folder. The nearest existing ancestor must be a writable
    directory. Returns the path.
    """
    from demolearn.errors import DemolearnError

    p = Path(path)
    if p.exists() or p.is_symlink():
        if not p.is_dir() or p.is_symlink():
            raise DemolearnError(f"the {what} exists and is not a folder", "pass a new folder path", path=p)
        if not force:
            raise DemolearnError(f"the {what} already exists", "pass --force to replace it, or a new path", path=p)
        if any(p.iterdir()) and not (marker and (p / marker).is_file()):
            raise DemolearnError(
                f"the {what} is not empty and holds no {marker}: --force replaces only a folder this command wrote",
                "pass a new or empty folder",
                path=p,
            )
    _check_writable_ancestor(p, what)
    return p


def _remove_stale_dirs(path: Path) -> None:
    for tmp in path.parent.glob(f".{path.name}.*-*"):
        pid = tmp.name.rsplit("-", 1)[-1]
        if not tmp.is_dir() or not pid.isdigit():
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            shutil.rmtree(tmp, ignore_errors=True)
        except PermissionError:
            pass


def atomic_dir(path: str | os.PathLike[str], build: Callable[[Path], Any]) -> Path:
    """Call `build(tmp_dir)` in a hidden temp folder beside `path`, sync it, and rename it onto `path`.

    A failure (or an interrupt) inside `build` removes the temp folder and leaves `path` untouched.
    An existing `path` is first renamed aside and removed after the new folder is in place, so a
    crash leaves the old folder (possibly under its aside name, `.NAME.old-PID`) or the new one,
    never a half-written one under `path`.
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale_dirs(p)
    tmp = p.with_name(f".{p.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        build(tmp)
        for root, dirs, files in os.walk(tmp):
            for name in files:
                fsync_path(os.path.join(root, name))
            fsync_path(root)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = p.with_name(f".{p.name}.old-{os.getpid()}")
    if p.exists():
        os.replace(p, old)
    os.replace(tmp, p)
    fsync_path(p.parent)
    shutil.rmtree(old, ignore_errors=True)
    return p
