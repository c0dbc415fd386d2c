"""SIGKILL while a command writes a dataset: the final path holds the old file or a complete new one.

Each command runs as a real process and is killed while its temp file exists (a write in
progress: generation, observation extraction, merging) or, for the quick in-place edits of filter
keys (`split`, `subset`), at a sweep of moments around the write. After every kill the target
either has exactly its old bytes or opens as a complete, valid dataset.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from demolearn.data.validate import require_valid


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _start(*args: str) -> subprocess.Popen[bytes]:
    env = {**os.environ, "DEMOLEARN_NO_PROGRESS": "1"}
    return subprocess.Popen(
        [sys.executable, "-m", "demolearn.cli", *args], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )


def _kill_while_writing(p: subprocess.Popen[bytes], target: Path, timeout: float = 300) -> bool:
    """SIGKILL `p` as soon as a temp sibling of `target` exists; True if it was caught writing."""
    deadline = time.time() + timeout
    while time.time() < deadline and p.poll() is None:
        if any(target.parent.glob(f".{target.stem}*tmp-*")):
            time.sleep(0.2)  # well inside the write
            os.kill(p.pid, signal.SIGKILL)
            p.wait()
            return True
        time.sleep(0.02)
    p.kill()
    p.wait()
    return False


def _old_or_complete(target: Path, old_sha: str | None) -> str:
    if not target.exists():
        assert old_sha is None, "the old file is gone"
        return "absent"
    if old_sha is not None and _sha(target) == old_sha:
        return "old"
    require_valid(target, full=True)  # raises on a partial or broken file
    return "new"


@pytest.mark.parametrize("command", ["generate", "extract-obs", "merge"])
def test_kill_mid_write_leaves_old_or_complete_file(command: str, lift_dataset: Path, tmp_path: Path) -> None:
    target = tmp_path / "out.hdf5"
    shutil.copyfile(lift_dataset, target)  # an old file that --force would replace
    old = _sha(target)
    if command == "generate":
        p = _start("generate", "--task", "lift", "--num-demos", "30", "--out", str(target), "--force")
    elif command == "extract-obs":
        p = _start(
            "dataset",
            "extract-obs",
            str(lift_dataset),
            str(target),
            "--cameras",
            "agentview",
            "--image-size",
            "48",
            "--force",
            "--quiet",
        )
    else:
        p = _start(
            "dataset",
            "merge",
            str(target),
            str(lift_dataset),
            str(lift_dataset),
            str(lift_dataset),
            "--force",
            "--quiet",
        )
    caught = _kill_while_writing(p, target)
    assert caught, f"{command} finished before it could be killed mid-write"
    assert _old_or_complete(target, old) == "old"


@pytest.mark.parametrize("command", ["split", "subset"])
def test_kill_around_an_in_place_edit_leaves_old_or_complete_file(
    command: str, lift_dataset: Path, tmp_path: Path
) -> None:
    outcomes = set()
    for delay in (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0):
        target = tmp_path / f"edit_{delay}.hdf5"
        shutil.copyfile(lift_dataset, target)
        old = _sha(target)
        if command == "split":
            p = _start("dataset", "split", str(target), "--ratio", "0.25", "--force")
        else:
            p = _start("dataset", "subset", str(target), "--fraction", "0.5", "--name", "half", "--force")
        time.sleep(delay)
        if p.poll() is None:
            os.kill(p.pid, signal.SIGKILL)
        p.wait()
        outcomes.add(_old_or_complete(target, old))
    assert outcomes <= {"old", "new"}
