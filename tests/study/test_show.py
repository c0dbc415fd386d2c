"""`study show`: what a study will run, said before anything runs."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from demolearn.cli import main


def test_show_says_image_runs_on_a_cpu_and_converge_lengths(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    db = str(tmp_path / "s.sqlite")
    assert (
        main(
            [
                "study",
                "show",
                "core",
                "--tasks",
                "lift",
                "--datasets",
                "ph",
                "--algos",
                "bc",
                "--seeds",
                "1",
                "--db",
                db,
            ]
        )
        == 0
    )
    out, err = capsys.readouterr()
    assert "bc lift ph image seed 0" in out
    if not torch.cuda.is_available():
        assert "note: 1 of these runs train on images, on this machine's CPU (no GPU here)" in err
    assert (
        main(
            [
                "study",
                "show",
                "selection",
                "--tasks",
                "square",
                "--datasets",
                "ph",
                "--algos",
                "bc",
                "--obs",
                "low_dim",
                "--profile",
                "converge",
                "--seeds",
                "1",
                "--db",
                db,
            ]
        )
        == 0
    )
    out, err = capsys.readouterr()
    assert "100-2000 x 100 steps (stops when done)" in out and "note:" not in err
