"""The lesson verdicts follow their stated rule, and `study lessons` reads a real database."""

from __future__ import annotations

import io
from pathlib import Path

import pytest

from demolearn.cli import main
from demolearn.study.convergence import rising_note
from demolearn.study.lessons import (
    Lesson,
    Row,
    Side,
    critic_reach_note,
    judge,
    lessons,
    pace_note,
    render_markdown,
)
from demolearn.study.runner import run_study
from demolearn.study.spec import Criterion, load_spec
from demolearn.study.store import ResultStore
from demolearn.study.table import Stat
from tests.study.conftest import tiny_toml


def _row(high: float | None, low: float | None, paper: tuple[float, float] | None = None) -> Row:
    def cell(x: float | None) -> Stat | None:
        return None if x is None else Stat(x, 0.0, 3)

    ph, pl = paper or (None, None)
    return Row("Can (PH)", Side("A", cell(high), cell(ph)), Side("B", cell(low), cell(pl)))


@pytest.mark.parametrize(
    "rows, verdict, gap",
    [
        ([_row(0.9, 0.6), _row(0.8, 0.8)], "reproduced", 0.15),  # +30 and 0: mean +15, none below -5
        ([_row(0.9, 0.6), _row(0.5, 0.7)], "within noise", 0.05),  # one cell 20 points the wrong way
        ([_row(0.4, 0.6), _row(0.7, 0.8)], "reversed", -0.15),
        ([_row(0.62, 0.6)], "within noise", 0.02),  # below one rollout in 20
        ([_row(1.0, 0.95), _row(0.97, 1.0)], "saturated", None),  # every policy solves it
        ([_row(1.0, 0.95), _row(0.9, 0.7)], "reproduced", 0.2),  # the saturated cell does not count
        ([_row(None, 0.5), _row(0.9, None)], "not measured", None),
    ],
)
def test_judge_follows_the_rule(rows: list[Row], verdict: str, gap: float | None) -> None:
    lesson = judge(Lesson("Lx", "A above B", rows))
    assert lesson.verdict == verdict
    assert lesson.mean_gap == (None if gap is None else pytest.approx(gap))
    assert verdict in lesson.sentence()


def test_paper_gap_is_over_the_cells_the_paper_reports() -> None:
    lesson = judge(Lesson("Lx", "A above B", [_row(0.9, 0.6, (1.0, 0.8)), _row(0.5, 0.5, None)]))
    assert lesson.paper_gap == pytest.approx(0.2)
    assert "(paper +20.0)" in lesson.sentence()


def test_lessons_of_a_database_without_lesson_studies(
    lift_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec = tmp_path / "tiny.toml"
    spec.write_text(tiny_toml(lift_dataset, seeds=1))
    db = tmp_path / "s.sqlite"
    run_study(load_spec(spec), db, show_progress=False, out=io.StringIO())
    with ResultStore(db, readonly=True) as store:
        items = lessons(store)
    assert [x.key for x in items] == ["L1", "L2a", "L2b", "L3", "L5", "MH-a", "MH-b"]
    assert {x.verdict for x in items} == {"not measured"}
    assert all(x.note == "" for x in items if x.key.startswith("L2")), "no core study: no critic to report"
    assert all(x.paper_gap is not None for x in items), "every lesson has paper cells to compare with"
    assert main(["study", "lessons", str(db)]) == 0
    out = capsys.readouterr().out
    assert out == render_markdown(items) and out.count("- **") == 7


def test_l2_notes_how_far_the_critics_can_reach(lift_dataset: Path, tmp_path: Path) -> None:
    """The L2 lessons say steps x target tau of the finished BCQ runs, beside the paper's schedule."""
    spec = tmp_path / "core.toml"
    spec.write_text(tiny_toml(lift_dataset, name="core", algos=("bcq",), seeds=1))
    db = tmp_path / "s.sqlite"
    run_study(load_spec(spec), db, show_progress=False, out=io.StringIO())
    with ResultStore(db, readonly=True) as store:
        items = {x.key: x for x in lessons(store)}
        note = critic_reach_note(store)
    # the tiny schedule: 2 epochs x 3 steps at the PH preset's tau 5e-4; the paper: 200k steps
    assert "BCQ PH 0.003 (paper's schedule 100)" in note
    assert items["L2a"].note == note and items["L2b"].note == note
    assert note in items["L2a"].sentence()
    assert items["L1"].note == ""


def test_mh_lessons_note_the_pace_of_successful_rollouts(lift_dataset: Path, tmp_path: Path) -> None:
    """MH-a / MH-b say how many steps the best checkpoints' successes took, from the logged epochs."""
    import json
    import sqlite3

    spec = tmp_path / "mhq.toml"
    spec.write_text(tiny_toml(lift_dataset, name="mh-quality", seeds=1))
    db = tmp_path / "s.sqlite"
    run_study(load_spec(spec), db, show_progress=False, out=io.StringIO())
    with ResultStore(db, readonly=True) as store:
        assert pace_note(store) == "", "5-step rollouts never succeed: no pace to report"
        assert rising_note(store, "mh-quality") == "", "flat zero curves are not rising"
        best = {run_id: by[Criterion.BEST][0] for run_id, by in store.criteria("mh-quality").items()}
    assert len(best) == 1 and all(e is not None for e in best.values())
    # what the loop logs when rollouts succeed (a tiny schedule cannot): 150 steps
    con = sqlite3.connect(db)
    for (run_id, epoch), steps in zip(sorted(best.items()), (150.0,)):
        row = json.loads(
            con.execute("SELECT metrics_json FROM epochs WHERE run_id=? AND epoch=?", (run_id, epoch)).fetchone()[0]
        )
        con.execute(
            "UPDATE epochs SET metrics_json=? WHERE run_id=? AND epoch=?",
            (json.dumps({**row, "eval/success_length": steps}), run_id, epoch),
        )
    # and a curve that ends on its best evaluation, above the one before: 0% then 50%
    for epoch, rate in ((1, 0.0), (2, 0.5)):
        row = json.loads(con.execute("SELECT metrics_json FROM epochs WHERE epoch=?", (epoch,)).fetchone()[0])
        con.execute(
            "UPDATE epochs SET metrics_json=? WHERE epoch=?", (json.dumps({**row, "eval/success_rate": rate}), epoch)
        )
    con.commit()
    con.close()
    with ResultStore(db, readonly=True) as store:
        note = pace_note(store)
        rising = rising_note(store, "mh-quality")
        items = {x.key: x for x in lessons(store)}
        assert rising_note(store, "mh-quality", algos=("bc_rnn",)) == "", "no BC-RNN run in this study"
    assert note == (
        "Steps the best checkpoint's successful rollouts take, mean over runs: all 150 (1 run) (rollout horizon 5)."
    )
    assert rising == (
        "Runs still rising at their last evaluation (best = last, above the one before): 1 of 1 (bc lift ph 1 of 1)."
    )
    assert items["MH-b"].note == f"{note} {rising}" and items["MH-a"].note.endswith(note)


def test_l3_reads_the_selection_study_and_core_and_counts_a_shared_run_once(lift_dataset: Path, tmp_path: Path) -> None:
    """L3 takes its cells from the paper's selection study (Square, Transport in `converge.sh`) and
    from core; the note says how many evaluated checkpoints each run chose among."""
    db = tmp_path / "s.sqlite"
    for name in ("selection", "core"):  # the same tiny runs: both studies hold them
        spec = tmp_path / f"{name}.toml"
        spec.write_text(tiny_toml(lift_dataset, name=name, seeds=1))
        run_study(load_spec(spec), db, show_progress=False, out=io.StringIO())
    with ResultStore(db, readonly=True) as store:
        both = set(store.criteria("selection")) & set(store.criteria("core"))
        l3 = next(x for x in lessons(store) if x.key == "L3")
    assert both, "the two studies share their runs"
    assert len(l3.rows) == 1 and l3.rows[0].high.runs == tuple(sorted(both)), l3.rows
    assert l3.verdict != "" and "evaluated checkpoints" in l3.note and "Lift" in l3.note
