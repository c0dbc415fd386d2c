"""What a study costs: rates measured in a real study database, planned runs' expected times, the
compute recorded runs took, and bad `--rates` / `--db` paths as one line with exit 2."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from demolearn.cli import main
from demolearn.study.compute import spent_compute
from demolearn.study.cost import Rates, cost_cell, expected, measure_rates, parallel_wall
from demolearn.study.outcome import RunOutcome
from demolearn.study.plan import PlannedRun, expand
from demolearn.study.spec import load_spec
from demolearn.study.store import ResultStore
from tests.study.conftest import tiny_toml

KEY = ("bc", "low_dim", "cpu")
PLANNED = {
    "train.num_epochs": "10",
    "train.steps_per_epoch": "4",
    "eval.every_epochs": "3",
    "eval.episodes": "2",
}
"""A planned run: 10 epochs x 4 steps x batch 8, rollouts of 2 x 5 steps at epochs 3, 6, 9 and 10."""


def _epoch(epoch: int, train_s: float, eval_s: float | None, time: float) -> dict[str, object]:
    row: dict[str, object] = {"epoch": epoch, "train/loss": 1.0, "train_s": train_s, "time": time}
    if eval_s is not None:
        row |= {"eval/success_rate": 0.5, "eval/wall_s": eval_s}
    return row


@pytest.fixture(scope="module")
def timed_db(lift_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny study (2 epochs x 3 steps x batch 8, 1 rollout of 5 steps per epoch) recorded by the
    real store with known times: seed 0 done in one attempt, seed 1 done after a resume (its wall
    time, of the last attempt, is below its logged time), seed 2 failed after one epoch."""
    folder = tmp_path_factory.mktemp("timed")
    spec_path = folder / "tiny.toml"
    spec_path.write_text(tiny_toml(lift_dataset, seeds=3))
    spec = load_spec(spec_path)
    db = folder / "s.sqlite"
    runs = expand(spec, cache_dir=folder, runs_dir=folder / "runs")
    summary = {"best_success_rate": 0.5, "best_epoch": 1, "last_success_rate": 0.5, "last_eval_epoch": 2}
    times = [
        (True, 1000.0, [_epoch(1, 24.0, 50.0, 1000.0), _epoch(2, 48.0, 100.0, 1200.0)]),
        (True, 100.0, [_epoch(1, 72.0, 150.0, 2000.0), _epoch(2, 24.0, 50.0, 2150.0)]),
        (False, 200.0, [_epoch(1, 30.0, None, 3000.0)]),
    ]
    outcomes = [
        RunOutcome(run.run_id, ok, f"n:{i}", wall, None if ok else "E: x", summary if ok else None, epochs)
        for i, (run, (ok, wall, epochs)) in enumerate(zip(runs, times, strict=True))
    ]
    with ResultStore(db) as store:
        store.register_study(spec.name, spec.to_json(), runs)
        for outcome, attempts in zip(outcomes, (1, 2, 1), strict=True):
            for _ in range(attempts):
                store.mark_running(outcome.run_id)
            store.record(outcome)
    return db


def _planned(lift_dataset: Path, folder: Path, **extra: str) -> PlannedRun:
    spec_path = folder / "planned.toml"
    spec_path.write_text(tiny_toml(lift_dataset, name="planned", seeds=1, extra={**PLANNED, **extra}))
    return expand(load_spec(spec_path), cache_dir=folder, runs_dir=folder / "runs")[0]


def test_rates_are_medians_of_the_done_runs(timed_db: Path) -> None:
    rates = measure_rates([timed_db])
    # train_s / (3 steps x batch 8): 1, 2, 3, 1; eval_s / (1 episode x 5 steps): 10, 20, 30, 10
    assert rates.sample_s == {KEY: pytest.approx(1.5)}
    assert rates.rollout_s == {(*KEY, "lift"): pytest.approx(15.0)}
    # between logged epochs beyond train + eval: 1200 - 1000 - 148 = 52, 2150 - 2000 - 74 = 76
    assert rates.epoch_s == {KEY: pytest.approx(64.0)}
    # start-up of the one-attempt run only: 1000 - 222 logged - 52
    assert rates.startup_s == {KEY: pytest.approx(726.0)}
    assert rates.sources == [f"{timed_db} (2 runs done, nodes n)"]


def test_expected_time_of_a_planned_run(timed_db: Path, lift_dataset: Path, tmp_path: Path) -> None:
    rates = measure_rates([timed_db])
    run = _planned(lift_dataset, tmp_path)
    # 726 start-up + 10 epochs x (4 x 8 x 1.5 + 64) + 4 evaluations x 2 x 5 x 15
    cost = expected(run, rates)
    assert (cost.state, cost.low_s, cost.high_s, cost.typical_s) == ("to train", 2446.0, 2446.0, 2446.0)
    assert cost_cell(cost) == "41 min"
    # resumed after epoch 5: 5 epochs and the evaluations at 6, 9, 10 left, start-up again
    part = expected(run, rates, done_epochs=5)
    assert (part.state, part.high_s) == ("part done", 726.0 + 5 * 112.0 + 3 * 150.0)
    assert parallel_wall([3.0, 1.0, 1.0, 2.0], 2) == 4.0  # handed out in order as slots free


def test_early_stopping_gives_a_range(timed_db: Path, lift_dataset: Path, tmp_path: Path) -> None:
    rates = measure_rates([timed_db])
    run = _planned(lift_dataset, tmp_path, **{"train.patience": "2", "train.min_epochs": "4"})
    cost = expected(run, rates)
    # the earliest stop: the evaluation at epoch 6 (the first at or after min_epochs 4)
    assert (cost.low_s, cost.high_s, cost.typical_s) == (726.0 + 6 * 112.0 + 2 * 150.0, 2446.0, None)
    assert cost_cell(cost) == "28-41 min"
    # where done early-stopping runs of its cell stopped (epoch 9) gives a typical time
    typical = Rates(**{**vars(rates), "stop_epoch": {("bc", "low_dim", "lift", "ph"): 9.0}})
    cost = expected(run, typical)
    assert cost.typical_s == 726.0 + 9 * 112.0 + 3 * 150.0
    assert cost_cell(cost) == "36 min [28-41 min]"
    # resumed after epoch 6: the next evaluation (9) is the earliest stop
    assert expected(run, rates, done_epochs=6).low_s == 726.0 + 3 * 112.0 + 150.0


def test_show_prints_each_runs_time_and_the_total(
    timed_db: Path, lift_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec = tmp_path / "planned.toml"
    spec.write_text(tiny_toml(lift_dataset, name="planned", seeds=2, extra=PLANNED))
    db = str(tmp_path / "new.sqlite")
    args = ["study", "show", str(spec), "--db", db, "--rates", str(timed_db), "--max-parallel", "2"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert out.count(" 41 min  10 x 4 steps") == 2
    assert "expected: 82 min for 2 runs on 2 parallel workers ≈ 41 min wall" in out
    assert f"rates from {timed_db} (2 runs done, nodes n)" in out
    assert main(["study", "show", str(spec), "--db", db, "--algos", "bc_rnn"]) == 0
    out = capsys.readouterr().out
    assert "note: 2 runs have no measured rate (bc_rnn low_dim)" in out
    assert "rates: none (no done runs in --db, and no --rates DB given)" in out


def test_compute_table_sums_the_recorded_runs(timed_db: Path, capsys: pytest.CaptureFixture[str]) -> None:
    groups, running = spent_compute(timed_db)
    spent = groups[("bc", "lift", "low_dim")]
    # run time: 1000 (wall), 296 (logged: above the last attempt's 100 s wall), 200 (failed)
    assert (spent.runs, spent.failed, spent.floored, running) == (3, 1, 1, 0)
    assert (spent.run_s, spent.train_s, spent.eval_s) == (1496.0, 198.0, 350.0)
    assert main(["study", "compute", "--db", str(timed_db)]) == 0
    out = capsys.readouterr().out
    assert "| bc | lift | low_dim | 3 | 0.42 | 0.06 | 0.10 | 0.26 | 13% |" in out
    assert "| **total** |  |  | 3 | 0.42 | 0.06 | 0.10 | 0.26 | 13% |" in out
    assert "1 run logged more train + rollout time than their wall time" in out
    assert "3 runs recorded (1 failed)" in out
    assert main(["study", "compute", "--db", str(timed_db), "tiny"]) == 0
    assert "| bc | lift | low_dim | 3 |" in capsys.readouterr().out


def test_run_prints_the_estimate_once_then_rates_of_its_real_run(
    timed_db: Path, lift_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec = tmp_path / "tiny.toml"
    spec.write_text(tiny_toml(lift_dataset, seeds=1))
    db = tmp_path / "s.sqlite"
    run = ["study", "run", str(spec), "--db", str(db), "--executor", "inline", "--quiet", "--rates", str(timed_db)]
    assert main(run) == 0
    out = capsys.readouterr().out
    # 726 start-up + 2 epochs x (3 x 8 x 1.5 + 64) + 2 evaluations x 1 x 5 x 15 = 1076 s
    assert out.count("expected:") == 1 and " 18 min\n" in out
    assert "expected: 18 min for 1 run on 1 parallel worker ≈ 18 min wall" in out
    assert out.index("expected:") < out.index("study tiny: 1 runs")
    rates = measure_rates([db])
    assert rates.sample_s[KEY] > 0 and rates.rollout_s[(*KEY, "lift")] > 0 and KEY in rates.startup_s
    assert main(["study", "show", str(spec), "--db", str(db)]) == 0
    out = capsys.readouterr().out
    assert "done, " in out and "expected: nothing to train; 1 done already" in out
    assert f"rates from {db} (1 run done" in out
    # the study's own database wins where it has a rate; the --rates ones fill in the rest
    mixed = measure_rates([db, timed_db], own=timed_db)
    assert mixed.sample_s[KEY] == 1.5 and mixed.sources[0].startswith(f"{timed_db} (2 runs done")
    assert len(mixed.sources) == 2, "timed_db is read once"


def _one_line(capsys: pytest.CaptureFixture[str], *says: str) -> None:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and all(s in err[0] for s in says), err


def test_bad_rates_and_db_paths_are_one_line_and_exit_2(
    tiny_spec: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = tmp_path / "notes.txt"
    text.write_text("not a database\n" * 100)
    other = tmp_path / "other.sqlite"
    with sqlite3.connect(other) as db:
        db.execute("CREATE TABLE t (x)")
    show = ["study", "show", str(tiny_spec), "--db", str(tmp_path / "s.sqlite"), "--rates"]
    for bad, says in (
        (tmp_path, "is a folder"),
        (text, "not a study database"),
        (other, "not a study database (no runs / epochs tables)"),
        (tmp_path / "missing.sqlite", "not found"),
    ):
        assert main([*show, str(bad)]) == 2, bad
        _one_line(capsys, str(bad), says)
        assert main(["study", "compute", "--db", str(bad)]) == 2, bad
        _one_line(capsys, str(bad), says)
