"""`read_run`: a run folder read as data (its config, log, summary, checkpoints and videos), tolerant of
what a kill leaves (a torn last log line, missing files), and the same view of a folder `train` wrote."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from demolearn.train.checkpoint import load_checkpoint
from demolearn.train.run_folder import RUN_MARKERS, RunFiles, RunFolder, read_run
from demolearn.train.state import strict_json
from tests.faults.injection import build_tiny_lift


def _touch(path: Path, text: str = "x") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def test_an_empty_or_missing_folder_reads_as_nothing(tmp_path: Path) -> None:
    for path in (tmp_path / "missing", tmp_path):
        run = read_run(path)
        assert run.config() is None and run.summary() is None and not run.finished
        assert run.epochs() == [] and run.checkpoints() == {} and run.videos() == {}
        assert run.checkpoint("best") is None and run.checkpoint(3) is None and run.best_or_last() is None
    assert not (tmp_path / "missing").exists()  # reading makes nothing


def test_the_layout_has_one_spelling(tmp_path: Path) -> None:
    run = read_run(str(tmp_path))
    assert run.path == tmp_path
    assert run.config_path == tmp_path / "config.json" and run.log_path == tmp_path / "log.jsonl"
    assert run.summary_path == tmp_path / "summary.json" and run.tb_dir == tmp_path / "tb"
    assert run.checkpoints_dir == tmp_path / "checkpoints" and run.videos_dir == tmp_path / "videos"
    assert run.lock_path == tmp_path / ".lock"
    assert run.checkpoint_path("best") == tmp_path / "checkpoints" / "best.pt"
    assert run.checkpoint_path("last") == tmp_path / "checkpoints" / "last.pt"
    assert run.checkpoint_path(7) == tmp_path / "checkpoints" / "epoch_7.pt"
    assert run.video_path(7) == tmp_path / "videos" / "epoch_7.mp4"
    assert RUN_MARKERS == (RunFiles.CONFIG, "checkpoints/last.pt")
    with pytest.raises(ValueError, match="'worst'"):
        run.checkpoint_path("worst")


def test_a_torn_last_line_and_rows_that_are_not_objects_are_skipped(tmp_path: Path) -> None:
    rows = [{"epoch": 1, "train/loss": 0.5}, {"epoch": 2, "train/loss": 0.4}, {"epoch": 2, "train/loss": 0.3}]
    text = "".join(json.dumps(r) + "\n" for r in rows)
    _touch(tmp_path / RunFiles.LOG, text[:12] + "\n[1, 2]\n" + text[12:] + '{"epoch": 3, "tra')
    run = read_run(tmp_path)
    assert run.epochs() == rows[1:]  # the first line was torn by the test; the epoch logged twice stays twice
    assert [line for line, _ in run.log_lines()] == [json.dumps(r) for r in rows[1:]]


def test_config_and_summary_are_read_and_must_be_json(tmp_path: Path) -> None:
    _touch(tmp_path / RunFiles.CONFIG, json.dumps({"algo": "bc"}))
    _touch(tmp_path / RunFiles.SUMMARY, "[1]")
    run = read_run(tmp_path)
    assert run.config() == {"algo": "bc"}
    assert run.summary() is None and run.finished  # written, but not an object
    _touch(run.summary_path, '{"best_epoch": ')
    with pytest.raises(ValueError):
        run.summary()


def test_checkpoints_listing_and_best_or_last(tmp_path: Path) -> None:
    run = read_run(tmp_path)
    for name in ("epoch_10.pt", "epoch_2.pt", "last.pt", ".last.pt.tmp-1", "epoch_02.pt", "notes.pt", "epoch_3.mp4"):
        _touch(run.checkpoints_dir / name)
    (run.checkpoints_dir / "epoch_4.pt").mkdir()
    _touch(run.videos_dir / "epoch_10.mp4")
    _touch(run.videos_dir / "epoch_2.mp4")
    _touch(run.videos_dir / "epoch_2.pt")
    assert run.checkpoints() == {
        "last": run.checkpoint_path("last"),
        2: run.checkpoint_path(2),
        10: run.checkpoint_path(10),
    }
    assert list(run.checkpoints()) == ["last", 2, 10]
    assert run.videos() == {2: run.video_path(2), 10: run.video_path(10)} and list(run.videos()) == [2, 10]
    assert run.checkpoint(2) == run.checkpoint_path(2) and run.checkpoint(4) is None
    assert run.best_or_last() == run.checkpoint_path("last")
    _touch(run.checkpoint_path("best"))
    assert run.best_or_last() == run.checkpoint_path("best")
    assert list(run.checkpoints()) == ["best", "last", 2, 10]


def test_the_writer_and_the_reader_agree(tmp_path: Path) -> None:
    folder = RunFolder(tmp_path / "run", resume=False)
    try:
        assert folder.record == read_run(tmp_path / "run")
        assert (folder.last, folder.best, folder.epoch_checkpoint(3), folder.video(3)) == (
            folder.record.checkpoint_path("last"),
            folder.record.checkpoint_path("best"),
            folder.record.checkpoint_path(3),
            folder.record.video_path(3),
        )
        assert folder.checkpoints == folder.record.checkpoints_dir and folder.checkpoints.is_dir()
        assert folder.record.lock_path.read_text().strip().isdigit()  # the trainer's pid
    finally:
        folder.release()


def test_a_run_written_by_train_reads_back(tmp_path: Path) -> None:
    from demolearn.train.config import resolve_config
    from demolearn.train.loop import train
    from demolearn.train.observations import default_obs

    dataset = build_tiny_lift(tmp_path / "lift_2.hdf5")
    over = [
        ("train.num_epochs", "2"),
        ("train.steps_per_epoch", "2"),
        ("train.batch_size", "8"),
        ("train.save_every_epochs", "1"),
        ("train.num_threads", "1"),
        ("train.valid_batches", "1"),
        ("eval.every_epochs", "0"),
        ("algo_config.actor_layers", "[32]"),
    ]
    cfg = resolve_config(
        algo="bc",
        dataset=str(dataset),
        out_dir=str(tmp_path / "run"),
        obs=default_obs("lift", "low_dim"),
        overrides=over,
    )
    result = train(cfg, show_progress=False)
    run = read_run(result.run_dir)
    assert run.config() == json.loads(json.dumps(cfg.to_json()))
    assert run.summary() == json.loads(strict_json(result.summary)) and run.finished
    assert [row["epoch"] for row in run.epochs()] == [1, 2]
    assert list(run.checkpoints()) == ["best", "last", 1, 2]  # rollouts off: best.pt is the last
    assert run.best_or_last() == result.best_checkpoint == run.checkpoint("best")
    assert load_checkpoint(run.path).path == run.checkpoint("best")
    assert run.videos() == {}
