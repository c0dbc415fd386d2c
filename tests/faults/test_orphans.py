"""A SIGKILLed `demolearn generate --workers 2` takes its workers with it (within 10 s), as the
study driver does its runs (`tests/study/test_ownership.py`): each worker asks the kernel for a
SIGKILL when its parent dies (`envs.workers.die_with_parent`). Without it a forked worker holds
its own copy of the parent's pipe end, never sees EOF, and lives on under init for minutes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from tests.orphans import descendants, wait_for_descendants, wait_gone


def test_sigkilled_generate_leaves_no_worker(tmp_path: Path) -> None:
    out = tmp_path / "lift.hdf5"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "demolearn.cli",
            "generate",
            "--task",
            "lift",
            "--num-demos",
            "200",
            "--workers",
            "2",
            "--out",
            str(out),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env={**os.environ, "DEMOLEARN_NO_PROGRESS": "1"},
    )
    try:
        kids = wait_for_descendants(proc.pid, 2, timeout_s=120)
        assert len(kids) >= 2 and proc.poll() is None, kids
        time.sleep(2.0)  # into their first demos
        kids = descendants(proc.pid)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    assert wait_gone(kids, 10.0) == set(), "generate's workers outlived it"
    assert not out.exists()
