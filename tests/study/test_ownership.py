"""Who owns a study's processes and folders: one driver per database, no orphans, one failed run per dead worker.

All on real runs: a real driver in a subprocess (SIGKILLed), real run processes (one SIGKILLed as
the OOM killer would), real trainers holding their folders' locks.
"""

from __future__ import annotations

import io
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from demolearn.cli import main
from demolearn.study.executor import InlineExecutor, ProcessExecutor
from demolearn.study.runner import run_study
from demolearn.study.spec import load_spec
from demolearn.study.store import ResultStore
from tests.orphans import descendants, wait_for_descendants, wait_gone
from tests.study.conftest import tiny_toml

OWNED_WITHIN_S = 10.0
"""A SIGKILLed parent's workers must be gone within this (the issue's bound)."""


def _runs(db: Path) -> list[tuple[str, Path]]:
    """(status, run folder) of every run, read through a plain read-only connection."""
    try:
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
        try:
            rows = con.execute("SELECT status, run_dir FROM runs").fetchall()
        finally:
            con.close()
    except sqlite3.Error:  # not created yet
        return []
    return [(status, db.parent / d) for status, d in rows]


def _has_last(run_dir: Path) -> bool:
    return (run_dir / "checkpoints" / "last.pt").is_file()


@pytest.mark.parametrize(("executor", "workers"), [("inline", 2), ("process", 3)])
def test_a_second_driver_refuses_and_a_sigkilled_driver_leaves_no_worker(
    executor: str, workers: int, lift_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`workers`: the driver's descendants while a run evaluates (the run's process, for `process`,
    and its two rollout workers)."""
    spec = tmp_path / "long.toml"
    spec.write_text(
        tiny_toml(
            lift_dataset, seeds=1, extra={"train.num_epochs": "200", "train.steps_per_epoch": "5", "eval.workers": "2"}
        )
    )
    db = tmp_path / "s.sqlite"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "demolearn.cli",
            "study",
            "run",
            str(spec),
            "--db",
            str(db),
            "--quiet",
            "--executor",
            executor,
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env={**os.environ, "DEMOLEARN_NO_PROGRESS": "1"},
    )
    try:
        deadline = time.time() + 300
        while (
            proc.poll() is None
            and time.time() < deadline
            and not any(s == "running" and _has_last(d) for s, d in _runs(db))
        ):
            time.sleep(0.05)
        assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
        kids = wait_for_descendants(proc.pid, workers, timeout_s=120)
        assert len(kids) >= workers, kids
        # a second driver on the same database refuses at once, naming the live one
        t0 = time.time()
        assert main(["study", "run", str(spec), "--db", str(db), "--quiet", "--executor", "inline"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"pid {proc.pid} on {socket.gethostname()}" in err[0], err
        assert time.time() - t0 < 30
        kids = descendants(proc.pid)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    assert wait_gone(kids, OWNED_WITHIN_S) == set(), "workers outlived their SIGKILLed driver"
    assert [s for s, _ in _runs(db)] == ["running"]  # left for the next driver to resume


def test_a_killed_run_process_fails_that_run_alone_and_resumes_on_retry(lift_dataset: Path, tmp_path: Path) -> None:
    """SIGKILL one run's process, as the OOM killer would: that run fails with one line naming the
    signal, the run beside it goes on to the end, and `--retry-failed` resumes the failed one from
    its `last.pt`."""
    spec_path = tmp_path / "tiny.toml"
    spec_path.write_text(
        tiny_toml(lift_dataset, seeds=2, extra={"train.num_epochs": "8", "train.steps_per_epoch": "20"})
    )
    db = tmp_path / "s.sqlite"
    killed: dict[str, Path] = {}

    def kill_one() -> None:
        deadline = time.time() + 300
        while time.time() < deadline:
            running = [d for s, d in _runs(db) if s == "running"]
            ready = [d for d in running if _has_last(d) and (d / ".lock").is_file()]
            if len(running) == 2 and ready:
                os.kill(int((ready[0] / ".lock").read_text()), signal.SIGKILL)  # the trainer's pid
                killed["dir"] = ready[0]
                return
            time.sleep(0.02)

    killer = threading.Thread(target=kill_one, daemon=True)
    killer.start()
    report = run_study(
        load_spec(spec_path), db, max_parallel=2, executor=ProcessExecutor(2), show_progress=False, out=io.StringIO()
    )
    killer.join()
    assert "dir" in killed, "both runs finished before the kill point; make them longer"
    assert (report.trained, report.failed) == (1, 1)
    with ResultStore(db, readonly=True) as store:
        rows = {Path(r.run_dir): r for r in store.runs("tiny")}
    dead = rows[killed["dir"]]
    assert dead.status == "failed" and dead.error is not None and "\n" not in dead.error
    assert "SIGKILL" in dead.error, dead.error
    assert [r.status for d, r in rows.items() if d != killed["dir"]] == ["done"]

    again = run_study(
        load_spec(spec_path), db, retry_failed=True, executor=InlineExecutor(), show_progress=False, out=io.StringIO()
    )
    assert (again.already_done, again.trained, again.resumed, again.failed) == (1, 1, 1, 0)
    with ResultStore(db, readonly=True) as store:
        redone = next(r for r in store.runs("tiny") if Path(r.run_dir) == killed["dir"])
        assert (redone.status, redone.attempts) == ("done", 2)
        assert [e["epoch"] for e in store.epochs(redone.run_id)] == list(range(1, 9))


def test_a_run_whose_folder_another_trainer_holds_is_left_as_it_was(lift_dataset: Path, tmp_path: Path) -> None:
    """A second database beside the first shares its run folders: while a trainer holds a folder's
    lock, the second driver neither deletes the folder nor marks the run failed."""
    import fcntl

    spec_path = tmp_path / "tiny.toml"
    spec_path.write_text(tiny_toml(lift_dataset, seeds=1))
    first, second = tmp_path / "a.sqlite", tmp_path / "b.sqlite"
    spec = load_spec(spec_path)
    from demolearn.study.runner import plan_for_db

    run_dir = Path(plan_for_db(spec, first)[0].config.out_dir)
    (run_dir / "checkpoints").mkdir(parents=True)
    (run_dir / "log.jsonl").write_text('{"epoch": 1}\n')
    with open(run_dir / ".lock", "a+") as lock:  # what a live trainer holds (train.run_folder)
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        lock.write("4242")
        lock.flush()
        out = io.StringIO()
        report = run_study(spec, second, executor=InlineExecutor(), show_progress=False, out=out)
    assert (report.busy, report.trained, report.failed) == (1, 0, 0)
    assert "another trainer (4242) holds its folder: left as it was" in out.getvalue()
    assert (run_dir / "log.jsonl").read_text() == '{"epoch": 1}\n', "a locked folder was touched"
    assert [s for s, _ in _runs(second)] == ["pending"]
    # once the lock is free the run trains (its partial folder, with no last.pt, is cleared first)
    report = run_study(spec, second, executor=InlineExecutor(), show_progress=False, out=io.StringIO())
    assert (report.busy, report.trained) == (0, 1)
