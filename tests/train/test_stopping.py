"""Early stopping (`train.patience`, `train.min_epochs`, the `converge` profile): runs that stop
when they are done, and stop at the same epoch after a kill and `--resume`."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from demolearn.train.config import Profile, resolve_config
from demolearn.train.selection import stop_reason
from demolearn.train.state import History


def _history(success: dict[int, float]) -> History:
    return History(success=dict(success), train_loss={e: 1.0 for e in range(1, max(success) + 1)})


@pytest.mark.parametrize(
    ("success", "epoch", "patience", "min_epochs", "expected"),
    [
        ({10: 0.2, 20: 0.5, 30: 0.4, 40: 0.5}, 40, 2, 0, "patience"),  # a tie is not an improvement
        ({10: 0.2, 20: 0.5, 30: 0.4}, 30, 2, 0, None),  # one evaluation since the best
        ({10: 0.2, 20: 0.5, 30: 0.6}, 30, 1, 0, None),  # improved at the last one
        ({10: 0.2, 20: 1.0}, 20, 5, 0, "solved"),
        ({10: 0.2, 20: 1.0}, 20, 5, 30, None),  # never before min_epochs
        ({10: 0.2, 20: 1.0, 30: 1.0}, 30, 5, 30, "solved"),
        ({10: 0.5, 20: 0.4, 30: 0.3}, 35, 1, 0, None),  # decided at evaluated epochs only
        ({10: 0.5, 20: 0.4, 30: 0.3}, 30, 0, 0, None),  # patience 0: never
    ],
)
def test_stop_rule(success: dict[int, float], epoch: int, patience: int, min_epochs: int, expected: str | None) -> None:
    assert stop_reason(patience, min_epochs, _history(success), epoch) == expected


def test_converge_profile_is_the_papers_schedule_with_a_stop() -> None:
    paper = resolve_config(algo="bc_rnn", dataset="x.hdf5", profile=Profile.PAPER)
    conv = resolve_config(algo="bc_rnn", dataset="x.hdf5", profile=Profile.CONVERGE)
    quick = resolve_config(algo="bc_rnn", dataset="x.hdf5", profile=Profile.QUICK)
    assert conv.algo_config == paper.algo_config  # the paper's hyperparameters
    assert conv.train.num_epochs * conv.train.steps_per_epoch == paper.train.num_epochs * paper.train.steps_per_epoch
    assert conv.train.patience == 5 and conv.train.min_epochs == 10 * conv.eval.every_epochs
    assert quick.train.patience == paper.train.patience == 0


def _cli(args: list[str], kill: str | None = None) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("DEMOLEARN_FAULT")}
    env["DEMOLEARN_NO_PROGRESS"] = "1"
    if kill:
        env["DEMOLEARN_FAULT_KILL_AT"] = kill
    return subprocess.run(
        [sys.executable, "-m", "demolearn.cli", "train", "--quiet", *args],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )


SETS = [
    "train.num_epochs=12",
    "train.steps_per_epoch=3",
    "train.batch_size=8",
    "eval.every_epochs=1",
    "eval.episodes=1",
    "eval.horizon=5",
    "eval.video_episodes=0",
    "train.patience=2",
    "train.min_epochs=4",
    "train.num_threads=1",
]


def _new(dataset: Path, out: Path, kill: str | None = None) -> subprocess.CompletedProcess[str]:
    return _cli(
        [
            "--algo",
            "bc",
            "--dataset",
            str(dataset),
            "--out",
            str(out),
            "--seed",
            "1",
            *[x for s in SETS for x in ("--set", s)],
        ],
        kill,
    )


def test_a_run_stops_when_done_and_where_it_would_after_a_kill(lift_dataset: Path, tmp_path: Path) -> None:
    """5 rollout steps never lift the cube: success stays 0, the best is epoch 1, and from epoch 4
    (min_epochs) on, two evaluations without improvement stop the run at epoch 4 of 12."""
    whole = _new(lift_dataset, tmp_path / "whole")
    assert whole.returncode == 0, whole.stderr
    summary = json.loads((tmp_path / "whole" / "summary.json").read_text())
    assert summary["stopped"] == {"reason": "patience", "epoch": 4, "step": 12}
    assert summary["last_epoch"] == 4 and sorted(map(int, summary["success_by_epoch"])) == [1, 2, 3, 4]
    # killed inside epoch 3, and after the stopping epoch's last.pt (before the summary)
    for kill in ("3:step2", "4:saved"):
        run = tmp_path / f"killed-{kill.replace(':', '-')}"
        killed = _new(lift_dataset, run, kill=kill)
        assert killed.returncode != 0 and not (run / "summary.json").exists(), kill
        resumed = _cli(["--resume", str(run)])
        assert resumed.returncode == 0, resumed.stderr
        again = json.loads((run / "summary.json").read_text())
        assert again["stopped"] == summary["stopped"], kill
        assert again["success_by_epoch"] == summary["success_by_epoch"], kill
        assert [json.loads(x)["epoch"] for x in (run / "log.jsonl").read_text().splitlines()] == [1, 2, 3, 4]
