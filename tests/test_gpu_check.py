"""`benchmarks/gpu_check.sh` on a machine without CUDA: one line saying so, exit status 2, nothing run."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
NO_CUDA = "gpu_check: no CUDA device (torch.cuda.is_available() is False); nothing run"


@pytest.mark.skipif(torch.cuda.is_available(), reason="with CUDA the script runs its minutes-long checks")
def test_without_cuda_it_says_so_and_exits_2(tmp_path: Path) -> None:
    work = tmp_path / "work"
    env = {**os.environ, "PYTHON": sys.executable, "GPU_CHECK_DIR": str(work)}
    out = subprocess.run(
        ["bash", str(ROOT / "benchmarks" / "gpu_check.sh")],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert out.returncode == 2, out.stdout + out.stderr
    assert out.stdout.splitlines() == [NO_CUDA], out.stdout
    assert not work.exists(), "nothing should run (nor a work folder be made) without CUDA"
