"""The results store round trip: what goes in comes back, through a read-only connection too."""

from __future__ import annotations

import re
import sqlite3
from pathlib import Path

import pytest

from demolearn.errors import DemolearnError
from demolearn.study.outcome import Artifact, RunOutcome, read_epochs
from demolearn.study.plan import expand
from demolearn.study.schema import SCHEMA
from demolearn.study.spec import Criterion, load_spec
from demolearn.study.status import RunStatus
from demolearn.study.store import ResultStore


def test_round_trip(tiny_spec: Path, tmp_path: Path) -> None:
    spec = load_spec(tiny_spec)
    runs = expand(spec, cache_dir=tmp_path, runs_dir=tmp_path / "runs")
    db = tmp_path / "s.sqlite"
    epochs = [
        {
            "epoch": 1,
            "time": 10.0,
            "train/loss": 2.5,
            "valid/loss": 3.0,
            "eval/success_rate": 0.5,
            "eval/wall_s": 1.5,
            "train_s": 0.7,
        },
        {"epoch": 2, "time": 11.0, "train/loss": 2.0, "valid/loss": 3.5, "eval/success_rate": 0.25},
    ]
    summary = {
        "best_success_rate": 0.5,
        "best_epoch": 1,
        "last_success_rate": 0.25,
        "last_eval_epoch": 2,
        "lowest_valid_loss_success_rate": 0.5,
        "lowest_valid_loss_epoch": 1,
        "train_s": 1.4,
    }
    with ResultStore(db) as store:
        store.register_study(spec.name, spec.to_json(), runs)
        assert [r.status for r in store.runs("tiny")] == ["pending", "pending"]
        store.mark_running(runs[0].run_id)
        store.record(
            RunOutcome(
                runs[0].run_id,
                ok=True,
                node="n1:1",
                wall_s=3.0,
                summary=summary,
                epochs=epochs,
                artifacts=[Artifact("run_dir", "/r"), Artifact("checkpoint", "/r/last.pt", 10)],
            )
        )
        store.mark_running(runs[1].run_id)
        store.record(RunOutcome(runs[1].run_id, ok=False, node="n2:2", wall_s=1.0, error="ValueError: boom"))
    with ResultStore(db, readonly=True) as store:
        assert store.studies() == ["tiny"] and store.resolve_study(None) == "tiny"
        done, failed = store.runs("tiny")
        assert (done.status, done.node, done.attempts, done.wall_s, done.train_s, done.best_success_rate) == (
            "done",
            "n1:1",
            1,
            3.0,
            1.4,
            0.5,
        )
        assert done.labels == runs[0].labels
        assert (failed.status, failed.error, failed.best_success_rate) == ("failed", "ValueError: boom", None)
        assert store.epochs(runs[0].run_id) == epochs
        assert store.criterion_values("tiny", Criterion.LAST) == [(runs[0].labels, 0.25)]
        assert store.artifacts(runs[0].run_id) == [("run_dir", "/r"), ("checkpoint", "/r/last.pt")]
        assert store.study_spec("tiny")["algos"] == ["bc"]
        with pytest.raises(sqlite3.OperationalError):  # readers cannot write: only the driver does
            store._db.execute("DELETE FROM runs")
        with pytest.raises(DemolearnError, match="no study 'other'"):
            store.resolve_study("other")
    con = sqlite3.connect(db)
    assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    sql = dict(con.execute("SELECT name, sql FROM sqlite_master WHERE type='table'").fetchall())
    assert set(sql) >= {"studies", "runs", "study_runs", "epochs", "criteria", "artifacts"}
    con.close()
    # registering again (a rerun of the study) keeps the runs' states
    with ResultStore(db) as store:
        store.register_study(spec.name, spec.to_json(), runs)
        assert [r.status for r in store.runs("tiny")] == ["done", "failed"]


def test_log_reader_keeps_the_last_line_of_an_epoch_and_skips_a_torn_one(tmp_path: Path) -> None:
    (tmp_path / "log.jsonl").write_text(
        '{"epoch": 1, "train/loss": 3.0, "train/steps_per_s": 10}\n'
        '{"epoch": 2, "train/loss": 2.0}\n'
        '{"epoch": 2, "train/loss": 1.5}\n'
        '{"epoch": 3, "train/lo'
    )
    rows = read_epochs(tmp_path, steps_per_epoch=5)
    assert [(r["epoch"], r["train/loss"]) for r in rows] == [(1, 3.0), (2, 1.5)]
    assert rows[0]["train_s"] == 0.5


def test_missing_database_is_a_one_line_error(tmp_path: Path) -> None:
    with pytest.raises(DemolearnError, match="study database not found"):
        ResultStore(tmp_path / "none.sqlite", readonly=True)


def test_run_status_values_are_the_strings_the_schema_stores(tiny_spec: Path, tmp_path: Path) -> None:
    check = re.search(r"CHECK \(status IN \(([^)]*)\)\)", SCHEMA)
    assert check is not None and {v.strip(" '") for v in check.group(1).split(",")} == {s.value for s in RunStatus}
    runs = expand(load_spec(tiny_spec), cache_dir=tmp_path, runs_dir=tmp_path / "runs")
    with ResultStore(tmp_path / "s.sqlite") as store:
        store.register_study("tiny", {}, runs)
        before = store.mark_running(runs[0].run_id)
        assert before[0] is RunStatus.PENDING and store.status_of(runs[0].run_id) is RunStatus.RUNNING
        store.put_back(runs[0].run_id, before)
        assert [r.status for r in store.runs("tiny")] == [RunStatus.PENDING] * len(runs)
        assert store.status_of("no such run") is None
