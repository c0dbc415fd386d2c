"""`study dump` / `study restore`: a study database as SQL text, and back.

The text is what `sqlite3.Connection.iterdump` writes: `BEGIN`, one `CREATE TABLE` per table of
the store's schema, `INSERT`s, `COMMIT`. A restore runs that text and nothing else: a dump is a
file one may have been sent (the committed `studies/results/lessons.sql`, say), so it
runs under an authorizer that allows only those statements on the store's own tables, with
attached databases limited to none. `ATTACH` (which creates a database anywhere), `VACUUM INTO`,
triggers, views, pragmas and functions are refused with one line naming the statement.
"""

from __future__ import annotations

import os
import sqlite3
from pathlib import Path

from demolearn.errors import DemolearnError
from demolearn.fileio import atomic_save, atomic_write_text, check_output
from demolearn.study.schema import TABLES, check_db_path, readonly_uri
from demolearn.study.store import ResultStore

_ALLOWED_FUNCTIONS = frozenset({"replace", "char", "unistr"})
"""SQL functions a dump's literals may use (newer SQLite writes newlines as `replace(..., char(10))`)."""


def dump_sql(db: Path, out: Path, *, force: bool = False) -> int:
    """Write the database at `db` as SQL text to `out` (atomically); returns the statement count.

    One read transaction, so a dump taken while a driver writes is a consistent snapshot. The text
    holds every study, run, epoch, criterion and artifact row: `restore_sql` gives a database that
    `table` and `report` read and `study run` resumes (run folders are not in it: a `running` run
    restored without its folder starts again). An existing `out` is replaced only with `force`,
    and never when it is the database itself (or one of its side files).
    """
    db, out = Path(db), Path(out)
    check_db_path(db, must_exist=True)
    own = {db.resolve(), *(db.resolve().with_name(db.name + s) for s in ("-wal", "-shm", "-journal", ".lock"))}
    if out.resolve() in own or (out.exists() and os.path.samefile(out, db)):
        raise DemolearnError(
            "OUT is the database itself (or one of its files): the dump would replace it",
            "name a new .sql file as OUT, e.g. study dump s.sqlite s.sql",
            path=out,
        )
    check_output(out, force=force, what="dump")
    con = sqlite3.connect(readonly_uri(db), uri=True, isolation_level=None)
    try:
        con.execute("BEGIN")
        con.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()  # a study's database
        lines = list(con.iterdump())
        con.execute("COMMIT")
    except sqlite3.DatabaseError as exc:
        raise DemolearnError(
            f"cannot read the study database ({exc})", "pass the --db file `study run` wrote", path=db
        ) from None
    finally:
        con.close()
    atomic_write_text(out, "\n".join(lines) + "\n")
    return len(lines)


def _authorizer(denied: list[str]):  # type: ignore[no-untyped-def]
    """An sqlite3 authorizer allowing a dump's own statements on the store's tables only."""
    own = TABLES | {"sqlite_master"}
    writes = {
        sqlite3.SQLITE_INSERT: own,
        sqlite3.SQLITE_UPDATE: {"sqlite_master"},
        sqlite3.SQLITE_READ: own,
        sqlite3.SQLITE_CREATE_TABLE: TABLES,
    }

    def check(action: int, arg1: str | None, arg2: str | None, db: str | None, source: str | None) -> int:
        if action == sqlite3.SQLITE_TRANSACTION:
            return sqlite3.SQLITE_OK
        if action in writes and db == "main" and arg1 in writes[action] and source is None:
            return sqlite3.SQLITE_OK
        if action == sqlite3.SQLITE_CREATE_INDEX and db == "main" and arg2 in TABLES and source is None:
            return sqlite3.SQLITE_OK
        if action == sqlite3.SQLITE_FUNCTION and (arg2 or "").lower() in _ALLOWED_FUNCTIONS:
            return sqlite3.SQLITE_OK
        names = {
            v: k
            for k, v in vars(sqlite3).items()
            if k.startswith("SQLITE_")
            and isinstance(v, int)
            and not k.startswith(("SQLITE_LIMIT", "SQLITE_DENY", "SQLITE_OK", "SQLITE_IGNORE"))
        }
        what = " ".join(str(a) for a in (arg1, arg2) if a)
        denied.append(f"{names.get(action, action)} {what}".strip().removeprefix("SQLITE_"))
        return sqlite3.SQLITE_DENY

    return check


def restore_sql(sql: Path, db: Path) -> None:
    """Build the database at `db` (which must not exist) from a `dump_sql` text, atomically."""
    if not Path(sql).is_file():
        raise DemolearnError("SQL dump not found", "pass a file written by `demolearn study dump`", path=sql)
    if Path(db).exists():
        raise DemolearnError("database already exists", "restore into a new --db path", path=db)
    try:
        text = Path(sql).read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise DemolearnError(
            "not a study dump: not UTF-8 text", "pass a file written by `demolearn study dump`", path=sql
        ) from None

    def build(tmp: Path) -> None:
        con = sqlite3.connect(tmp)
        denied: list[str] = []
        try:
            con.setlimit(sqlite3.SQLITE_LIMIT_ATTACHED, 0)
            con.set_authorizer(_authorizer(denied))
            con.executescript(text)
        except sqlite3.Error as exc:
            why = f"it holds a statement a dump does not ({denied[0]})" if denied else str(exc)
            raise DemolearnError(
                f"not a study dump: {why}", "pass a file written by `demolearn study dump`", path=sql
            ) from None
        finally:
            con.close()

    Path(db).parent.mkdir(parents=True, exist_ok=True)
    atomic_save(db, build)
    try:
        with ResultStore(db):  # the schema version check and migration, and WAL mode as the driver expects
            pass
    except DemolearnError:
        Path(db).unlink(missing_ok=True)  # made here, from a text that is not a study's
        raise
