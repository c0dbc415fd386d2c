"""The study database's schema and its file: the tables, their version, and the one-line errors of a
path that is not a study database (`study.store` reads and writes it)."""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from demolearn.errors import DemolearnError

SCHEMA_VERSION = "3"
MIGRATIONS = {
    "1": ("ALTER TABLE runs ADD COLUMN demolearn_version TEXT", "ALTER TABLE runs ADD COLUMN git_commit TEXT"),
    "2": ("ALTER TABLE runs ADD COLUMN stop_reason TEXT",),
}
"""Statements that bring a database of schema version K to K + 1 (added columns: old rows read as NULL)."""
TABLES = frozenset({"meta", "studies", "runs", "study_runs", "epochs", "criteria", "artifacts"})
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
  wall_s REAL, train_s REAL, error TEXT, demolearn_version TEXT, git_commit TEXT, stop_reason TEXT);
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


def check_db_path(path: Path, *, must_exist: bool = False) -> None:
    """Refuse, with one line, a database path that is a folder (or, with `must_exist`, missing)."""
    p = Path(path)
    if p.is_dir():
        raise DemolearnError(
            "is a folder, not a study database", "pass the .sqlite file `study run --db` wrote", path=p
        )
    if must_exist and not p.is_file():
        raise DemolearnError("study database not found", "run `demolearn study run ... --db FILE` first", path=p)


def readonly_uri(path: Path) -> str:
    """A read-only SQLite URI for `path`, with `?` / `#` / `%` in the name escaped."""
    return Path(path).resolve().as_uri() + "?mode=ro"


@contextmanager
def db_errors(path: Path) -> Iterator[None]:
    """Turn SQLite's errors on `path` (not a database, locked, corrupt) into one line naming the file."""
    try:
        yield
    except sqlite3.OperationalError as exc:
        if "locked" in str(exc) or "busy" in str(exc):
            raise DemolearnError(
                f"the study database stayed locked ({exc})",
                "retry when the process holding it (a driver, an sqlite3 shell) lets go",
                path=path,
            ) from None
        raise DemolearnError(
            f"cannot use the study database ({exc})", "pass the .sqlite file `study run` wrote", path=path
        ) from None
    except sqlite3.DatabaseError as exc:
        raise DemolearnError(
            f"not a study database ({exc})", "pass the .sqlite file `study run` wrote", path=path
        ) from None
