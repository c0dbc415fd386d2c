"""Every subcommand's bad option value: exit status 2 and one line on stderr, never a traceback.

Values argparse can check (choices, integer ranges) are usage errors; values only the command
can judge (an existing output, a filter key the file lacks, malformed `--set` JSON) are
`DemolearnError`s. Both are one line; outputs are checked before any work is done.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch

from demolearn.cli import main
from tests.data.test_bad_input import _tiny


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("values")
    run = root / "run"
    run.mkdir()
    (run / "config.json").write_text("{}")
    (root / "taken.hdf5").write_bytes(b"keep me")
    (root / "taken.html").write_text("keep me")
    (root / "mine" / ".git").mkdir(parents=True)  # a folder that is not a run: `train --force` keeps it
    (root / "mine" / "notes.txt").write_text("keep me")
    return {
        "ds": _tiny(root / "d.hdf5"),
        "ds2": _tiny(root / "e.hdf5"),
        "dir": root,
        "run": run,
        "taken": root / "taken.hdf5",
        "taken_html": root / "taken.html",
        "new": root / "new.hdf5",
        "mine": root / "mine",
        "notes": root / "mine" / "notes.txt",
    }


TRAIN = ["train", "--dataset", "{ds}", "--out", "{dir}/r", "--quiet"]
KEYS = ["--set", "obs.low_dim=object,robot0_eef_pos"]
"""The keys the synthetic file has (not the Lift defaults)."""
CASES: dict[str, tuple[list[str], str]] = {
    # generate
    "generate --num-demos 0": (["generate", "--task", "lift", "--out", "{new}", "--num-demos", "0"], "--num-demos"),
    "generate --workers -1": (["generate", "--task", "lift", "--out", "{new}", "--workers", "-1"], "--workers"),
    "generate --seed -3": (["generate", "--task", "lift", "--out", "{new}", "--seed", "-3"], "--seed"),
    "generate --image-size 2": (["generate", "--task", "lift", "--out", "{new}", "--image-size", "2"], "--image-size"),
    "generate --num-demos x": (["generate", "--task", "lift", "--out", "{new}", "--num-demos", "x"], "'x'"),
    "generate --recipe": (["generate", "--task", "lift", "--out", "{new}", "--recipe", "best"], "unknown recipe"),
    "generate --task": (["generate", "--task", "stack", "--out", "{new}"], "unknown task 'stack'"),
    "generate --out DIR/": (["generate", "--task", "lift", "--out", "{dir}/"], "is a directory"),
    "generate --out existing": (["generate", "--task", "lift", "--out", "{taken}"], "already exists"),
    "generate --out under a file": (["generate", "--task", "lift", "--out", "{taken}/x.hdf5"], "not a directory"),
    # train
    "train --obs": ([*TRAIN, "--obs", "bogus"], "--obs"),
    "train --preset": ([*TRAIN, "--preset", "bogus"], "--preset"),
    "train --profile": ([*TRAIN, "--profile", "bogus"], "--profile"),
    "train --obs-variant": ([*TRAIN, "--obs-variant", "bogus"], "--obs-variant"),
    "train --obs-variant for low-dim": ([*TRAIN, "--obs-variant", "no_wrist"], "image runs only"),
    "train --seed": ([*TRAIN, "--seed", "-1"], "--seed"),
    "train --algo": ([*TRAIN, "--algo", "bogus"], "unknown algorithm 'bogus'"),
    "train --set not key=value": ([*TRAIN, "--set", "train.num_epochs"], "not key=value"),
    "train --set bad list JSON": ([*TRAIN, "--set", 'obs.low_dim=["object"'], "not valid JSON"),
    "train --set list of a number": ([*TRAIN, "--set", "obs.low_dim=[1"], "not valid JSON"),
    "train --set bad int": ([*TRAIN, "--set", "train.num_epochs=many"], "train.num_epochs"),
    "train --set out of range": ([*TRAIN, "--set", "train.num_epochs=0"], "num_epochs"),
    "train --set unknown key": ([*TRAIN, "--set", "train.epochs=3"], "unknown config key 'epochs'"),
    "train --set bad enum": ([*TRAIN, "--set", "train.precision=fp8"], "fp8"),
    "train --set missing filter key": ([*TRAIN, *KEYS, "--set", "train.filter_key=nope"], "mask/nope"),
    "train --set missing valid key": ([*TRAIN, *KEYS, "--set", "train.valid_filter_key=nope"], "mask/nope"),
    "train --out existing run": (["train", "--dataset", "{ds}", "--out", "{run}"], "already holds a run"),
    "train --force on a folder that is not a run": (
        ["train", "--dataset", "{ds}", "--out", "{mine}", "--force"],
        "--force replaces only a run folder",
    ),
    "train --set int inf": ([*TRAIN, "--set", "train.num_epochs=inf"], "not a finite number"),
    "train --set int nan": ([*TRAIN, "--set", "train.num_epochs=nan"], "not a finite number"),
    "train --set int 1e400": ([*TRAIN, "--set", "train.num_epochs=1e400"], "not a finite number"),
    "train --set int past float precision": ([*TRAIN, "--set", "train.num_epochs=1e30"], "too large to read exactly"),
    "train --set int past int64": ([*TRAIN, "--set", "train.batch_size=12345678901234567891"], "out of range"),
    "train --set float nan": ([*TRAIN, "--set", "train.lr=nan"], "not a finite number"),
    "train --set float inf": ([*TRAIN, "--set", "algo_config.lr=inf"], "not a finite number"),
    "train --set seed=-1": ([*TRAIN, "--set", "seed=-1"], "seed=-1"),
    "train --seed past 2**32": ([*TRAIN, "--seed", str(2**40)], "seed="),
    "train --set unknown device": ([*TRAIN, *KEYS, "--set", "train.device=tpu"], "not a torch device"),
    "train --set eval.workers": ([*TRAIN, "--set", "eval.workers=1000"], "eval.workers=1000"),
    "train --set eval.video_size": ([*TRAIN, "--set", "eval.video_size=100000"], "eval.video_size=100000"),
    "train --config missing": (["train", "--config", "{dir}/none.json"], "config file not found"),
    # eval
    "eval --episodes 0": (["eval", "{dir}/ck.pt", "--episodes", "0"], "--episodes"),
    "eval --workers 0": (["eval", "{dir}/ck.pt", "--workers", "0"], "--workers"),
    "eval --video existing": (["eval", "{dir}/ck.pt", "--video", "{taken}"], "already exists"),
    # demo
    "demo --num-demos 0": (["demo", "--num-demos", "0"], "--num-demos"),
    "demo --workers 0": (["demo", "--workers", "0"], "--workers"),
    # dataset info / validate
    "dataset info unknown flag": (["dataset", "info", "{ds}", "--fast"], "unrecognized arguments"),
    "dataset info missing file": (["dataset", "info", "{dir}/none.hdf5"], "not found"),
    "dataset validate missing file": (["dataset", "validate", "{dir}/none.hdf5"], "not found"),
    # split / subset
    "dataset split --ratio": (["dataset", "split", "{ds}", "--ratio", "1.5"], "--ratio 1.5"),
    "dataset split --seed": (["dataset", "split", "{ds}", "--seed", "-2"], "--seed"),
    "dataset split existing keys": (["dataset", "split", "{ds}"], "filter key 'train' exists"),
    "dataset split --filter-key": (["dataset", "split", "{ds}", "--filter-key", "nope"], "mask/nope"),
    "dataset subset --fraction": (["dataset", "subset", "{ds}", "--fraction", "2"], "--fraction 2"),
    "dataset subset existing key": (
        ["dataset", "subset", "{ds}", "--fraction", "0.5", "--name", "valid"],
        "filter key 'valid' exists",
    ),
    "dataset subset two modes": (
        ["dataset", "subset", "{ds}", "--fraction", "0.5", "--tier", "okay"],
        "not allowed with",
    ),
    # merge
    "dataset merge one input": (["dataset", "merge", "{new}", "{ds}"], "at least two"),
    "dataset merge existing out": (["dataset", "merge", "{taken}", "{ds}", "{ds2}"], "already exists"),
    "dataset merge out is input": (["dataset", "merge", "{ds}", "{ds}", "{ds2}"], "also an input"),
    # extract-obs
    "dataset extract-obs --done-mode": (["dataset", "extract-obs", "{ds}", "{new}", "--done-mode", "5"], "--done-mode"),
    "dataset extract-obs --workers": (["dataset", "extract-obs", "{ds}", "{new}", "--workers", "0"], "--workers"),
    "dataset extract-obs --demos": (["dataset", "extract-obs", "{ds}", "{new}", "--demos", "0"], "--demos"),
    "dataset extract-obs --image-size": (
        ["dataset", "extract-obs", "{ds}", "{new}", "--image-size", "3x"],
        "--image-size",
    ),
    "dataset extract-obs --layout": (["dataset", "extract-obs", "{ds}", "{new}", "--layout", "sideways"], "sideways"),
    "dataset extract-obs existing out": (["dataset", "extract-obs", "{ds}", "{taken}"], "already exists"),
    # convert-layout
    "dataset convert-layout --to": (["dataset", "convert-layout", "{ds}", "{new}", "--to", "sideways"], "sideways"),
    "dataset convert-layout existing out": (
        ["dataset", "convert-layout", "{ds}", "{taken}", "--to", "legacy"],
        "already exists",
    ),
    # playback
    "dataset playback --demos": (["dataset", "playback", "{ds}", "--demos", "0"], "--demos"),
    "dataset playback --video-size": (["dataset", "playback", "{ds}", "--video-size", "3"], "--video-size"),
    "dataset playback --video existing": (["dataset", "playback", "{ds}", "--video", "{taken}"], "already exists"),
    # export-lerobot / import-lerobot
    "dataset export-lerobot existing out": (["dataset", "export-lerobot", "{ds}", "{run}"], "already exists"),
    "dataset export-lerobot out is a file": (["dataset", "export-lerobot", "{ds}", "{taken}"], "not a folder"),
    "dataset export-lerobot --fps": (["dataset", "export-lerobot", "{ds}", "{dir}/lr", "--fps", "0"], "--fps"),
    "dataset export-lerobot two image modes": (
        ["dataset", "export-lerobot", "{ds}", "{dir}/lr", "--video", "--images"],
        "not allowed with",
    ),
    "dataset import-lerobot not a dataset": (["dataset", "import-lerobot", "{dir}", "{new}"], "not a LeRobot dataset"),
    # collect
    "collect --device": (["collect", "--task", "lift", "--out", "{new}", "--device", "joystick"], "--device"),
    "collect --num-demos": (["collect", "--task", "lift", "--out", "{new}", "--num-demos", "0"], "--num-demos"),
    "collect --max-fr": (["collect", "--task", "lift", "--out", "{new}", "--max-fr", "-1"], "--max-fr"),
    "collect --out existing": (["collect", "--task", "lift", "--out", "{taken}"], "already exists"),
    # study / report
    "study show --seeds": (["study", "show", "core", "--seeds", "0"], "--seeds"),
    "study show --datasets": (["study", "show", "core", "--datasets", "best"], "--datasets"),
    "study show --profile": (["study", "show", "core", "--profile", "long"], "--profile"),
    "study run --executor": (["study", "run", "core", "--db", "{dir}/s.sqlite", "--executor", "slurm"], "--executor"),
    "study run --max-parallel": (
        ["study", "run", "core", "--db", "{dir}/s.sqlite", "--max-parallel", "0"],
        "--max-parallel",
    ),
    "study table --format": (["study", "table", "{dir}/s.sqlite", "--format", "xlsx"], "--format"),
    "study list extra": (["study", "list", "core"], "unrecognized arguments"),
    "study status missing db": (["study", "status", "{dir}/none.sqlite"], "none.sqlite"),
    "report --out existing": (["report", "{dir}/none.sqlite", "--out", "{taken_html}"], "already exists"),
}


if not torch.cuda.is_available():  # a device the machine does not have: refused before the run folder is made
    CASES["train --set train.device=cuda without a GPU"] = (
        [*TRAIN, *KEYS, "--set", "train.device=cuda"],
        "no usable CUDA GPU",
    )


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_value_is_one_line_exit_2(case: str, files: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    argv, expect = CASES[case]
    argv = [a.format(**files) for a in argv]
    kept = {p: p.read_bytes() for p in files.values() if p.is_file()}
    try:
        code = main(argv)
    except SystemExit as exc:
        code = int(exc.code or 0)
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert code == 2, cap.err
    assert len(lines) == 1, cap.err
    assert lines[0].startswith("demolearn") and ": error: " in lines[0] and "(fix: " in lines[0], lines[0]
    assert expect in lines[0], lines[0]
    assert "Traceback" not in cap.out + cap.err
    assert all(p.read_bytes() == b for p, b in kept.items()), "nothing is modified"
    assert not files["new"].exists() and not (files["dir"] / "r").exists(), "nothing is written"
    assert sorted(p.name for p in files["mine"].iterdir()) == [".git", "notes.txt"], "nothing is removed"


def test_train_bad_obs_through_a_real_process(files: dict[str, Path]) -> None:
    """The issue's example: `demolearn train --obs bogus` once printed a ValueError traceback and exited 1."""
    p = subprocess.run(
        [sys.executable, "-m", "demolearn.cli", "train", "--dataset", str(files["ds"]), "--obs", "bogus"],
        capture_output=True,
        text=True,
        check=False,
        timeout=300,
    )
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "--obs" in p.stderr, p.stderr
    assert "Traceback" not in p.stderr
