"""The results store: study -> run -> epoch metrics, in SQLite, written only by the driver.

`ResultStore` is the whole interface the rest of `study` sees (register a study, mark a run
running / done / failed, read rows back); its SQL is plain enough to move to another database.
SQLite runs in WAL mode with `synchronous=FULL` and every write is one transaction, so a driver
SIGKILLed at any point leaves the last committed state readable, and `status` / `table` read
while a study runs. Schema:

- `studies(id, name, spec_json, created_at, updated_at)`
- `runs(run_id, config_json, dataset_fingerprint, run_dir, status, node, attempts, started_at,
  finished_at, wall_s, train_s, error)`; status is pending | running | done | failed, where
  running means handed to an executor (it may still be queued there)
- `study_runs(study_id, run_id, position, algo, task, dataset, subset, obs_space, variant, grid,
  seed)`: a study's membership and each run's labels (one run can belong to several studies)
- `epochs(run_id, epoch, train_loss, valid_loss, success_rate, train_s, eval_s, logged_at,
  metrics_json)` from `log.jsonl`
- `criteria(run_id, criterion, epoch, success_rate)` from `summary.json`
- `artifacts(run_id, kind, path, bytes)`: run folder, checkpoints, videos
"""

from __future__ import annotations

import json
import sqlite3
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self, cast

from demolearn.errors import DemolearnError
from demolearn.fileio import atomic_save, atomic_write_text
from demolearn.study.outcome import Artifact, RunOutcome
from demolearn.study.plan import PlannedRun
from demolearn.study.spec import LABEL_KEYS, Criterion

SCHEMA_VERSION = "1"
SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS studies (
  id INTEGER PRIMARY KEY, name TEXT NOT NULL UNIQUE, spec_json TEXT NOT NULL,
  created_at REAL NOT NULL, updated_at REAL NOT NULL);
CREATE TABLE IF NOT EXISTS runs (
  run_id TEXT PRIMARY KEY, config_json TEXT NOT NULL, dataset_fingerprint TEXT NOT NULL,
  run_dir TEXT NOT NULL,
  status TEXT NOT NULL CHECK (status IN ('pending', 'running', 'done', 'failed')),
  node TEXT, attempts INTEGER NOT NULL DEFAULT 0, started_at REAL, finished_at REAL,
  wall_s REAL, train_s REAL, error TEXT);
CREATE TABLE IF NOT EXISTS study_runs (
  study_id INTEGER NOT NULL REFERENCES studies(id), run_id TEXT NOT NULL REFERENCES runs(run_id),
  position INTEGER NOT NULL, algo TEXT NOT NULL, task TEXT NOT NULL, dataset TEXT NOT NULL,
  subset TEXT NOT NULL, obs_space TEXT NOT NULL, variant TEXT NOT NULL, grid TEXT NOT NULL,
  seed INTEGER NOT NULL, PRIMARY KEY (study_id, run_id));
CREATE TABLE IF NOT EXISTS epochs (
  run_id TEXT NOT NULL REFERENCES runs(run_id), epoch INTEGER NOT NULL, train_loss REAL,
  valid_loss REAL, success_rate REAL, train_s REAL, eval_s REAL, logged_at REAL,
  metrics_json TEXT NOT NULL, PRIMARY KEY (run_id, epoch));
CREATE TABLE IF NOT EXISTS criteria (
  run_id TEXT NOT NULL REFERENCES runs(run_id), criterion TEXT NOT NULL, epoch INTEGER,
  success_rate REAL, PRIMARY KEY (run_id, criterion));
CREATE TABLE IF NOT EXISTS artifacts (
  run_id TEXT NOT NULL REFERENCES runs(run_id), kind TEXT NOT NULL, path TEXT NOT NULL,
  bytes INTEGER, PRIMARY KEY (run_id, path));
"""

SUMMARY_KEYS = {Criterion.BEST: ("best_epoch", "best_success_rate"),
                Criterion.LOWEST_VALID_LOSS: ("lowest_valid_loss_epoch", "lowest_valid_loss_success_rate"),
                Criterion.LAST: ("last_eval_epoch", "last_success_rate")}
"""Where each criterion's epoch and success rate sit in `summary.json` (`train.selection`)."""


@dataclass(frozen=True)
class RunRow:
    """A run as the store holds it, with its labels in one study."""

    run_id: str
    labels: dict[str, Any]
    status: str
    node: str | None
    attempts: int
    wall_s: float | None
    train_s: float | None
    error: str | None
    run_dir: str
    best_success_rate: float | None


class ResultStore:
    """Narrow interface over the results database (SQLite here; any SQL database would do)."""

    def __init__(self, path: Path, *, readonly: bool = False) -> None:
        self.path = Path(path)
        if readonly:
            if not self.path.is_file():
                raise DemolearnError("study database not found", "run `demolearn study run ... --db FILE` first",
                                     path=self.path)
            self._db = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True, isolation_level=None)
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(self.path, isolation_level=None)
        self._db.execute("PRAGMA busy_timeout=10000")
        if not readonly:
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
            self._db.execute("PRAGMA foreign_keys=ON")
            with self._tx() as db:
                for stmt in SCHEMA.split(";"):
                    if stmt.strip():
                        db.execute(stmt)
            self._check_version()
        self._db.row_factory = sqlite3.Row

    def _check_version(self) -> None:
        with self._tx() as db:
            row = db.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
            if row is None:
                db.execute("INSERT INTO meta VALUES ('schema_version', ?)", (SCHEMA_VERSION,))
            elif row[0] != SCHEMA_VERSION:
                raise DemolearnError(f"database schema version {row[0]}, this demolearn writes {SCHEMA_VERSION}",
                                     "use a new --db file", path=self.path)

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
        """Make `runs` the study's runs; runs new to the database start pending, others keep their state."""
        now = time.time()
        with self._tx() as db:
            db.execute("INSERT INTO studies (name, spec_json, created_at, updated_at) VALUES (?, ?, ?, ?) "
                       "ON CONFLICT(name) DO UPDATE SET spec_json=excluded.spec_json, updated_at=excluded.updated_at",
                       (name, json.dumps(spec_json), now, now))
            study_id = db.execute("SELECT id FROM studies WHERE name=?", (name,)).fetchone()[0]
            db.execute("DELETE FROM study_runs WHERE study_id=?", (study_id,))
            for pos, run in enumerate(runs):
                db.execute("INSERT INTO runs (run_id, config_json, dataset_fingerprint, run_dir, status) "
                           "VALUES (?, ?, ?, ?, 'pending') ON CONFLICT(run_id) DO NOTHING",
                           (run.run_id, json.dumps(run.config.to_json()), run.dataset.fingerprint,
                            run.config.out_dir))
                labels = run.labels.as_dict()
                db.execute(f"INSERT INTO study_runs (study_id, run_id, position, {', '.join(LABEL_KEYS)}) "
                           f"VALUES (?, ?, ?, {', '.join('?' for _ in LABEL_KEYS)})",
                           (study_id, run.run_id, pos, *(labels[k] for k in LABEL_KEYS)))

    def mark_running(self, run_id: str) -> None:
        with self._tx() as db:
            db.execute("UPDATE runs SET status='running', attempts=attempts+1, error=NULL, "
                       "started_at=COALESCE(started_at, ?) WHERE run_id=?", (time.time(), run_id))

    def record(self, outcome: RunOutcome) -> None:
        """Store an attempt's outcome (done or failed) with its epochs, criteria and artifacts."""
        summary = outcome.summary or {}
        with self._tx() as db:
            rid = outcome.run_id
            for table in ("epochs", "criteria", "artifacts"):
                db.execute(f"DELETE FROM {table} WHERE run_id=?", (rid,))
            for row in outcome.epochs:
                db.execute("INSERT INTO epochs VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                           (rid, row["epoch"], row.get("train/loss"), row.get("valid/loss"),
                            row.get("eval/success_rate"), row.get("train_s"), row.get("eval/wall_s"),
                            row.get("time"), json.dumps(row)))
            if outcome.ok:
                for crit, (epoch_key, rate_key) in SUMMARY_KEYS.items():
                    db.execute("INSERT INTO criteria VALUES (?, ?, ?, ?)",
                               (rid, crit.value, summary.get(epoch_key), summary.get(rate_key)))
            for art in outcome.artifacts:
                db.execute("INSERT INTO artifacts VALUES (?, ?, ?, ?)", (rid, art.kind, art.path, art.bytes))
            db.execute("UPDATE runs SET status=?, node=?, finished_at=?, wall_s=?, train_s=?, error=? "
                       "WHERE run_id=?", ("done" if outcome.ok else "failed", outcome.node, time.time(),
                                         outcome.wall_s, summary.get("train_s"), outcome.error, rid))

    # ------------------------------------------------------------------ reads
    def studies(self) -> list[str]:
        return [r[0] for r in self._db.execute("SELECT name FROM studies ORDER BY id")]

    def study_spec(self, name: str) -> dict[str, Any]:
        row = self._db.execute("SELECT spec_json FROM studies WHERE name=?", (name,)).fetchone()
        if row is None:
            raise DemolearnError(f"no study '{name}' in the database", f"use one of {self.studies()}",
                                 path=self.path)
        data: dict[str, Any] = json.loads(row[0])
        return data

    def resolve_study(self, name: str | None) -> str:
        """`name`, or the database's only study when none is given."""
        names = self.studies()
        if name is None:
            if len(names) != 1:
                raise DemolearnError(f"the database holds {len(names)} studies", f"pick one with --study {names}",
                                     path=self.path)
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
            "WHERE s.name=? ORDER BY sr.position", (study,)).fetchall()
        return [RunRow(run_id=r["run_id"], labels={k: r[k] for k in LABEL_KEYS}, status=r["status"],
                       node=r["node"], attempts=r["attempts"], wall_s=r["wall_s"], train_s=r["train_s"],
                       error=r["error"], run_dir=r["run_dir"], best_success_rate=r["best"]) for r in rows]

    def config_of(self, run_id: str) -> dict[str, Any] | None:
        """The run's resolved config (`RunConfig.to_json()`) as registered."""
        row = self._db.execute("SELECT config_json FROM runs WHERE run_id=?", (run_id,)).fetchone()
        return None if row is None else cast(dict[str, Any], json.loads(row[0]))

    def status_of(self, run_id: str) -> str | None:
        row = self._db.execute("SELECT status FROM runs WHERE run_id=?", (run_id,)).fetchone()
        return None if row is None else str(row[0])

    def criterion_values(self, study: str, criterion: Criterion) -> list[tuple[dict[str, Any], float | None]]:
        """(labels, success rate) of the study's done runs under one selection criterion."""
        rows = self._db.execute(
            f"SELECT {', '.join('sr.' + k for k in LABEL_KEYS)}, c.success_rate FROM study_runs sr "
            "JOIN studies s ON s.id = sr.study_id JOIN runs r ON r.run_id = sr.run_id "
            "JOIN criteria c ON c.run_id = r.run_id AND c.criterion = ? "
            "WHERE s.name = ? AND r.status = 'done' ORDER BY sr.position", (criterion.value, study)).fetchall()
        return [({k: r[k] for k in LABEL_KEYS}, r["success_rate"]) for r in rows]

    def epochs(self, run_id: str) -> list[dict[str, Any]]:
        rows = self._db.execute("SELECT metrics_json FROM epochs WHERE run_id=? ORDER BY epoch", (run_id,))
        return [json.loads(r[0]) for r in rows]

    def artifacts(self, run_id: str) -> list[tuple[str, str]]:
        return [(r[0], r[1]) for r in self._db.execute("SELECT kind, path FROM artifacts WHERE run_id=?", (run_id,))]

    def criteria(self, study: str) -> dict[str, dict[Criterion, tuple[int | None, float | None]]]:
        """run id -> criterion -> (selected epoch, its success rate), for the study's done runs."""
        rows = self._db.execute(
            "SELECT c.run_id, c.criterion, c.epoch, c.success_rate FROM criteria c "
            "JOIN study_runs sr ON sr.run_id = c.run_id JOIN studies s ON s.id = sr.study_id "
            "JOIN runs r ON r.run_id = c.run_id WHERE s.name = ? AND r.status = 'done' ORDER BY sr.position",
            (study,)).fetchall()
        out: dict[str, dict[Criterion, tuple[int | None, float | None]]] = {}
        for r in rows:
            out.setdefault(r["run_id"], {})[Criterion(r["criterion"])] = (r["epoch"], r["success_rate"])
        return out

    def artifact_files(self, run_id: str) -> list[Artifact]:
        """The run's artifacts with their sizes (`artifacts` without them)."""
        rows = self._db.execute("SELECT kind, path, bytes FROM artifacts WHERE run_id=? ORDER BY path", (run_id,))
        return [Artifact(r[0], r[1], r[2]) for r in rows]


def dump_sql(db: Path, out: Path) -> int:
    """Write the database at `db` as SQL text to `out` (atomically); returns the statement count.

    One read transaction, so a dump taken while a driver writes is a consistent snapshot. The text
    holds every study, run, epoch, criterion and artifact row: `restore_sql` gives a database that
    `table` and `report` read and `study run` resumes (run folders are not in it: a `running` run
    restored without its folder starts again).
    """
    if not Path(db).is_file():
        raise DemolearnError("study database not found", "pass the study's --db file", path=db)
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, isolation_level=None)
    try:
        con.execute("BEGIN")
        lines = list(con.iterdump())
        con.execute("COMMIT")
    finally:
        con.close()
    atomic_write_text(out, "\n".join(lines) + "\n")
    return len(lines)


def restore_sql(sql: Path, db: Path) -> None:
    """Build the database at `db` (which must not exist) from a `dump_sql` text, atomically."""
    if not Path(sql).is_file():
        raise DemolearnError("SQL dump not found", "pass a file written by `demolearn study dump`", path=sql)
    if Path(db).exists():
        raise DemolearnError("database already exists", "restore into a new --db path", path=db)
    text = Path(sql).read_text(encoding="utf-8")

    def build(tmp: Path) -> None:
        con = sqlite3.connect(tmp)
        try:
            con.executescript(text)
        except sqlite3.Error as exc:
            raise DemolearnError(f"not a study dump: {exc}", "pass a file written by `demolearn study dump`",
                                 path=sql) from None
        finally:
            con.close()

    Path(db).parent.mkdir(parents=True, exist_ok=True)
    atomic_save(db, build)
    with ResultStore(db):  # the schema version check, and WAL mode as the driver expects
        pass
