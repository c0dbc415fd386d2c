"""A real run killed with SIGKILL and resumed ends with the same weights as an uninterrupted one."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import torch

from demolearn.train.checkpoint import load_checkpoint

ARGS = [
    "--algo",
    "bc_rnn",
    "--seed",
    "5",
    "--quiet",
    "--set",
    "train.num_epochs=6",
    "--set",
    "train.steps_per_epoch=15",
    "--set",
    "train.batch_size=16",
    "--set",
    "eval.every_epochs=0",
    "--set",
    "train.deterministic=true",
    "--set",
    "train.num_threads=1",
    "--set",
    "algo_config.rnn_hidden=64",
]


def _train(*extra: str) -> subprocess.Popen[bytes]:
    env = {**os.environ, "DEMOLEARN_NO_PROGRESS": "1"}
    return subprocess.Popen(
        [sys.executable, "-m", "demolearn.cli", "train", *extra],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )


def _epochs_logged(run: Path) -> int:
    log = run / "log.jsonl"
    return len(log.read_text().splitlines()) if log.exists() else 0


def test_sigkill_then_resume_matches_uninterrupted(lift_dataset: Path, tmp_path: Path) -> None:
    full, killed = tmp_path / "full", tmp_path / "killed"
    p = _train("--dataset", str(lift_dataset), "--out", str(full), *ARGS)
    assert p.wait(timeout=600) == 0, p.stderr.read().decode() if p.stderr else ""

    p = _train("--dataset", str(lift_dataset), "--out", str(killed), *ARGS)
    deadline = time.time() + 600
    while _epochs_logged(killed) < 3 and time.time() < deadline and p.poll() is None:
        time.sleep(0.05)
    assert p.poll() is None, "the run finished before it could be killed; make it longer"
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    interrupted_at = load_checkpoint(killed / "checkpoints" / "last.pt").epoch
    assert 2 <= interrupted_at < 6

    r = _train("--resume", str(killed))
    assert r.wait(timeout=600) == 0, r.stderr.read().decode() if r.stderr else ""
    a = load_checkpoint(full / "checkpoints" / "last.pt")
    b = load_checkpoint(killed / "checkpoints" / "last.pt")
    assert a.epoch == b.epoch == 6
    for name, tensor in a.algo_state["nets"].items():
        assert torch.equal(tensor, b.algo_state["nets"][name]), f"weights differ after resume: {name}"
    sa = json.loads((full / "summary.json").read_text())
    sb = json.loads((killed / "summary.json").read_text())
    assert sa["train_loss_by_epoch"] == sb["train_loss_by_epoch"]
    assert len(sb["train_loss_by_epoch"]) == 6
