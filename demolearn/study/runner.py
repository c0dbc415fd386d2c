"""The study driver: plan, prepare datasets, hand runs to an executor, record what comes back.

Idempotent and resumable, with the database as the only memory:

- a run recorded `done` is skipped;
- a run recorded `running` was interrupted (the driver died): it continues from its
  `checkpoints/last.pt` when it has one (`train(cfg, resume=True)`), else starts again;
- a run recorded `failed` keeps its one-line error and is rerun, from scratch, only with
  `retry_failed`;
- a run that starts from scratch gets an empty folder (`<db dir>/runs/<run id>/`), so files of an
  earlier attempt cannot mix with its own;
- a run not yet done here whose folder holds a finished run of the same config (`summary.json`,
  and `config.json` equal to the planned one) is read back from it, not trained again: another
  study database beside this one (run ids are config hashes, so equal configs share a folder)
  or a database restored from a dump trained it already.

Only this module (in the driver process) writes the database; workers return plain outcomes.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from demolearn.data.hdf5_io import list_filter_keys, open_dataset
from demolearn.errors import DemolearnError
from demolearn.progress import progress
from demolearn.study.datasets import DatasetRef, ensure_dataset
from demolearn.study.executor import (
    FAILURE_FILE,
    Executor,
    finished_outcome,
    make_executor,
    worker_node,
)
from demolearn.study.outcome import RunOutcome, RunTask
from demolearn.study.plan import PlannedRun, expand
from demolearn.study.spec import StudySpec
from demolearn.study.store import ResultStore


@dataclass
class StudyReport:
    """What one `study run` did."""

    total: int = 0
    already_done: int = 0
    skipped_failed: int = 0
    trained: int = 0
    failed: int = 0
    resumed: int = 0
    read_back: int = 0
    """Runs found finished in their folders and recorded without training."""


def plan_for_db(spec: StudySpec, db_path: Path) -> list[PlannedRun]:
    """The study's runs with datasets cached and run folders placed next to the database."""
    root = Path(db_path).resolve().parent
    return expand(spec, cache_dir=root, runs_dir=root / "runs")


def prepare_datasets(runs: list[PlannedRun], *, workers: int, show_progress: bool,
                     echo: Callable[[str], None]) -> None:
    """Generate missing recipe datasets once each, then check every subset's filter keys exist.

    Training refuses a subset's missing filter key too (`train.loop.split_keys`); checking here
    says so once, before any run is handed out, instead of once per failed run.
    """
    refs: dict[Path, DatasetRef] = {r.dataset.path: r.dataset for r in runs}
    for ref in refs.values():
        if not ref.exists:
            assert ref.recipe is not None
            echo(f"generating {ref.recipe.num_demos} {ref.task} {ref.recipe.recipe.value} demos -> {ref.path}")
        ensure_dataset(ref, workers=workers, show_progress=show_progress)
    keys: dict[Path, set[str]] = {}
    for path in refs:
        with open_dataset(path) as f:
            keys[path] = set(list_filter_keys(f))
    for run in runs:
        cfg = run.config.train
        for key in (cfg.filter_key, cfg.valid_filter_key):
            if run.labels.subset and key not in keys[run.dataset.path]:
                raise DemolearnError(f"filter key '{key}' is missing (run {run.labels.describe()})",
                                     "use a subset the file has (demolearn dataset info)",
                                     path=run.dataset.path, key="datasets.subsets")


def _finished_in_folder(run: PlannedRun) -> bool:
    """The run's folder holds a finished run of exactly this config (`summary.json` is written last)."""
    run_dir = Path(run.config.out_dir)
    if not (run_dir / "summary.json").is_file() or (run_dir / FAILURE_FILE).exists():
        return False
    try:
        on_disk = json.loads((run_dir / "config.json").read_text())
    except (OSError, ValueError):
        return False
    return bool(on_disk == json.loads(json.dumps(run.config.to_json())))


def _task_for(run: PlannedRun, status: str | None) -> RunTask:
    run_dir = Path(run.config.out_dir)
    resume = status == "running" and (run_dir / "checkpoints" / "last.pt").is_file()
    if not resume and run_dir.is_dir():
        shutil.rmtree(run_dir)
    return RunTask(run.run_id, run.config.to_json(), resume)


def _line(run: PlannedRun, outcome: RunOutcome, done: int, total: int) -> str:
    head = f"[{done}/{total}] {run.run_id} {run.labels.describe()}"
    if not outcome.ok:
        return f"{head}: FAILED after {outcome.wall_s:.0f} s: {outcome.error}"
    best = (outcome.summary or {}).get("best_success_rate")
    shown = "n/a (no rollouts)" if best is None else f"{100 * best:.1f}%"
    return f"{head}: best success {shown}, {outcome.wall_s:.0f} s"


def selected(run: PlannedRun, only: Mapping[str, frozenset[str]] | None) -> bool:
    """Whether `run`'s labels match every `only` key (one of its values); None selects all."""
    if not only:
        return True
    labels = {k: str(v) for k, v in run.labels.as_dict().items()}
    return all(labels[key] in values for key, values in only.items())


def run_study(spec: StudySpec, db_path: Path, *, max_parallel: int | None = 1, retry_failed: bool = False,
              show_progress: bool = True, executor: Executor | Callable[[], Executor] | None = None,
              out: TextIO | None = None, only: Mapping[str, frozenset[str]] | None = None) -> StudyReport:
    """Train every run of `spec` not yet done, recording each into the database at `db_path`.

    `max_parallel` caps the runs handed to the executor at once; None hands it every run at once,
    for an executor that schedules by resources itself (Ray). `executor` may be a factory, called
    only when there is something to train (starting Ray takes seconds); without one, runs train in
    this process (K = 1) or in K spawned processes.

    `only` (label -> values, e.g. {"algo": {"bc"}, "seed": {"0"}}) trains just the matching runs
    now, while the study is still registered whole: its tables and report list every run, and a
    later call trains the rest. Only the datasets of the runs trained now are generated.
    """
    stream = out or sys.stdout

    def echo(text: str) -> None:
        print(text, file=stream, flush=True)

    if max_parallel is not None and max_parallel < 1:
        raise DemolearnError(f"--max-parallel {max_parallel}", "use at least 1")
    if executor is None and max_parallel is None:
        raise DemolearnError("max_parallel=None without an executor", "pass an executor that schedules runs itself")
    runs = plan_for_db(spec, db_path)
    workers = max_parallel or os.cpu_count() or 1
    report = StudyReport(total=len(runs))
    with ResultStore(db_path) as store:
        todo: list[tuple[PlannedRun, str | None]] = []
        later = 0
        for run in runs:
            status = store.status_of(run.run_id)
            if status == "done":
                report.already_done += 1
            elif status == "failed" and not retry_failed:
                report.skipped_failed += 1
            elif not selected(run, only):
                later += 1
            else:
                todo.append((run, status))
        # datasets before registering: a missing filter key stops the call with the study as it was
        prepare_datasets([run for run, _ in todo], workers=workers, show_progress=show_progress, echo=echo)
        store.register_study(spec.name, spec.to_json(), runs)
        finished = report.already_done + report.skipped_failed
        echo(f"study {spec.name}: {len(runs)} runs, {report.already_done} done, {report.skipped_failed} failed "
             f"(kept), {len(todo)} to train" + (f", {later} left for later (--only)" if later else ""))
        bar = progress(total=len(runs) - later, initial=finished, desc=f"study {spec.name}", enabled=show_progress,
                       unit="run")
        found = [run for run, _ in todo if _finished_in_folder(run)]
        todo = [(run, status) for run, status in todo if run not in found]
        for run in found:
            outcome = finished_outcome(run.run_id, Path(run.config.out_dir), run.config.train.steps_per_epoch,
                                       node=f"{worker_node()} (read back)")
            store.record(outcome)
            report.read_back += 1
            finished += 1
            bar.update(1)
            bar.write(_line(run, outcome, finished, len(runs) - later) + " (finished in its folder: read back)",
                      file=stream)
        ex: Executor | None = None
        if todo:  # only now: starting Ray takes seconds
            ex = make_executor(workers) if executor is None else executor() if callable(executor) else executor
        cap = max_parallel or len(todo)
        inflight: dict[object, PlannedRun] = {}
        try:
            while ex is not None and (todo or inflight):
                while todo and len(inflight) < cap:
                    run, status = todo.pop(0)
                    task = _task_for(run, status)
                    handle = ex.submit(task)  # first: a run no node can hold is refused before it is marked
                    report.resumed += task.resume
                    store.mark_running(run.run_id)
                    inflight[handle] = run
                for handle, outcome in ex.wait(list(inflight), timeout=5.0):
                    run = inflight.pop(handle)
                    store.record(outcome)
                    report.trained += outcome.ok
                    report.failed += not outcome.ok
                    finished += 1
                    bar.update(1)
                    bar.write(_line(run, outcome, finished, len(runs) - later), file=stream)
        finally:
            if ex is not None:
                ex.close()
            bar.close()
    echo(f"study {spec.name}: {report.trained} trained ({report.resumed} resumed), "
         + (f"{report.read_back} read back from their folders, " if report.read_back else "")
         + f"{report.failed} failed now, "
         f"{report.already_done} were done, {report.skipped_failed} failed kept"
         + (" (rerun with --retry-failed)" if report.skipped_failed else ""))
    return report
