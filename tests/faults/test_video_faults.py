"""Evaluation videos: a video that cannot be written never costs the evaluation; ffmpeg starts by vfork."""

from __future__ import annotations

import logging
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from demolearn.envs.pool import EnvPool
from demolearn.fileio import write_video
from demolearn.train.evaluate import run_rollouts
from tests.faults.injection import env_args_of, untrained_bc


def test_unwritable_video_keeps_the_evaluation(
    lift_dataset: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """The video's folder is a regular file: the episodes' results come back, with one warning."""
    blocker = tmp_path / "videos"
    blocker.write_text("not a folder")
    with EnvPool(env_args_of(lift_dataset), 1, render=("agentview", 32)) as pool, caplog.at_level(logging.WARNING):
        res = run_rollouts(
            untrained_bc(lift_dataset),
            pool,
            episodes=2,
            horizon=6,
            video_path=blocker / "e.mp4",
            video_episodes=1,
            show_progress=False,
        )
    assert res.episodes == 2 and res.lengths == [6, 6] and res.videos == []
    warned = [r.getMessage() for r in caplog.records if "not written" in r.getMessage()]
    assert len(warned) == 1 and "e.mp4" in warned[0]
    assert blocker.read_text() == "not a folder"


def test_ffmpeg_starts_without_preexec_fn(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """With a `preexec_fn` CPython forks the whole (multi-GB) caller, which failed with ENOMEM in a
    study run; without one it uses vfork. The real ffmpeg writes the file."""
    seen: list[Any] = []
    real = subprocess.Popen

    def spy(*args: Any, **kwargs: Any) -> subprocess.Popen[Any]:
        seen.append(kwargs.get("preexec_fn"))
        return real(*args, **kwargs)

    monkeypatch.delenv("IMAGEIO_FFMPEG_NO_PREVENT_SIGINT", raising=False)
    monkeypatch.setattr(subprocess, "Popen", spy)
    frames = [np.full((16, 16, 3), i * 20, dtype=np.uint8) for i in range(5)]
    out = write_video(tmp_path / "v.mp4", frames)
    assert out.stat().st_size > 0
    assert seen and all(fn is None for fn in seen)
