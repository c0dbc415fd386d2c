"""The study driver: plan, prepare datasets, hand runs to an executor, record what comes back.

Idempotent and resumable, with the database as the only memory:

- a run recorded `done` is skipped;
- a run recorded `running` was interrupted (the driver died): it continues from its
  `checkpoints/last.pt` when it has one (`train(cfg, resume=True)`), else starts again;
- a run recorded `failed` keeps its one-line error and is rerun only with `retry_failed`: from
  its `checkpoints/last.pt` when that loads (a run the OOM killer stopped loses no epoch), else
  from scratch;
- a run that starts from scratch gets an empty folder (`<db dir>/runs/<run id>/`), so files of an
  earlier attempt cannot mix with its own;
- a run's status and folder are read again right before it starts: a folder whose `.lock` a
  trainer holds is left as it is, and so is the run (not marked failed); a folder is deleted
  only under its own lock, and never one that holds a finished run (`summary.json`);
- a run not yet done here whose folder holds a finished run of the same config (`summary.json`,
  and `config.json` equal to the planned one) is read back from it, not trained again: another
  study database beside this one (run ids are config hashes, so equal configs share a folder)
  or a database restored from a dump trained it already.

Only this module (in the driver process) writes the database; workers return plain outcomes.
One driver per database: it holds `<db>.lock` for its whole life (`study.locks.DriverLock`).
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from demolearn.data.hdf5_io import list_filter_keys, open_dataset
from demolearn.errors import DemolearnError
from demolearn.progress import progress
from demolearn.study.datasets import DatasetRef, ensure_dataset
from demolearn.study.executor import Executor, make_executor
from demolearn.study.locks import DriverLock, clear_run_folder, folder_locked, lock_holder
from demolearn.study.outcome import RunOutcome, RunTask
from demolearn.study.plan import PlannedRun, expand
from demolearn.study.schema import check_db_path
from demolearn.study.spec import StudySpec
from demolearn.study.status import RunStatus
from demolearn.study.store import ResultStore
from demolearn.study.worker import FAILURE_FILE, finished_outcome, worker_node
from demolearn.train.run_folder import read_run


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
    busy: int = 0
    """Runs left as they were: another trainer (e.g. of a database beside this one) holds their folders."""


def plan_for_db(spec: StudySpec, db_path: Path) -> list[PlannedRun]:
    """The study's runs with datasets cached and run folders placed next to the database."""
    root = Path(db_path).resolve().parent
    return expand(spec, cache_dir=root, runs_dir=root / "runs")


def prepare_datasets(runs: list[PlannedRun], *, workers: int, show_progress: bool, echo: Callable[[str], None]) -> None:
    """Generate missing recipe datasets once each, then check every subset's filter keys exist.

    Training refuses a subset's missing filter key too (`train.inputs.split_keys`); checking here
    says so once, before any run is handed out, instead of once per failed run.
    """
    refs: dict[Path, DatasetRef] = {r.dataset.path: r.dataset for r in runs}
    for ref in refs.values():
        if not ref.exists and ref.recipe is not None:
            echo(f"generating {ref.recipe.num_demos} {ref.task} {ref.recipe.recipe.value} demos -> {ref.path}")

        def waiting(holder: str, path: Path = ref.path) -> None:
            echo(f"waiting for {holder}, which generates {path}")

        ensure_dataset(ref, workers=workers, show_progress=show_progress, on_wait=waiting)
    keys: dict[Path, set[str]] = {}
    for path in refs:
        with open_dataset(path) as f:
            keys[path] = set(list_filter_keys(f))
    for run in runs:
        cfg = run.config.train
        for key in (cfg.filter_key, cfg.valid_filter_key):
            if run.labels.subset and key not in keys[run.dataset.path]:
                raise DemolearnError(
                    f"filter key '{key}' is missing (run {run.labels.describe()})",
                    "use a subset the file has (demolearn dataset info)",
                    path=run.dataset.path,
                    key="datasets.subsets",
                )


def _finished_in_folder(run: PlannedRun) -> bool:
    """The run's folder holds a finished run of exactly this config (`summary.json` is written last)."""
    record = read_run(run.config.out_dir)
    if not record.finished or (record.path / FAILURE_FILE).exists():
        return False
    try:
        on_disk = record.config()
    except (OSError, ValueError):
        return False
    return on_disk is not None and on_disk == json.loads(json.dumps(run.config.to_json()))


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


def valid_last(run_dir: Path) -> bool:
    """The run folder holds a `last.pt` a resume can start from (it loads, with its trainer state)."""
    last = read_run(run_dir).checkpoint("last")
    if last is None:
        return False
    from demolearn.train.checkpoint import load_checkpoint

    try:
        return load_checkpoint(last).trainer_state is not None
    except Exception:  # noqa: BLE001 - any unreadable checkpoint: start again instead
        return False


def _refused(run: PlannedRun, why: str) -> RunOutcome:
    return RunOutcome(
        run.run_id,
        ok=False,
        node=f"{worker_node()} (driver)",
        wall_s=0.0,
        error=f"DemolearnError: {run.config.out_dir}: {why}",
    )


def prepare_run(store: ResultStore, run: PlannedRun) -> RunTask | RunOutcome | None:
    """What to do with a run now, its status and folder read at this moment (not when planned).

    A task to train (resuming a `running` or `failed` run from a valid `last.pt`, else from an
    empty folder), an outcome to record at once (the folder holds a finished run: read back, or
    refused if it is another config's), or None: a trainer holds the folder, leave the run as it is.
    A folder is deleted only under its own lock, and never one holding `summary.json`.
    """
    status = store.status_of(run.run_id)
    run_dir = Path(run.config.out_dir)
    if folder_locked(run_dir):
        return None
    if _finished_in_folder(run):
        return finished_outcome(
            run.run_id, run_dir, run.config.train.steps_per_epoch, node=f"{worker_node()} (read back)"
        )
    if status in (RunStatus.RUNNING, RunStatus.FAILED) and valid_last(run_dir):
        return RunTask(run.run_id, run.config.to_json(), resume=True)
    if read_run(run_dir).summary_path.exists():
        return _refused(
            run,
            "the folder holds a finished run of another config or with failure.txt, which is "
            "not replaced (move the folder away, then study run --retry-failed)",
        )
    if not clear_run_folder(run_dir):
        return None
    return RunTask(run.run_id, run.config.to_json(), resume=False)


def _select(
    store: ResultStore,
    runs: list[PlannedRun],
    report: StudyReport,
    retry_failed: bool,
    only: Mapping[str, frozenset[str]] | None,
) -> tuple[list[PlannedRun], int]:
    """The runs to train now, and how many are left for a later `--only`."""
    todo: list[PlannedRun] = []
    later = 0
    for run in runs:
        status = store.status_of(run.run_id)
        if status is RunStatus.DONE:
            report.already_done += 1
        elif status is RunStatus.FAILED and not retry_failed:
            report.skipped_failed += 1
        elif not selected(run, only):
            later += 1
        else:
            todo.append(run)
    return todo, later


def run_study(
    spec: StudySpec,
    db_path: Path,
    *,
    max_parallel: int | None = 1,
    retry_failed: bool = False,
    show_progress: bool = True,
    executor: Executor | Callable[[], Executor] | None = None,
    out: TextIO | None = None,
    only: Mapping[str, frozenset[str]] | None = None,
) -> StudyReport:
    """Train every run of `spec` not yet done, recording each into the database at `db_path`.

    `max_parallel` caps the runs handed to the executor at once; None hands it every run at once,
    for an executor that schedules by resources itself (Ray). `executor` may be a factory, called
    only when there is something to train (starting Ray takes seconds); without one, runs train in
    this process (K = 1) or in K spawned processes.

    `only` (label -> values, e.g. {"algo": {"bc"}, "seed": {"0"}}) trains just the matching runs
    now, while the study is still registered whole: its tables and report list every run, and a
    later call trains the rest. Only the datasets of the runs trained now are generated.

    The driver holds `<db>.lock` throughout: a second driver on the same database refuses at once.
    """
    stream = out or sys.stdout
    if max_parallel is not None and max_parallel < 1:
        raise DemolearnError(f"--max-parallel {max_parallel}", "use at least 1")
    if executor is None and max_parallel is None:
        raise DemolearnError("max_parallel=None without an executor", "pass an executor that schedules runs itself")
    check_db_path(Path(db_path))
    runs = plan_for_db(spec, db_path)
    with DriverLock(Path(db_path)), ResultStore(db_path) as store:
        driver = _Driver(store, spec, runs, stream, show_progress)
        todo, later = _select(store, runs, driver.report, retry_failed, only)
        workers = max_parallel or os.cpu_count() or 1
        # datasets before registering: a missing filter key stops the call with the study as it was
        prepare_datasets(todo, workers=workers, show_progress=show_progress, echo=driver.echo)
        store.register_study(spec.name, spec.to_json(), runs)
        driver.start(len(todo), later)
        driver.read_back([run for run in todo if _finished_in_folder(run)])
        todo = [run for run in todo if not _finished_in_folder(run)]
        ex: Executor | None = None
        if todo:  # only now: starting Ray takes seconds
            ex = make_executor(workers) if executor is None else executor() if callable(executor) else executor
        try:
            if ex is not None:
                driver.train(todo, ex, max_parallel or len(todo))
        finally:
            if ex is not None:
                ex.close()
            driver.bar.close()
    driver.echo_end()
    return driver.report


class _Driver:
    """One `run_study` call's bookkeeping: counts, progress bar, lines, and what it records."""

    def __init__(
        self, store: ResultStore, spec: StudySpec, runs: list[PlannedRun], stream: TextIO, show_progress: bool
    ) -> None:
        self.store, self.spec, self.stream, self.show_progress = store, spec, stream, show_progress
        self.report = StudyReport(total=len(runs))
        self.finished = 0
        self.shown = len(runs)
        self.bar = progress(total=0, enabled=False)

    def echo(self, text: str) -> None:
        print(text, file=self.stream, flush=True)

    def start(self, n_todo: int, later: int) -> None:
        r = self.report
        self.echo(
            f"study {self.spec.name}: {r.total} runs, {r.already_done} done, {r.skipped_failed} failed "
            f"(kept), {n_todo} to train" + (f", {later} left for later (--only)" if later else "")
        )
        self.finished = r.already_done + r.skipped_failed
        self.shown = r.total - later
        self.bar = progress(
            total=self.shown,
            initial=self.finished,
            desc=f"study {self.spec.name}",
            enabled=self.show_progress,
            unit="run",
        )

    def record(self, run: PlannedRun, outcome: RunOutcome, note: str = "") -> None:
        self.store.record(outcome)
        self.finished += 1
        self.bar.update(1)
        self.bar.write(_line(run, outcome, self.finished, self.shown) + note, file=self.stream)

    def read_back(self, found: list[PlannedRun]) -> None:
        for run in found:
            outcome = finished_outcome(
                run.run_id,
                Path(run.config.out_dir),
                run.config.train.steps_per_epoch,
                node=f"{worker_node()} (read back)",
            )
            self.report.read_back += 1
            self.record(run, outcome, " (finished in its folder: read back)")

    def left_as_is(self, run: PlannedRun) -> None:
        self.report.busy += 1
        self.bar.write(
            f"{run.run_id} {run.labels.describe()}: another trainer ({lock_holder(Path(run.config.out_dir))}) "
            "holds its folder: left as it was",
            file=self.stream,
        )

    def train(self, todo: list[PlannedRun], ex: Executor, cap: int) -> None:
        inflight: dict[object, tuple[PlannedRun, RunTask, tuple[RunStatus, int, str | None]]] = {}
        while todo or inflight:
            while todo and len(inflight) < cap:
                run = todo.pop(0)
                prepared = prepare_run(self.store, run)
                if prepared is None:
                    self.left_as_is(run)
                elif isinstance(prepared, RunOutcome):
                    self.report.read_back += prepared.ok
                    self.report.failed += not prepared.ok
                    self.record(run, prepared, " (finished in its folder: read back)" if prepared.ok else "")
                else:
                    handle = ex.submit(prepared)  # first: a run no node can hold is refused before it is marked
                    self.report.resumed += prepared.resume
                    inflight[handle] = (run, prepared, self.store.mark_running(run.run_id))
            for handle, outcome in ex.wait(list(inflight), timeout=5.0):
                run, task, before = inflight.pop(handle)
                if outcome.busy:  # another trainer took the folder first: not this run's failure
                    self.store.put_back(run.run_id, before)
                    self.report.resumed -= task.resume
                    self.left_as_is(run)
                    continue
                self.report.trained += outcome.ok
                self.report.failed += not outcome.ok
                self.record(run, outcome)

    def echo_end(self) -> None:
        r = self.report
        self.echo(
            f"study {self.spec.name}: {r.trained} trained ({r.resumed} resumed), "
            + (f"{r.read_back} read back from their folders, " if r.read_back else "")
            + f"{r.failed} failed now, "
            f"{r.already_done} were done, {r.skipped_failed} failed kept"
            + (" (rerun with --retry-failed)" if r.skipped_failed else "")
            + (f", {r.busy} left as they were (another trainer holds their folders: run again later)" if r.busy else "")
        )
