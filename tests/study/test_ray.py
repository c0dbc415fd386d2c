"""The Ray executor with real training: a 2-run tiny study on a local Ray, and its refusals."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
import ray  # a dependency: a broken install fails these tests, it does not skip them

from demolearn.errors import DemolearnError
from demolearn.study.outcome import RunTask
from demolearn.study.ray_executor import run_resources
from demolearn.study.runner import run_study
from demolearn.study.spec import load_spec
from demolearn.study.store import ResultStore


def test_run_resources_follow_the_config() -> None:
    assert run_resources({"train": {"num_threads": 3, "device": "cpu"}}) == (3.0, 0.0)
    assert run_resources({"train": {"num_threads": 1, "device": "cuda:0"}}) == (1.0, 1.0)
    assert run_resources({}) == (1.0, 0.0)


def test_two_run_study_on_local_ray_records_done_runs_with_their_ray_node(
    tiny_spec: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from demolearn.cli import main
    from demolearn.study.ray_executor import RayExecutor

    db = tmp_path / "s.sqlite"
    ex = RayExecutor(num_cpus=2)  # two 1-thread runs fit at once
    try:
        node_id = ray.get_runtime_context().get_node_id()
        with pytest.raises(DemolearnError, match="no Ray node has them"):  # would queue forever in Ray
            ex.submit(RunTask("big", {"train": {"num_threads": 64}}, resume=False))
        report = run_study(
            load_spec(tiny_spec), db, max_parallel=None, executor=ex, show_progress=False, out=io.StringIO()
        )
    finally:
        ex.close()
    assert not ray.is_initialized(), "the executor that started Ray stops it"
    assert (report.trained, report.failed) == (2, 0)
    with ResultStore(db, readonly=True) as store:
        runs = store.runs("tiny")
        assert [r.status for r in runs] == ["done", "done"]
        assert all(r.node and r.node.endswith(f":ray-{node_id[:12]}") for r in runs), [r.node for r in runs]
        assert all(r.best_success_rate is not None and len(store.epochs(r.run_id)) == 2 for r in runs)

    capsys.readouterr()  # the CLI default is Ray too: nothing left to train, so Ray is not even started
    assert main(["study", "run", str(tiny_spec), "--db", str(db), "--quiet"]) == 0
    assert "2 done, 0 failed (kept), 0 to train" in capsys.readouterr().out
    assert main(["study", "status", str(db)]) == 0
    assert f"ray-{node_id[:12]}" in capsys.readouterr().out


def test_address_needs_the_ray_executor(tiny_spec: Path, tmp_path: Path) -> None:
    from demolearn.cli import main

    assert (
        main(
            [
                "study",
                "run",
                str(tiny_spec),
                "--db",
                str(tmp_path / "s.sqlite"),
                "--executor",
                "inline",
                "--address",
                "auto",
            ]
        )
        == 2
    )
