"""The results store: study -> run -> epoch metrics, in SQLite, written only by the driver.

`ResultStore` is the whole interface the rest of `study` sees (register a study, mark a run
running / done / failed, read rows back); its SQL is plain enough to move to another database.
SQLite runs in WAL mode with `synchronous=FULL` and every write is one transaction, so a driver
SIGKILLed at any point leaves the last committed state readable, and `status` / `table` read
while a study runs. Schema:

- `studies(id, name, spec_json, created_at, updated_at)`
- `runs(run_id, config_json, dataset_fingerprint, run_dir, status, node, attempts, started_at,
  finished_at, wall_s, train_s, error, demolearn_version, git_commit, stop_reason)`; status (`RunStatus`)
  is pending | running | done | failed, where running means handed to an executor (it may still be
  queued there); `demolearn_version` and `git_commit` name the code that trained the run (schema 2;
  NULL when unknown); `stop_reason` is why training ended, `summary.json`'s `stopped.reason`
  ("num_epochs", or early stopping's "solved" / "patience"; schema 3; NULL for older rows)
- `study_runs(study_id, run_id, position, algo, task, dataset, subset, obs_space, variant, grid,
  seed)`: a study's membership and each run's labels (one run can belong to several studies)
- `epochs(run_id, epoch, train_loss, valid_loss, success_rate, train_s, eval_s, logged_at,
  metrics_json)` from `log.jsonl`
- `criteria(run_id, criterion, epoch, success_rate)` from `summary.json`
- `artifacts(run_id, kind, path, bytes)`: run folder, checkpoints, videos

Paths (`runs.run_dir`, `artifacts.path`, and `out_dir` / `dataset` in `config_json`) are written
relative to the database's folder when they lie inside it, so a database (or its dump) moved
with its `runs/` and `datasets/` keeps working and names no home folder; a config's paths
outside it but under a common folder are stored relative with `..` too; reads give absolute
paths, from relative and absolute (older) rows alike.

Any SQLite error opening or reading the file (not a database, a folder, locked for longer than
the busy timeout) is a one-line `DemolearnError` naming the file.
"""

from __future__ import annotations

import json
import math
import os
import sqlite3
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self

from demolearn.errors import DemolearnError
from demolearn.study.outcome import Artifact, RunOutcome
from demolearn.study.plan import PlannedRun, RunLabels
from demolearn.study.schema import MIGRATIONS, SCHEMA, SCHEMA_VERSION, check_db_path, db_errors, readonly_uri
from demolearn.study.spec import LABEL_KEYS, Criterion
from demolearn.study.status import RunStatus

SUMMARY_KEYS = {
    Criterion.BEST: ("best_epoch", "best_success_rate"),
    Criterion.LOWEST_VALID_LOSS: ("lowest_valid_loss_epoch", "lowest_valid_loss_success_rate"),
    Criterion.LAST: ("last_eval_epoch", "last_success_rate"),
}
"""Where each criterion's epoch and success rate sit in `summary.json` (`train.selection`)."""


@dataclass(frozen=True)
class RunRow:
    """A run as the store holds it, with its labels in one study."""

    run_id: str
    labels: RunLabels
    status: RunStatus
    node: str | None
    attempts: int
    wall_s: float | None
    train_s: float | None
    error: str | None
    run_dir: str
    best_success_rate: float | None
    version: str | None = None
    """demolearn's version that trained the run (None: unknown, e.g. a database older than schema 2)."""
    commit: str | None = None
    """The git commit that trained it."""
    stop_reason: str | None = None
    """Why training ended: "num_epochs", "solved" or "patience" (None: not recorded, e.g. before schema 3)."""


def _real(value: Any) -> float | None:
    """A REAL column's value as a finite float, or None (SQLite keeps any type in any column)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value) if math.isfinite(value) else None


def _int(value: Any) -> int | None:
    return value if isinstance(value, int) and not isinstance(value, bool) else None


def _text(value: Any) -> str | None:
    return None if value is None else str(value)


def _labels(row: sqlite3.Row) -> RunLabels:
    """A row's labels: text, and the seed an int (a crafted database may hold anything)."""
    values: dict[str, Any] = {
        k: row[k] if k == "seed" and _int(row[k]) is not None else str(row[k]) for k in LABEL_KEYS
    }
    return RunLabels(**values)


def _status(value: Any, path: Path) -> RunStatus:
    """A `runs.status` value (the schema's CHECK allows no other; a crafted database may hold one)."""
    try:
        return RunStatus(str(value))
    except ValueError:
        raise DemolearnError(
            f"a run has status {str(value)!r}", "open a database `study run` wrote", path=path
        ) from None


class ResultStore:
    """Narrow interface over the results database (SQLite here; any SQL database would do)."""

    def __init__(self, path: Path, *, readonly: bool = False) -> None:
        self.path = Path(path)
        self.root = self.path.resolve().parent
        """The database's folder: stored paths are relative to it."""
        check_db_path(self.path, must_exist=readonly)
        with db_errors(self.path):
            if readonly:
                self._db = sqlite3.connect(readonly_uri(self.path), uri=True, isolation_level=None)
            else:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self._db = sqlite3.connect(self.path, isolation_level=None)
            try:
                self._open(readonly)
            except BaseException:
                self._db.close()
                raise
        self._db.row_factory = sqlite3.Row
        self._columns = {r[1] for r in self._db.execute("PRAGMA table_info(runs)")}

    def _open(self, readonly: bool) -> None:
        self._db.execute("PRAGMA busy_timeout=10000")
        self._db.execute("SELECT count(*) FROM sqlite_master").fetchone()  # not a database: fails here
        if readonly:
            return
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.execute("PRAGMA foreign_keys=ON")
        with self._tx() as db:
            for stmt in SCHEMA.split(";"):
                if stmt.strip():
                    db.execute(stmt)
        self._check_version()

    def _check_version(self) -> None:
        """Stamp a new database with the schema version, migrate an older one, refuse a newer one."""
        with self._tx() as db:
            row = db.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
            version = SCHEMA_VERSION if row is None else str(row[0])
            while version in MIGRATIONS:
                for stmt in MIGRATIONS[version]:
                    db.execute(stmt)
                version = str(int(version) + 1)
            if version != SCHEMA_VERSION:
                raise DemolearnError(
                    f"database schema version {version}, this demolearn writes {SCHEMA_VERSION}",
                    "use a newer demolearn, or a new --db file",
                    path=self.path,
                )
            db.execute(
                "INSERT INTO meta VALUES ('schema_version', ?) ON CONFLICT(key) DO UPDATE SET value=excluded.value",
                (SCHEMA_VERSION,),
            )

    def rel(self, path: str | os.PathLike[str]) -> str:
        """`path` as stored: relative to the database's folder when inside it, else as given."""
        p = Path(path)
        if p.is_absolute():
            try:
                return p.relative_to(self.root).as_posix()
            except ValueError:
                return str(p)
        return str(p)

    def abs(self, stored: str) -> str:
        """A stored path as an absolute one (a relative one is relative to the database's folder,
        `..` steps folded: `rel_config_path` writes them)."""
        p = Path(stored)
        return str(p) if p.is_absolute() else os.path.normpath(self.root / p)

    def rel_config_path(self, path: str) -> str:
        """A config's `out_dir` / `dataset` as stored: `rel`, and a path outside the database's
        folder that shares a folder with it (a repository's `data/` beside the studies' home)
        relative to it too, with `..` (`../code/data/x.hdf5`), so a dump names no home folder.
        Only configs get the `..` form: they are read back for analysis (runs train from the
        planned config, and run ids leave these paths out), never to find folders to keep."""
        p = Path(path)
        stored = self.rel(p)
        if Path(stored).is_absolute() and os.path.commonpath([p, self.root]) != p.anchor:
            return Path(os.path.relpath(p, self.root)).as_posix()
        return stored

    def _config_paths(self, config: dict[str, Any], to: Any) -> dict[str, Any]:
        return {**config, **{k: to(config[k]) for k in ("out_dir", "dataset") if isinstance(config.get(k), str)}}

    def close(self) -> None:
        self._db.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextmanager
    def _tx(self) -> Iterator[sqlite3.Connection]:
        """One write transaction (BEGIN IMMEDIATE: take the write lock up front, never upgrade)."""
        self._db.execute("BEGIN IMMEDIATE")
        try:
            yield self._db
        except BaseException:
            self._db.execute("ROLLBACK")
            raise
        self._db.execute("COMMIT")

    # ------------------------------------------------------------------ writes (the driver only)
    def register_study(self, name: str, spec_json: dict[str, Any], runs: list[PlannedRun]) -> None:
        """Add `runs` to the study; runs new to the database start pending, others keep their state.

        A member run leaves the study only when one of `runs` takes its place (the same labels:
        the cell's config changed). So a call scaled down (`--seeds 1`, `--tasks lift`) keeps the
        other seeds' and tasks' runs in the study's tables; they come after `runs` in its order.
        """
        now = time.time()
        new = {tuple(r.labels.as_dict()[k] for k in LABEL_KEYS): r.run_id for r in runs}
        with self._tx() as db:
            db.execute(
                "INSERT INTO studies (name, spec_json, created_at, updated_at) VALUES (?, ?, ?, ?) "
                "ON CONFLICT(name) DO UPDATE SET spec_json=excluded.spec_json, updated_at=excluded.updated_at",
                (name, json.dumps(spec_json), now, now),
            )
            study_id = db.execute("SELECT id FROM studies WHERE name=?", (name,)).fetchone()[0]
            kept = [
                row
                for row in db.execute(
                    f"SELECT run_id, {', '.join(LABEL_KEYS)} FROM study_runs WHERE study_id=? ORDER BY position",
                    (study_id,),
                ).fetchall()
                if tuple(row[1:]) not in new and row[0] not in new.values()
            ]
            db.execute("DELETE FROM study_runs WHERE study_id=?", (study_id,))
            for pos, run in enumerate(runs):
                db.execute(
                    "INSERT INTO runs (run_id, config_json, dataset_fingerprint, run_dir, status) "
                    "VALUES (?, ?, ?, ?, 'pending') ON CONFLICT(run_id) DO NOTHING",
                    (
                        run.run_id,
                        json.dumps(self._config_paths(run.config.to_json(), self.rel_config_path)),
                        run.dataset.fingerprint,
                        self.rel(run.config.out_dir),
                    ),
                )
                labels = run.labels.as_dict()
                self._member(db, study_id, run.run_id, pos, tuple(labels[k] for k in LABEL_KEYS))
            for pos, (run_id, *labels) in enumerate(kept, start=len(runs)):
                self._member(db, study_id, run_id, pos, tuple(labels))

    @staticmethod
    def _member(db: sqlite3.Connection, study_id: int, run_id: str, pos: int, labels: tuple[Any, ...]) -> None:
        db.execute(
            f"INSERT INTO study_runs (study_id, run_id, position, {', '.join(LABEL_KEYS)}) "
            f"VALUES (?, ?, ?, {', '.join('?' for _ in LABEL_KEYS)})",
            (study_id, run_id, pos, *labels),
        )

    def mark_running(self, run_id: str) -> tuple[RunStatus, int, str | None]:
        """Mark the run handed out; returns its (status, attempts, error) before, for `put_back`."""
        with self._tx() as db:
            status, attempts, error = db.execute(
                "SELECT status, attempts, error FROM runs WHERE run_id=?", (run_id,)
            ).fetchone()
            db.execute(
                "UPDATE runs SET status=?, attempts=attempts+1, error=NULL, "
                "started_at=COALESCE(started_at, ?) WHERE run_id=?",
                (RunStatus.RUNNING, time.time(), run_id),
            )
        return _status(status, self.path), int(attempts), error

    def put_back(self, run_id: str, before: tuple[str, int, str | None]) -> None:
        """Undo `mark_running` for a run that did not start (another trainer holds its folder)."""
        with self._tx() as db:
            db.execute("UPDATE runs SET status=?, attempts=?, error=? WHERE run_id=?", (*before, run_id))

    def record(self, outcome: RunOutcome) -> None:
        """Store an attempt's outcome (done or failed) with its epochs, criteria, artifacts and stop reason."""
        summary = outcome.summary or {}
        stopped = summary.get("stopped")
        reason = stopped.get("reason") if isinstance(stopped, dict) else None
        with self._tx() as db:
            rid = outcome.run_id
            for table in ("epochs", "criteria", "artifacts"):
                db.execute(f"DELETE FROM {table} WHERE run_id=?", (rid,))
            for row in outcome.epochs:
                db.execute(
                    "INSERT INTO epochs VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (
                        rid,
                        row["epoch"],
                        row.get("train/loss"),
                        row.get("valid/loss"),
                        row.get("eval/success_rate"),
                        row.get("train_s"),
                        row.get("eval/wall_s"),
                        row.get("time"),
                        json.dumps(row),
                    ),
                )
            if outcome.ok:
                for crit, (epoch_key, rate_key) in SUMMARY_KEYS.items():
                    db.execute(
                        "INSERT INTO criteria VALUES (?, ?, ?, ?)",
                        (rid, crit.value, summary.get(epoch_key), summary.get(rate_key)),
                    )
            for art in outcome.artifacts:
                db.execute("INSERT INTO artifacts VALUES (?, ?, ?, ?)", (rid, art.kind, self.rel(art.path), art.bytes))
            db.execute(
                "UPDATE runs SET status=?, node=?, finished_at=?, wall_s=?, train_s=?, error=?, "
                "demolearn_version=?, git_commit=?, stop_reason=? WHERE run_id=?",
                (
                    RunStatus.DONE if outcome.ok else RunStatus.FAILED,
                    outcome.node,
                    time.time(),
                    outcome.wall_s,
                    summary.get("train_s"),
                    outcome.error,
                    outcome.version,
                    outcome.commit,
                    reason if isinstance(reason, str) and outcome.ok else None,
                    rid,
                ),
            )

    # ------------------------------------------------------------------ reads
    def studies(self) -> list[str]:
        return [r[0] for r in self._db.execute("SELECT name FROM studies ORDER BY id")]

    def study_spec(self, name: str) -> dict[str, Any]:
        row = self._db.execute("SELECT spec_json FROM studies WHERE name=?", (name,)).fetchone()
        if row is None:
            raise DemolearnError(f"no study '{name}' in the database", f"use one of {self.studies()}", path=self.path)
        try:
            data = json.loads(row[0])
        except (TypeError, ValueError):
            return {}
        return data if isinstance(data, dict) else {}

    def resolve_study(self, name: str | None) -> str:
        """`name`, or the database's only study when none is given."""
        names = self.studies()
        if name is None:
            if len(names) != 1:
                raise DemolearnError(
                    f"the database holds {len(names)} studies", f"pick one with --study {names}", path=self.path
                )
            return names[0]
        if name not in names:
            raise DemolearnError(f"no study '{name}' in the database", f"use one of {names}", path=self.path)
        return name

    def runs(self, study: str) -> list[RunRow]:
        """The study's runs in plan order."""
        rows = self._db.execute(
            f"SELECT r.*, {', '.join('sr.' + k for k in LABEL_KEYS)}, c.success_rate AS best "
            "FROM study_runs sr JOIN studies s ON s.id = sr.study_id JOIN runs r ON r.run_id = sr.run_id "
            "LEFT JOIN criteria c ON c.run_id = r.run_id AND c.criterion = 'best' "
            "WHERE s.name=? ORDER BY sr.position",
            (study,),
        ).fetchall()
        has_code = "git_commit" in self._columns  # schema 1 (read-only: not migrated) has no such columns
        has_stop = "stop_reason" in self._columns  # nor has schema 2 this one
        return [
            RunRow(
                run_id=str(r["run_id"]),
                labels=_labels(r),
                status=_status(r["status"], self.path),
                node=_text(r["node"]),
                attempts=_int(r["attempts"]) or 0,
                wall_s=_real(r["wall_s"]),
                train_s=_real(r["train_s"]),
                error=_text(r["error"]),
                run_dir=self.abs(str(r["run_dir"])),
                best_success_rate=_real(r["best"]),
                version=_text(r["demolearn_version"]) if has_code else None,
                commit=_text(r["git_commit"]) if has_code else None,
                stop_reason=_text(r["stop_reason"]) if has_stop else None,
            )
            for r in rows
        ]

    def config_of(self, run_id: str) -> dict[str, Any] | None:
        """The run's resolved config (`RunConfig.to_json()`) as registered, with absolute paths."""
        row = self._db.execute("SELECT config_json FROM runs WHERE run_id=?", (run_id,)).fetchone()
        if row is None:
            return None
        try:
            data = json.loads(row[0])
        except (TypeError, ValueError):
            return None
        return self._config_paths(data, self.abs) if isinstance(data, dict) else None

    def status_of(self, run_id: str) -> RunStatus | None:
        row = self._db.execute("SELECT status FROM runs WHERE run_id=?", (run_id,)).fetchone()
        return None if row is None else _status(row[0], self.path)

    def criterion_values(self, study: str, criterion: Criterion) -> list[tuple[RunLabels, float | None]]:
        """(labels, success rate) of the study's done runs under one selection criterion."""
        rows = self._db.execute(
            f"SELECT {', '.join('sr.' + k for k in LABEL_KEYS)}, c.success_rate FROM study_runs sr "
            "JOIN studies s ON s.id = sr.study_id JOIN runs r ON r.run_id = sr.run_id "
            "JOIN criteria c ON c.run_id = r.run_id AND c.criterion = ? "
            "WHERE s.name = ? AND r.status = 'done' ORDER BY sr.position",
            (criterion.value, study),
        ).fetchall()
        return [(_labels(r), _real(r["success_rate"])) for r in rows]

    def epochs(self, run_id: str) -> list[dict[str, Any]]:
        """The run's logged epochs (rows that are not JSON objects with an integer epoch are skipped)."""
        out = []
        for (text,) in self._db.execute("SELECT metrics_json FROM epochs WHERE run_id=? ORDER BY epoch", (run_id,)):
            try:
                row = json.loads(text)
            except (TypeError, ValueError):
                continue
            if isinstance(row, dict) and _int(row.get("epoch")) is not None:
                out.append(row)
        return out

    def artifacts(self, run_id: str) -> list[tuple[str, str]]:
        return [
            (str(r[0]), self.abs(str(r[1])))
            for r in self._db.execute("SELECT kind, path FROM artifacts WHERE run_id=?", (run_id,))
        ]

    def criteria(self, study: str) -> dict[str, dict[Criterion, tuple[int | None, float | None]]]:
        """run id -> criterion -> (selected epoch, its success rate), for the study's done runs."""
        rows = self._db.execute(
            "SELECT c.run_id, c.criterion, c.epoch, c.success_rate FROM criteria c "
            "JOIN study_runs sr ON sr.run_id = c.run_id JOIN studies s ON s.id = sr.study_id "
            "JOIN runs r ON r.run_id = c.run_id WHERE s.name = ? AND r.status = 'done' ORDER BY sr.position",
            (study,),
        ).fetchall()
        out: dict[str, dict[Criterion, tuple[int | None, float | None]]] = {}
        known = {c.value for c in Criterion}
        for r in rows:
            if r["criterion"] in known:
                out.setdefault(r["run_id"], {})[Criterion(r["criterion"])] = (
                    _int(r["epoch"]),
                    _real(r["success_rate"]),
                )
        return out

    def artifact_files(self, run_id: str) -> list[Artifact]:
        """The run's artifacts with their sizes (`artifacts` without them)."""
        rows = self._db.execute("SELECT kind, path, bytes FROM artifacts WHERE run_id=? ORDER BY path", (run_id,))
        return [Artifact(str(r[0]), self.abs(str(r[1])), _int(r[2])) for r in rows]
