"""The compute a study's recorded runs took: run-hours per algorithm, task and observation space, and
where they went (training, rollouts, the rest), as `study compute` prints it (markdown)."""

from __future__ import annotations

import sqlite3
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from demolearn.errors import DemolearnError
from demolearn.study.cost import num, open_study_db, runs_text
from demolearn.study.status import RunStatus


@dataclass
class Spent:
    """Compute recorded runs took, in seconds."""

    runs: int = 0
    failed: int = 0
    run_s: float = 0.0
    """Each run's wall time, or its logged train + rollout time where that is more (a resumed run)."""
    train_s: float = 0.0
    eval_s: float = 0.0
    floored: int = 0
    """Runs whose wall time (of the last attempt only) was below their logged time."""

    def add(self, other: Spent) -> None:
        for name in ("runs", "failed", "run_s", "train_s", "eval_s", "floored"):
            setattr(self, name, getattr(self, name) + getattr(other, name))


def _spent_rows(db: sqlite3.Connection, study: str | None) -> list[tuple[Any, ...]]:
    """(status, wall_s, algo, task, obs_space, train_s, eval_s) of the study's runs (None: every run,
    labelled by its first study)."""
    member = (
        "(SELECT id FROM studies WHERE name = ?)"
        if study
        else "(SELECT MIN(study_id) FROM study_runs x WHERE x.run_id = r.run_id)"
    )
    return db.execute(
        "SELECT r.status, r.wall_s, sr.algo, sr.task, sr.obs_space, SUM(e.train_s), SUM(e.eval_s) FROM runs r "
        f"JOIN study_runs sr ON sr.run_id = r.run_id AND sr.study_id = {member} "
        "LEFT JOIN epochs e ON e.run_id = r.run_id GROUP BY r.run_id ORDER BY MIN(sr.position)",
        (study,) if study else (),
    ).fetchall()


def spent_compute(path: Path, study: str | None = None) -> tuple[dict[tuple[str, str, str], Spent], int]:
    """Compute per (algo, task, obs_space) of the recorded (done or failed) runs, and how many run now."""
    with open_study_db(path) as db:
        if study is not None:
            names = [r[0] for r in db.execute("SELECT name FROM studies ORDER BY id")]
            if study not in names:
                raise DemolearnError(f"no study '{study}' in the database", f"use one of {names}", path=path)
        rows = _spent_rows(db, study)
    groups: dict[tuple[str, str, str], Spent] = {}
    running = 0
    for status, wall_s, algo, task, obs, train_s, eval_s in rows:
        if status == RunStatus.RUNNING:
            running += 1
        if status not in (RunStatus.DONE, RunStatus.FAILED):
            continue
        train, ev, wall = num(train_s) or 0.0, num(eval_s) or 0.0, num(wall_s)
        one = Spent(1, int(status == RunStatus.FAILED), max(wall or 0.0, train + ev), train, ev)
        one.floored = int(wall is None or wall < train + ev)
        groups.setdefault((str(algo), str(task), str(obs)), Spent()).add(one)
    return groups, running


def _hours_row(label: list[str], s: Spent) -> str:
    h = [s.run_s / 3600, s.train_s / 3600, s.eval_s / 3600, max(0.0, s.run_s - s.train_s - s.eval_s) / 3600]
    share = f"{100 * s.train_s / s.run_s:.0f}%" if s.run_s else "-"
    return "| " + " | ".join([*label, str(s.runs), *(f"{x:.2f}" for x in h), share]) + " |"


def render_compute(groups: dict[tuple[str, str, str], Spent], running: int, what: str) -> str:
    """The markdown table of `study compute`, with a total row and what its figures mean."""
    lines = [
        "| algo | task | obs | runs | run-hours | train h | rollout h | other h | train share |",
        "|---|---|---|--:|--:|--:|--:|--:|--:|",
    ]
    total = Spent()
    for key in sorted(groups):
        lines.append(_hours_row(list(key), groups[key]))
        total.add(groups[key])
    lines.append(_hours_row(["**total**", "", ""], total))
    notes = [
        f"{what}: {runs_text(total.runs)} recorded" + (f" ({total.failed} failed)" if total.failed else ""),
        (
            "run-hours: each run's wall time; train / rollout: its logged epochs' training and rollout time; "
            "other: the rest (validation, checkpoints, start-up); train share: train / run-hours"
        ),
    ]
    if total.floored:
        notes.append(
            f"{runs_text(total.floored)} logged more train + rollout time than their wall time, which is their last "
            "attempt's (a resumed run): their logged time counts instead, without their earlier attempts' other time"
        )
    if running:
        notes.append(f"{runs_text(running)} running: not counted until recorded")
    return "\n".join(lines) + "\n\n" + "\n".join(f"- {n}" for n in notes) + "\n"
