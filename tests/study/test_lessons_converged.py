"""Each lesson verdict says whether it rests on converged runs, from the database alone."""

from __future__ import annotations

import sqlite3
from collections.abc import Sequence
from pathlib import Path

import pytest

from demolearn.cli import main
from demolearn.study.analysis import RunCurve
from demolearn.study.convergence import EARLY_STOPS, rising_note, run_converged, run_convergence, stop_reason_of
from demolearn.study.dump import restore_sql
from demolearn.study.lessons import Lesson, lessons
from demolearn.study.outcome import RunOutcome
from demolearn.study.plan import PlannedRun, RunLabels, expand
from demolearn.study.report import collect, render_html
from demolearn.study.schema import SCHEMA_VERSION
from demolearn.study.spec import load_spec
from demolearn.study.status import RunStatus
from demolearn.study.store import ResultStore
from tests.study.conftest import tiny_toml

ROOT = Path(__file__).resolve().parents[2]
FLAT = [0.4, 0.5, 0.5]
"""A curve that has stopped rising: the last evaluation does not beat the one before."""
PEAKED = [0.6, 0.9, 0.8]
RISING = [0.2, 0.5, 0.9]
"""Still rising at its end: the last evaluation is the best and beats the one before."""


def _curve(success: Sequence[float | None]) -> RunCurve:
    labels = RunLabels("bc", "lift", "ph", "", "low_dim", "default", "", 0)
    return RunCurve(
        "r", labels, tuple(range(1, len(success) + 1)), (None,) * len(success), (None,) * len(success), tuple(success)
    )


@pytest.mark.parametrize(
    "stop, success, converged",
    [
        ("num_epochs", FLAT, True),
        ("num_epochs", RISING, False),
        (None, RISING, False),  # no reason recorded: the curve decides
        ("patience", [0.5, 0.3, 0.5], True),  # patience ended it, though the last step is a rise
        ("solved", [0.5, 1.0], True),
        ("num_epochs", [0.5, 1.0], True),  # a fixed schedule at 100%: nothing left to rise to
        (None, [0.5], None),  # one evaluation: cannot tell
        ("patience", [0.5], True),
    ],
)
def test_the_rule_for_one_run(stop: str | None, success: list[float], converged: bool | None) -> None:
    assert run_converged(stop, _curve(success)) is converged


def _record(store: ResultStore, run: PlannedRun, success: list[float], stop: str | None) -> None:
    epochs = [
        {"epoch": e, "train/loss": 1.0, "valid/loss": 1.0 + e, "eval/success_rate": s}
        for e, s in enumerate(success, start=1)
    ]
    best = max(range(len(success)), key=lambda i: (success[i], -i))
    summary = {
        "best_success_rate": success[best],
        "best_epoch": best + 1,
        "last_success_rate": success[-1],
        "last_eval_epoch": len(success),
        "lowest_valid_loss_success_rate": success[0],
        "lowest_valid_loss_epoch": 1,
    }
    if stop is not None:
        summary["stopped"] = {"reason": stop, "epoch": len(success), "step": 3 * len(success)}
    store.mark_running(run.run_id)
    store.record(RunOutcome(run.run_id, ok=True, node="n:1", wall_s=1.0, summary=summary, epochs=epochs))


def _core_db(
    lift: Path, tmp: Path, curves: dict[tuple[str, int], tuple[list[float], str | None]], **extra: str
) -> Path:
    """A `core` study of BC and BC-RNN on Lift PH, two seeds, each run recorded with its curve and stop reason."""
    spec = tmp / "core.toml"
    spec.write_text(tiny_toml(lift, name="core", algos=("bc", "bc_rnn"), seeds=2, extra=extra))
    runs = expand(load_spec(spec), cache_dir=tmp, runs_dir=tmp / "runs")
    db = tmp / "s.sqlite"
    with ResultStore(db) as store:
        store.register_study("core", {}, runs)
        for run in runs:
            success, stop = curves[(run.labels.algo, run.labels.seed)]
            _record(store, run, success, stop)
    return db


def _lesson(db: Path, key: str) -> Lesson:
    with ResultStore(db, readonly=True) as store:
        return {x.key: x for x in lessons(store)}[key]


def test_a_lesson_on_converged_runs_is_marked_converged(
    lift_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    curves = {("bc", 0): (FLAT, "num_epochs"), ("bc", 1): (FLAT, "num_epochs")}
    curves |= {("bc_rnn", 0): (PEAKED, "num_epochs"), ("bc_rnn", 1): (PEAKED, "num_epochs")}
    db = _core_db(lift_dataset, tmp_path, curves)
    l1 = _lesson(db, "L1")
    assert l1.verdict == "reproduced" and l1.basis is not None and l1.basis.all_converged
    assert "reproduced, rests on converged runs only (4/4): +40.0 points" in l1.sentence()
    assert _lesson(db, "L3").basis.total == 4, "L3 compares two checkpoints of the same four runs"
    assert _lesson(db, "L5").basis is None, "not measured: nothing to mark"
    assert main(["study", "lessons", str(db)]) == 0
    out = capsys.readouterr().out
    assert "reproduced, rests on converged runs only (4/4)" in out and "'Rests on converged runs' = " in out
    with ResultStore(db, readonly=True) as store:
        page = render_html(collect(store, "core"), video_budget=0)
    assert "reproduced, rests on converged runs only (4/4)" in page and "Rests on converged runs" in page


def test_a_still_rising_run_marks_the_verdict_not_converged(lift_dataset: Path, tmp_path: Path) -> None:
    curves = {("bc", 0): (FLAT, "num_epochs"), ("bc", 1): (FLAT, "num_epochs")}
    curves |= {("bc_rnn", 0): (PEAKED, "num_epochs"), ("bc_rnn", 1): (RISING, "num_epochs")}
    db = _core_db(lift_dataset, tmp_path, curves)
    l1 = _lesson(db, "L1")
    assert l1.basis is not None and (l1.basis.converged, l1.basis.total) == (3, 4) and not l1.basis.all_converged
    assert "reproduced, rests on 3/4 converged runs: " in l1.sentence()
    assert "still rising at their last evaluation (best = last, above the one before): 1 of 4" in l1.note


def test_a_run_stopped_by_patience_counts_as_converged(lift_dataset: Path, tmp_path: Path) -> None:
    """The stop reason the run recorded wins over its curve's last step (schema 3 keeps it)."""
    curves = {("bc", 0): (FLAT, "num_epochs"), ("bc", 1): (FLAT, "num_epochs")}
    curves |= {("bc_rnn", 0): (PEAKED, "num_epochs"), ("bc_rnn", 1): (RISING, "patience")}
    db = _core_db(lift_dataset, tmp_path, curves)
    with ResultStore(db, readonly=True) as store:
        assert sorted(str(r.stop_reason) for r in store.runs("core")) == ["num_epochs"] * 3 + ["patience"]
        assert rising_note(store, "core") == ""
    l1 = _lesson(db, "L1")
    assert l1.basis is not None and l1.basis.all_converged and "rests on converged runs only (4/4)" in l1.sentence()


def _to_schema_2(db: Path) -> None:
    """The database as a schema-2 one: no `stop_reason` column (what the committed dumps hold)."""
    con = sqlite3.connect(db)
    con.execute("ALTER TABLE runs DROP COLUMN stop_reason")
    con.execute("UPDATE meta SET value='2' WHERE key='schema_version'")
    con.commit()
    con.close()


def test_an_old_database_reads_and_migrates_and_its_early_stops_are_found_again(
    lift_dataset: Path, tmp_path: Path
) -> None:
    """Without a recorded reason, early stopping's rule runs again on the logged evaluations under
    the registered patience: [0.5, 0.3, 0.5] with patience 2 stopped by patience, though it ends on a rise."""
    curves = {("bc", 0): (FLAT, "num_epochs"), ("bc", 1): (FLAT, "num_epochs")}
    curves |= {("bc_rnn", 0): ([0.6, 0.3, 0.6], "patience"), ("bc_rnn", 1): (RISING, "num_epochs")}
    db = _core_db(lift_dataset, tmp_path, curves, **{"train.patience": "2", "train.min_epochs": "1"})
    _to_schema_2(db)
    with ResultStore(db, readonly=True) as store:  # read-only: read as it is, not migrated
        assert {r.stop_reason for r in store.runs("core")} == {None}
        found = {run.labels.algo + str(run.labels.seed): c for run, c in run_convergence(store, "core").values()}
    assert found == {"bc0": True, "bc1": True, "bc_rnn0": True, "bc_rnn1": False}
    assert "rests on 3/4 converged runs" in _lesson(db, "L1").sentence()
    with ResultStore(db) as store:  # a driver opens it: migrated, the old rows read NULL
        assert {r.stop_reason for r in store.runs("core")} == {None}
    con = sqlite3.connect(db)
    assert "stop_reason" in {r[1] for r in con.execute("PRAGMA table_info(runs)")}
    assert con.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()[0] == SCHEMA_VERSION
    con.close()
    assert "rests on 3/4 converged runs" in _lesson(db, "L1").sentence()


def test_the_committed_lessons_dump_is_marked(tmp_path: Path) -> None:
    """`studies/results/lessons.sql` (schema 2, quick profile): every measured verdict says on how many
    converged runs it rests, counted from the curves alone."""
    db = tmp_path / "l.sqlite"
    restore_sql(ROOT / "studies" / "results" / "lessons.sql", db)
    with ResultStore(db, readonly=True) as store:
        items = lessons(store)
        assert {r.stop_reason for s in store.studies() for r in store.runs(s)} == {None}
    measured = [x for x in items if x.verdict != "not measured"]
    assert measured, "the dump holds the lesson studies"
    for lesson in measured:
        assert lesson.basis is not None and 0 <= lesson.basis.converged <= lesson.basis.total
        assert lesson.basis.text() in lesson.sentence()


def test_the_committed_converge_dump_finds_its_early_stops(tmp_path: Path) -> None:
    """`studies/results/converge.sql` (schema 2, converge profile: patience 5): a run that ended before
    its schedule's last epoch was stopped early, and re-running the rule on its log says so."""
    db = tmp_path / "c.sqlite"
    restore_sql(ROOT / "studies" / "results" / "converge.sql", db)
    with ResultStore(db, readonly=True) as store:
        checked = 0
        for study in store.studies():
            for run in store.runs(study):
                rows = store.epochs(run.run_id)
                cfg = store.config_of(run.run_id) or {}
                if run.status is not RunStatus.DONE or not rows:
                    continue
                curve = RunCurve.from_log(run.run_id, run.labels, rows)
                early = curve.epochs[-1] < int(cfg["train"]["num_epochs"])
                assert (stop_reason_of(store, run, curve) in EARLY_STOPS) == early, run.run_id
                checked += 1
    assert checked
