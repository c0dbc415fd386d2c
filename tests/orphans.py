"""Finding a process's descendants in /proc, and waiting for them to be gone (Linux)."""

from __future__ import annotations

import os
import time
from pathlib import Path


def _stat(pid: int) -> tuple[str, int] | None:
    """(state, parent pid) of a process, or None when it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2 :].split()  # the name, in parentheses, may hold spaces
    return fields[0], int(fields[1])


def descendants(pid: int) -> set[int]:
    """Every live process below `pid` (children, their children, ...)."""
    parents: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit() and (st := _stat(int(entry))) is not None and st[0] != "Z":
            parents[int(entry)] = st[1]
    found: set[int] = set()
    frontier = {pid}
    while frontier:
        frontier = {p for p, parent in parents.items() if parent in frontier} - found
        found |= frontier
    return found


def alive(pids: set[int]) -> set[int]:
    """Those of `pids` still running (a zombie counts as gone: it runs nothing)."""
    return {p for p in pids if (st := _stat(p)) is not None and st[0] != "Z"}


def wait_gone(pids: set[int], timeout_s: float) -> set[int]:
    """Wait up to `timeout_s` for `pids` to end; those still alive then."""
    deadline = time.monotonic() + timeout_s
    while (left := alive(pids)) and time.monotonic() < deadline:
        time.sleep(0.1)
    return left


def wait_for_descendants(pid: int, count: int, timeout_s: float) -> set[int]:
    """Wait until `pid` has at least `count` descendants; them (fewer if the timeout passed)."""
    deadline = time.monotonic() + timeout_s
    while len(found := descendants(pid)) < count and time.monotonic() < deadline:
        time.sleep(0.05)
    return found
