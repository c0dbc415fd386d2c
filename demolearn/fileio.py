"""Atomic file writes: write a temp sibling, then rename over the target."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.tmp-{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, p)
    return p


def atomic_save(path: str | os.PathLike[str], save: Callable[[Path], Any]) -> Path:
    """Call `save(tmp_path)` then rename the result onto `path`."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.tmp-{os.getpid()}")
    try:
        save(tmp)
        os.replace(tmp, p)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return p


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
    ancestor = p.absolute().parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise DemolearnError(f"cannot create the {what}: {ancestor} is not a directory", "pass a path in a folder",
                             path=p)
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise DemolearnError(f"cannot write the {what}: folder {ancestor} is not writable",
                             "pass a path in a writable folder", path=p)
    return p
