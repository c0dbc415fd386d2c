"""The driver with real training: recording, skipping, failures, --retry-failed, and a SIGKILLed driver."""

from __future__ import annotations

import io
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from demolearn.cli import main
from demolearn.study.plan import expand
from demolearn.study.runner import run_study
from demolearn.study.spec import load_spec
from demolearn.study.store import ResultStore
from tests.study.conftest import tiny_toml


def _rows(db: Path) -> dict[int, tuple[str, int, float | None]]:
    """seed -> (status, attempts, finished_at), read through a plain SQLite connection."""
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        rows = con.execute(
            "SELECT sr.seed, r.status, r.attempts, r.finished_at FROM runs r JOIN study_runs sr ON sr.run_id = r.run_id"
        ).fetchall()
    finally:
        con.close()
    return {seed: (status, attempts, finished) for seed, status, attempts, finished in rows}


def test_failed_run_is_recorded_kept_and_retried(
    tiny_spec: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    db = tmp_path / "study" / "s.sqlite"
    spec = load_spec(tiny_spec)
    runs = expand(spec, cache_dir=db.parent, runs_dir=db.parent / "runs")
    blocker = Path(runs[1].config.out_dir)  # a file where seed 1's run folder must go: a real failure
    blocker.parent.mkdir(parents=True)
    blocker.write_text("in the way")

    report = run_study(spec, db, show_progress=False, out=io.StringIO())
    assert (report.trained, report.failed) == (1, 1)
    with ResultStore(db, readonly=True) as store:
        ok, bad = store.runs("tiny")
        assert ok.status == "done" and ok.best_success_rate is not None and ok.node
        assert len(store.epochs(ok.run_id)) == 2
        kinds = {kind for kind, _ in store.artifacts(ok.run_id)}
        assert kinds == {"run_dir", "checkpoint"}
        assert bad.status == "failed" and bad.error is not None and "\n" not in bad.error
        assert bad.error.split(":")[0] in ("FileExistsError", "NotADirectoryError")

    blocker.unlink()
    report = run_study(spec, db, show_progress=False, out=io.StringIO())  # no --retry-failed: nothing to do
    assert (report.trained, report.already_done, report.skipped_failed) == (0, 1, 1)
    assert _rows(db)[1][:2] == ("failed", 1)

    assert main(["study", "run", str(tiny_spec), "--db", str(db), "--retry-failed", "--quiet"]) == 0
    assert _rows(db)[0][:2] == ("done", 1) and _rows(db)[1][:2] == ("done", 2)
    capsys.readouterr()
    assert main(["study", "status", str(db)]) == 0
    status = capsys.readouterr().out
    assert "study tiny: 2 done, 0 running, 0 pending, 0 failed" in status
    assert main(["study", "table", str(db)]) == 0
    table = capsys.readouterr().out
    assert table.startswith("| Algorithm | Lift (PH) |\n|---|---|\n| BC | ") and "(2)" in table


KILL_SCHEDULE = {"train.num_epochs": "8", "train.steps_per_epoch": "20"}
"""Longer than the tiny schedule, so the driver can be killed inside a run."""


def _losses(db: Path) -> dict[str, list[tuple[int, float, float]]]:
    with ResultStore(db, readonly=True) as store:
        return {
            r.run_id: [(e["epoch"], e["train/loss"], e["valid/loss"]) for e in store.epochs(r.run_id)]
            for r in store.runs("tiny")
        }


def _table(db: Path) -> str:
    from demolearn.study.spec import Criterion
    from demolearn.study.table import build_table, render

    with ResultStore(db, readonly=True) as store:
        labels = [r.labels for r in store.runs("tiny")]
        values = {c: store.criterion_values("tiny", c) for c in Criterion}
    return render(build_table(labels, values), "md")


def _wait_for_kill_point(proc: subprocess.Popen[bytes], db: Path, timeout: float = 900) -> None:
    """Until one run is done and another, running, has written `checkpoints/last.pt`."""
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None:
        if db.exists():
            try:
                con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
                rows = con.execute("SELECT status, run_dir FROM runs").fetchall()
                con.close()
            except sqlite3.OperationalError:  # the driver is creating the schema
                rows = []
            done = [d for s, d in rows if s == "done"]
            running = [
                d
                for s, d in rows  # run folders are stored relative to the database's folder
                if s == "running" and (db.parent / d / "checkpoints" / "last.pt").exists()
            ]
            if done and running:
                return
        time.sleep(0.02)
    raise AssertionError("the study finished (or hung) before the kill point; make its runs longer")


def test_sigkilled_driver_resumes_without_rerunning_done_runs(lift_dataset: Path, tmp_path: Path) -> None:
    spec_path = tmp_path / "tiny.toml"
    spec_path.write_text(tiny_toml(lift_dataset, seeds=3, extra=KILL_SCHEDULE))
    killed_db, clean_db = tmp_path / "killed" / "s.sqlite", tmp_path / "clean" / "s.sqlite"
    env = {**os.environ, "DEMOLEARN_NO_PROGRESS": "1"}
    # inline: one run at a time, so the kill finds one run done, one running and one pending
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "demolearn.cli",
            "study",
            "run",
            str(spec_path),
            "--db",
            str(killed_db),
            "--quiet",
            "--executor",
            "inline",
        ],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        _wait_for_kill_point(proc, killed_db)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    before = _rows(killed_db)  # the database is readable after the kill
    done_seeds = [s for s, (status, _, _) in before.items() if status == "done"]
    assert len(done_seeds) == 1 and sorted(st for st, _, _ in before.values()) == ["done", "pending", "running"]

    report = run_study(load_spec(spec_path), killed_db, show_progress=False, out=io.StringIO())
    assert (report.already_done, report.trained, report.resumed, report.failed) == (1, 2, 1, 0)
    after = _rows(killed_db)
    assert after[done_seeds[0]] == before[done_seeds[0]], "a done run was trained again"
    resumed = next(s for s, (status, _, _) in before.items() if status == "running")
    assert after[resumed][:2] == ("done", 2)

    run_study(load_spec(spec_path), clean_db, show_progress=False, out=io.StringIO())
    assert _losses(killed_db) == _losses(clean_db)  # run ids match, and every epoch's losses too
    assert all(len(epochs) == 8 for epochs in _losses(clean_db).values())
    assert _table(killed_db) == _table(clean_db)


def test_a_failed_run_keeps_its_traceback_in_its_folder(tmp_path: Path) -> None:
    """The database gets one line; the run folder gets the whole traceback (`failure.txt`)."""
    from demolearn.study.outcome import RunTask
    from demolearn.study.worker import FAILURE_FILE, execute_run
    from demolearn.train.config import resolve_config

    run_dir = tmp_path / "runs" / "r1"
    run_dir.mkdir(parents=True)  # the resume of a run whose dataset has gone
    cfg = resolve_config(algo="bc", dataset=str(tmp_path / "gone.hdf5"), out_dir=str(run_dir))
    outcome = execute_run(RunTask("r1", cfg.to_json(), resume=True))
    assert not outcome.ok and outcome.error is not None and "\n" not in outcome.error
    text = (run_dir / FAILURE_FILE).read_text()
    assert "Traceback (most recent call last)" in text and outcome.error.split(":")[0] in text


def test_only_trains_the_selection_and_keeps_the_study_whole(
    lift_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec_path = tmp_path / "tiny.toml"
    spec_path.write_text(tiny_toml(lift_dataset, seeds=3))
    db = tmp_path / "study" / "s.sqlite"
    assert (
        main(["study", "run", str(spec_path), "--db", str(db), "--quiet", "--executor", "inline", "--only", "seed=0,2"])
        == 0
    )
    out = capsys.readouterr().out
    assert "3 runs, 0 done, 0 failed (kept), 2 to train, 1 left for later (--only)" in out
    assert {seed: row[0] for seed, row in _rows(db).items()} == {0: "done", 1: "pending", 2: "done"}
    assert main(["study", "status", str(db)]) == 0
    assert "study tiny: 2 done, 0 running, 1 pending, 0 failed" in capsys.readouterr().out

    # a selection that matches nothing left trains nothing; then the rest, with no --only
    assert (
        main(
            [
                "study",
                "run",
                str(spec_path),
                "--db",
                str(db),
                "--quiet",
                "--executor",
                "inline",
                "--only",
                "algo=bc",
                "--only",
                "seed=0",
            ]
        )
        == 0
    )
    assert "0 to train, 1 left for later" in capsys.readouterr().out
    assert main(["study", "run", str(spec_path), "--db", str(db), "--quiet", "--executor", "inline"]) == 0
    assert "3 runs, 2 done, 0 failed (kept), 1 to train" in capsys.readouterr().out
    assert {row[0] for row in _rows(db).values()} == {"done"}


@pytest.mark.parametrize("bad, says", [("seed", "is not LABEL=V1,V2"), ("colour=red", "--only names 'colour'")])
def test_only_bad_value_is_one_line_exit_2(
    tiny_spec: Path, tmp_path: Path, bad: str, says: str, capsys: pytest.CaptureFixture[str]
) -> None:
    db = tmp_path / "s.sqlite"
    assert main(["study", "run", str(tiny_spec), "--db", str(db), "--only", bad]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0]
    assert not db.exists()


def test_dump_restore_keeps_results_and_resumes(
    lift_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec_path = tmp_path / "tiny.toml"
    spec_path.write_text(tiny_toml(lift_dataset, seeds=2))
    db, sql, again = tmp_path / "a" / "s.sqlite", tmp_path / "s.sql", tmp_path / "b" / "s.sqlite"
    assert (
        main(["study", "run", str(spec_path), "--db", str(db), "--quiet", "--executor", "inline", "--only", "seed=0"])
        == 0
    )
    capsys.readouterr()
    assert main(["study", "table", str(db)]) == 0
    table = capsys.readouterr().out
    assert "| BC | " in table and "(1)" in table
    assert main(["study", "dump", str(db), str(sql)]) == 0
    assert main(["study", "restore", str(sql), str(again)]) == 0
    capsys.readouterr()
    assert main(["study", "table", str(again)]) == 0
    assert capsys.readouterr().out == table
    assert _rows(again) == _rows(db)
    assert main(["study", "restore", str(sql), str(again)]) == 2  # never over an existing database
    assert "already exists" in capsys.readouterr().err
    # the restored database resumes: seed 0 is done, only seed 1 trains (into the new folder's runs/)
    assert main(["study", "run", str(spec_path), "--db", str(again), "--quiet", "--executor", "inline"]) == 0
    assert "2 runs, 1 done, 0 failed (kept), 1 to train" in capsys.readouterr().out
    assert {row[0] for row in _rows(again).values()} == {"done"}
    bogus = tmp_path / "bogus.sql"
    bogus.write_text("this is not SQL;")
    assert main(["study", "restore", str(bogus), str(tmp_path / "c.sqlite")]) == 2
    assert "not a study dump" in capsys.readouterr().err and not (tmp_path / "c.sqlite").exists()


def test_a_run_finished_in_its_folder_is_read_back_not_trained(
    lift_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Two databases in one folder share run folders (run ids are config hashes): the second one
    records what the first trained, without training it again or touching its files; a finished
    folder whose config no longer matches is refused (failed, one line), never deleted."""
    spec_path = tmp_path / "tiny.toml"
    spec_path.write_text(tiny_toml(lift_dataset, seeds=2))
    first, second = tmp_path / "study" / "a.sqlite", tmp_path / "study" / "b.sqlite"
    assert main(["study", "run", str(spec_path), "--db", str(first), "--quiet", "--executor", "inline"]) == 0
    capsys.readouterr()
    folders = sorted((tmp_path / "study" / "runs").iterdir())
    cfg = folders[1] / "config.json"
    cfg.write_text(cfg.read_text().replace('"seed": ', '"seed": 10'))
    stamps = {p: p.stat().st_mtime_ns for f in folders for p in f.rglob("*") if p.is_file()}
    assert main(["study", "run", str(spec_path), "--db", str(second), "--quiet", "--executor", "inline"]) == 1
    out = capsys.readouterr().out
    assert "0 trained (0 resumed), 1 read back from their folders, 1 failed now" in out
    assert "(finished in its folder: read back)" in out
    assert "holds a finished run of another config" in out
    assert sorted(row[0] for row in _rows(second).values()) == ["done", "failed"]
    assert all(p.is_file() and p.stat().st_mtime_ns == t for p, t in stamps.items()), "a finished folder was touched"
    with ResultStore(second, readonly=True) as store:
        read_back = [r for r in store.runs("tiny") if r.node and r.node.endswith("(read back)")]
        assert len(read_back) == 1 and read_back[0].wall_s and read_back[0].wall_s > 0
