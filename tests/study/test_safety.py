"""What a study database, a dump and a study TOML may not do: escape, overwrite, run foreign SQL, crash.

Each bad input is one line on stderr and exit 2; hostile values end up as text in the report.
"""

from __future__ import annotations

import json
import shutil
import sqlite3
from pathlib import Path

import h5py
import pytest

from demolearn.cli import main
from demolearn.study.outcome import Artifact, RunOutcome
from demolearn.study.plan import expand
from demolearn.study.spec import load_spec
from demolearn.study.store import ResultStore
from tests.study.conftest import tiny_toml


def _one_line(capsys: pytest.CaptureFixture[str], *says: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert all(s in err[0] for s in says), err[0]
    return err[0]


@pytest.fixture
def study_db(tiny_spec: Path, tmp_path: Path) -> Path:
    """A registered two-run study, one run done (with a video path relative to nothing in particular)."""
    spec = load_spec(tiny_spec)
    db = tmp_path / "db" / "s.sqlite"
    runs = expand(spec, cache_dir=db.parent, runs_dir=db.parent / "runs")
    summary = {"best_success_rate": 0.5, "best_epoch": 1, "last_success_rate": 0.5, "last_eval_epoch": 1}
    with ResultStore(db) as store:
        store.register_study(spec.name, spec.to_json(), runs)
        store.mark_running(runs[0].run_id)
        store.record(
            RunOutcome(
                runs[0].run_id,
                ok=True,
                node="n:1",
                wall_s=1.0,
                summary=summary,
                epochs=[{"epoch": 1, "train/loss": 1.0, "valid/loss": 1.0, "eval/success_rate": 0.5}],
                artifacts=[Artifact("video", "videos/epoch_1.mp4", 10)],
                version="0.0.1",
                commit="0123abcd",
            )
        )
    return db


# ----------------------------------------------------------------------------- dump and restore
def test_restore_refuses_a_dump_that_attaches_or_vacuums_into_another_file(
    study_db: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sql = tmp_path / "s.sql"
    assert main(["study", "dump", str(study_db), str(sql)]) == 0
    good = sql.read_text()
    victim = tmp_path / "elsewhere.sqlite"
    for evil in (
        f"ATTACH '{victim}' AS x; CREATE TABLE x.t(a);",
        f"VACUUM INTO '{victim}';",
        "CREATE TRIGGER t AFTER INSERT ON meta BEGIN DELETE FROM runs; END;",
        "PRAGMA writable_schema=ON;",
    ):
        hostile = tmp_path / "hostile.sql"
        hostile.write_text(good + evil + "\n")  # after the dump's COMMIT, where VACUUM INTO runs
        out = tmp_path / "restored.sqlite"
        assert main(["study", "restore", str(hostile), str(out)]) == 2, evil
        _one_line(capsys, "not a study dump", "a statement a dump does not")
        assert not out.exists() and not victim.exists()
    assert main(["study", "restore", str(sql), str(tmp_path / "ok.sqlite")]) == 0  # its own dump restores


def test_dump_never_replaces_a_file_without_force_nor_its_own_database(
    study_db: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    before = study_db.read_bytes()
    assert main(["study", "dump", str(study_db), str(study_db)]) == 2
    _one_line(capsys, "OUT is the database itself")
    alias = study_db.parent / "." / study_db.name
    assert main(["study", "dump", str(study_db), str(alias), "--force"]) == 2
    _one_line(capsys, "OUT is the database itself")
    assert study_db.read_bytes() == before
    other = tmp_path / "notes.sql"
    other.write_text("keep me")
    assert main(["study", "dump", str(study_db), str(other)]) == 2
    _one_line(capsys, "already exists", "--force")
    assert other.read_text() == "keep me"
    assert main(["study", "dump", str(study_db), str(other), "--force"]) == 0
    assert other.read_text().startswith("BEGIN TRANSACTION;")


def test_stored_paths_are_relative_to_the_database_and_old_absolute_ones_still_read(study_db: Path) -> None:
    con = sqlite3.connect(study_db)
    run_dirs = [d for (d,) in con.execute("SELECT run_dir FROM runs")]
    configs = [c for (c,) in con.execute("SELECT config_json FROM runs")]
    con.execute("UPDATE runs SET run_dir = ? WHERE rowid = 2", (str(study_db.parent / run_dirs[1]),))  # an old row
    con.commit()
    con.close()
    assert all(d.startswith("runs/") for d in run_dirs)
    assert all('"out_dir": "runs/' in c for c in configs)
    with ResultStore(study_db, readonly=True) as store:
        dirs = [r.run_dir for r in store.runs("tiny")]
        assert dirs == [str(study_db.parent / d) for d in run_dirs]
        assert store.config_of(store.runs("tiny")[0].run_id)["out_dir"] == dirs[0]  # type: ignore[index]


# ----------------------------------------------------------------------------- hostile values in the report
def test_report_escapes_every_value_from_the_database(
    study_db: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    evil = "<script>alert(1)</script>"
    con = sqlite3.connect(study_db)
    con.execute("UPDATE study_runs SET variant = ?, grid = ?", (evil + "$x$", evil))
    con.execute("UPDATE runs SET attempts = ?, node = ?, error = ?, wall_s = ?", (evil, evil, evil, evil))
    con.execute("UPDATE studies SET name = ?", (evil,))
    con.commit()
    con.close()
    out = tmp_path / "r.html"
    assert main(["report", str(study_db), "--out", str(out), "--study", evil]) == 0, capsys.readouterr().err
    page = out.read_text()
    assert "<script" not in page and "&lt;script&gt;" in page
    for bad in ("nan", "inf", "-1"):
        assert main(["report", str(study_db), "--out", str(tmp_path / "x.html"), "--embed-videos-mb", bad]) == 2
        _one_line(capsys, "--embed-videos-mb")


# ----------------------------------------------------------------------------- what is not a database
@pytest.mark.parametrize("what", ["text", "folder", "empty-sqlite"])
@pytest.mark.parametrize("command", ["status", "table", "report", "lessons", "dump"])
def test_a_file_that_is_no_study_database_is_one_line(
    what: str, command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    db = tmp_path / "not.sqlite"
    if what == "text":
        db.write_text("hello, not a database\n" * 100)
    elif what == "folder":
        db.mkdir()
    else:
        sqlite3.connect(db).close()  # a database with none of the store's tables
    argv = {
        "report": ["report", str(db), "--out", str(tmp_path / "r.html")],
        "dump": ["study", "dump", str(db), str(tmp_path / "d.sql")],
    }.get(command, ["study", command, str(db)])
    assert main(argv) == 2
    _one_line(capsys, str(db))


def test_study_run_on_a_file_that_is_no_database_is_one_line(
    tiny_spec: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    db = tmp_path / "not.sqlite"
    db.write_text("hello")
    assert main(["study", "run", str(tiny_spec), "--db", str(db), "--executor", "inline", "--quiet"]) == 2
    _one_line(capsys, "not a study database")
    assert db.read_text() == "hello"
    assert main(["study", "run", str(tiny_spec), "--db", str(tmp_path), "--executor", "inline", "--quiet"]) == 2
    _one_line(capsys, "is a folder")


# ----------------------------------------------------------------------------- study identity
def test_a_dataset_override_enters_the_run_hash(lift_dataset: Path, tmp_path: Path) -> None:
    other = tmp_path / "other.hdf5"
    shutil.copyfile(lift_dataset, other)
    with h5py.File(other, "a") as f:
        f.attrs["note"] = "other bytes"

    def ids(dataset: Path, extra: dict[str, str] | None = None) -> list[str]:
        path = tmp_path / "s.toml"
        path.write_text(tiny_toml(dataset, extra=extra))
        return [r.run_id for r in expand(load_spec(path), cache_dir=tmp_path, runs_dir=tmp_path / "runs")]

    plain, overridden = ids(lift_dataset), ids(lift_dataset, {"dataset": str(other)})
    assert overridden != plain
    assert overridden == ids(other), "an override is the same run as naming the file itself"


def test_fewer_seeds_or_tasks_keep_the_other_runs_in_the_study(lift_dataset: Path, tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text(tiny_toml(lift_dataset, seeds=3))
    db = tmp_path / "s.sqlite"
    three = expand(load_spec(path), cache_dir=tmp_path, runs_dir=tmp_path / "runs")
    with ResultStore(db) as store:
        store.register_study("tiny", {}, three)
        store.register_study("tiny", {}, three[:1])  # `study run --seeds 1`
        assert sorted(r.labels.seed for r in store.runs("tiny")) == [0, 1, 2]
        path.write_text(tiny_toml(lift_dataset, seeds=1, extra={"train.batch_size": "4"}))
        changed = expand(load_spec(path), cache_dir=tmp_path, runs_dir=tmp_path / "runs")
        store.register_study("tiny", {}, changed)  # seed 0's config changed: its new run takes its place
        rows = store.runs("tiny")
        assert [r.run_id for r in rows] == [changed[0].run_id, three[1].run_id, three[2].run_id]


def test_status_flags_runs_of_another_version_and_old_databases_migrate(
    study_db: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["study", "status", str(study_db)]) == 0
    out = capsys.readouterr().out
    assert "[trained by demolearn 0.0.1 at 0123abcd" in out and "1 trained by another demolearn version" in out
    # a schema-1 database (no version columns, nor schema 3's stop reason) reads as it is and migrates
    # when a driver opens it
    old = tmp_path / "old.sqlite"
    con = sqlite3.connect(old)
    for line in sqlite3.connect(study_db).iterdump():
        if line.startswith('INSERT INTO "runs"'):  # the schema-1 row: the last three values go
            line = line.rsplit(",", 3)[0] + ");"
        line = line.replace(", demolearn_version TEXT, git_commit TEXT, stop_reason TEXT", "")
        if line not in ("BEGIN TRANSACTION;", "COMMIT;"):
            con.execute(line.replace("'schema_version','3'", "'schema_version','1'"))
    con.commit()
    con.close()
    assert "git_commit" not in {r[1] for r in sqlite3.connect(old).execute("PRAGMA table_info(runs)")}
    assert main(["study", "status", str(old)]) == 0
    assert "study tiny: 1 done, 0 running, 1 pending, 0 failed\n" in capsys.readouterr().out
    with ResultStore(old) as store:
        assert [r.version for r in store.runs("tiny")] == [None, None]
    assert {"git_commit", "stop_reason"} <= {r[1] for r in sqlite3.connect(old).execute("PRAGMA table_info(runs)")}


def test_a_dataset_beside_the_database_folder_is_stored_relative_and_the_run_ids_do_not_change(
    tiny_spec: Path, tmp_path: Path
) -> None:
    """Datasets made outside the database's folder (a repository's data/ beside the studies' home)
    are stored with `..`, so the dump names no home folder; reads give the file's absolute path,
    and the run ids are those of the same runs with the dataset inside the folder."""
    spec = load_spec(tiny_spec)
    db = tmp_path / "home" / "studies" / "s.sqlite"
    inside = expand(spec, cache_dir=db.parent / "datasets", runs_dir=db.parent / "runs")
    beside = expand(spec, cache_dir=tmp_path / "home" / "repo" / "data", runs_dir=db.parent / "runs")
    assert [r.run_id for r in beside] == [r.run_id for r in inside]
    with ResultStore(db) as store:
        store.register_study(spec.name, spec.to_json(), beside)
    con = sqlite3.connect(db)
    stored = [json.loads(c)["dataset"] for (c,) in con.execute("SELECT config_json FROM runs")]
    con.close()
    assert stored and all(d.startswith("../") for d in stored), stored  # the spec's file, beside the home
    sql = tmp_path / "s.sql"
    assert main(["study", "dump", str(db), str(sql)]) == 0
    text = sql.read_text()
    assert '"dataset": "/' not in text and '"dataset": "../' in text
    with ResultStore(db, readonly=True) as store:
        read = store.config_of(beside[0].run_id)
    assert read is not None and read["dataset"] == str(beside[0].config.dataset)
    assert Path(read["dataset"]).is_file()
