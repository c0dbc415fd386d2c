"""What a study costs: expected time of planned runs from rates measured in study databases, and
the compute recorded runs took (`study show` / `study run` estimates, `study compute`).

Rates are medians over the done runs of one or more databases (the `--rates` ones pooled; the
study's own database wins where it has a rate), per (algorithm, observation space, device) and, for
rollouts, per task as well:

- training: seconds per sample of a gradient step (an epoch's `train_s` / (steps_per_epoch x
  batch_size)), so a planned run with another batch size scales linearly;
- rollouts: seconds per env step of an evaluation's budget (`eval_s` / (episodes x horizon)), so
  dataset types with other horizons scale too (an episode that succeeds ends early: the median
  holds the measured runs' mix of successes);
- the rest of an epoch (validation loss, checkpoints: the time between logged epochs beyond
  training and rollouts), and start-up (data loading: a run's wall time beyond its epochs).

A run's expected time is start-up + epochs x (steps x batch x train rate + epoch rest) +
evaluations x episodes x horizon x rollout rate, the evaluation at the last epoch included. With
early stopping (`train.patience`) it is a range, from the first evaluation at or after
`train.min_epochs` to `num_epochs`, and a typical time where done early-stopping runs of the same
(algorithm, observation space, task, dataset type) show where such runs stop (median last epoch).
Where a task has no rollout rate of its own, the median of the algorithm's other tasks stands in,
marked `~`. The databases do not record the CPU a rate was measured on (only the node's name).
"""

from __future__ import annotations

import heapq
import json
import math
import os
import sqlite3
import statistics
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from demolearn.errors import DemolearnError
from demolearn.study.schema import check_db_path, db_errors, readonly_uri
from demolearn.study.status import RunStatus

if TYPE_CHECKING:
    from demolearn.study.plan import PlannedRun

Key = tuple[str, str, str]
"""(algo, obs_space, device type)."""
TaskKey = tuple[str, str, str, str]
"""(algo, obs_space, device type, task)."""
StopKey = tuple[str, str, str, str]
"""(algo, obs_space, task, dataset type)."""
Epoch = tuple[int, float | None, float | None, float | None]
"""(epoch, train_s, eval_s, logged_at) of a logged epoch."""
NEEDED_TABLES = frozenset({"studies", "runs", "study_runs", "epochs"})


def _tables(db: sqlite3.Connection) -> set[str]:
    return {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}


def has_runs(path: Path | None) -> bool:
    """Whether the study's own database exists with its tables (a new, empty file has none)."""
    if path is None or not Path(path).exists():
        return False
    check_db_path(Path(path))
    with db_errors(Path(path)):
        db = sqlite3.connect(readonly_uri(Path(path)), uri=True)
        try:
            return NEEDED_TABLES <= _tables(db)
        finally:
            db.close()


@contextmanager
def open_study_db(path: Path) -> Iterator[sqlite3.Connection]:
    """A read-only connection to a study database; a path that is none is one `DemolearnError` line."""
    path = Path(path)
    check_db_path(path, must_exist=True)
    with db_errors(path):
        db = sqlite3.connect(readonly_uri(path), uri=True)
        try:
            db.execute("PRAGMA busy_timeout=10000")
            if not NEEDED_TABLES <= _tables(db):
                raise DemolearnError(
                    "not a study database (no runs / epochs tables)", "pass a .sqlite file `study run` wrote", path=path
                )
            yield db
        finally:
            db.close()


def num(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return None
    return float(value)


def _pos(value: Any, default: int = 0) -> int:
    return value if isinstance(value, int) and not isinstance(value, bool) and value > 0 else default


def _config(text: Any) -> dict[str, Any]:
    try:
        data = json.loads(text)
    except (TypeError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def runs_text(n: int) -> str:
    return f"{n} run" if n == 1 else f"{n} runs"


def _device(device: Any) -> str:
    return str(device or "cpu").split(":")[0]


# ---------------------------------------------------------------------- rates


@dataclass
class Rates:
    """Measured rates (medians) and where they came from."""

    sample_s: dict[Key, float] = field(default_factory=dict)
    """Seconds per sample of a gradient step."""
    rollout_s: dict[TaskKey, float] = field(default_factory=dict)
    """Seconds per env step of an evaluation's budget (episodes x horizon)."""
    epoch_s: dict[Key, float] = field(default_factory=dict)
    """Seconds per epoch besides training and rollouts."""
    startup_s: dict[Key, float] = field(default_factory=dict)
    """Seconds of a run outside its epochs (start-up)."""
    stop_epoch: dict[StopKey, float] = field(default_factory=dict)
    """Median last epoch of done early-stopping runs."""
    sources: list[str] = field(default_factory=list)
    """'DB (N done runs, nodes ...)' per database read."""

    def rollout(self, key: Key, task: str) -> tuple[float | None, bool]:
        """(rate, borrowed): the task's own rate, else the median of the algorithm's other tasks."""
        own = self.rollout_s.get((*key, task))
        if own is not None:
            return own, False
        others = [v for k, v in self.rollout_s.items() if k[:3] == key]
        return (statistics.median(others), True) if others else (None, False)


@dataclass
class _Samples:
    sample: dict[Key, list[float]] = field(default_factory=dict)
    rollout: dict[TaskKey, list[float]] = field(default_factory=dict)
    epoch: dict[Key, list[float]] = field(default_factory=dict)
    startup: dict[Key, list[float]] = field(default_factory=dict)
    stop: dict[StopKey, list[float]] = field(default_factory=dict)


def _add(into: dict[Any, list[float]], key: Any, value: float | None) -> None:
    if value is not None and value >= 0:
        into.setdefault(key, []).append(value)


def _done_runs(db: sqlite3.Connection) -> list[tuple[Any, ...]]:
    """(run_id, config_json, wall_s, attempts, node, task, dataset) of the done runs (labels: first study)."""
    return db.execute(
        "SELECT r.run_id, r.config_json, r.wall_s, r.attempts, r.node, sr.task, sr.dataset FROM runs r "
        "LEFT JOIN study_runs sr ON sr.run_id = r.run_id "
        "AND sr.study_id = (SELECT MIN(study_id) FROM study_runs WHERE run_id = r.run_id) "
        "WHERE r.status = 'done'"
    ).fetchall()


def _epoch_rows(db: sqlite3.Connection) -> dict[str, list[Epoch]]:
    out: dict[str, list[Epoch]] = {}
    rows = db.execute(
        "SELECT e.run_id, e.epoch, e.train_s, e.eval_s, e.logged_at FROM epochs e "
        "JOIN runs r ON r.run_id = e.run_id WHERE r.status = 'done' ORDER BY e.run_id, e.epoch"
    )
    for run_id, epoch, train_s, eval_s, logged in rows:
        if _pos(epoch):
            out.setdefault(str(run_id), []).append((epoch, num(train_s), num(eval_s), num(logged)))
    return out


def _run_samples(s: _Samples, config: dict[str, Any], labels: tuple[Any, Any], rows: list[Epoch]) -> tuple[Key, float]:
    """Add one done run's per-epoch samples; returns its rate key and its median epoch rest."""
    train, ev = config.get("train") or {}, config.get("eval") or {}
    key = (str(config.get("algo")), str(config.get("obs_space")), _device(train.get("device")))
    task, dataset = labels
    per_epoch = _pos(train.get("steps_per_epoch"), 1) * _pos(train.get("batch_size"), 1)
    budget = _pos(ev.get("episodes")) * _pos(ev.get("horizon"))
    gaps: list[float] = []
    previous: float | None = None
    for _, train_s, eval_s, logged in rows:
        _add(s.sample, key, None if train_s is None else train_s / per_epoch)
        if eval_s is not None and budget and task is not None:
            _add(s.rollout, (*key, str(task)), eval_s / budget)
        if previous is not None and logged is not None and train_s is not None:
            gap = logged - previous - train_s - (eval_s or 0.0)
            if gap >= 0:
                gaps.append(gap)
        previous = logged
    s.epoch.setdefault(key, []).extend(gaps)
    if _pos(train.get("patience")) and task is not None:
        _add(s.stop, (key[0], key[1], str(task), str(dataset)), float(rows[-1][0]))
    return key, statistics.median(gaps) if gaps else 0.0


def _read_samples(path: Path, s: _Samples) -> tuple[int, str]:
    """Add the done runs of one database to `s`; returns (their number, a 'DB (N done runs)' line)."""
    with open_study_db(path) as db:
        runs = _done_runs(db)
        epochs = _epoch_rows(db)
    nodes: set[str] = set()
    counted = 0
    for run_id, config_json, wall_s, attempts, node, task, dataset in runs:
        rows = epochs.get(str(run_id), [])
        if not rows:
            continue
        counted += 1
        key, gap = _run_samples(s, _config(config_json), (task, dataset), rows)
        nodes.add(str(node or "?").rsplit(":", 1)[0])
        wall = num(wall_s)
        if wall is not None and attempts == 1:  # the wall time covers the whole run
            logged = sum((r[1] or 0.0) + (r[2] or 0.0) for r in rows)
            _add(s.startup, key, max(0.0, wall - logged - gap * (len(rows) - 1)))
    where = f", nodes {', '.join(sorted(nodes))}" if nodes else ""
    return counted, f"{path} ({runs_text(counted)} done{where})"


def _measure(paths: Iterable[Path], *, name_empty: bool) -> Rates:
    """Median rates over the done runs of the databases at `paths`, pooled."""
    s = _Samples()
    sources = []
    for path in paths:
        counted, line = _read_samples(path, s)
        if counted or name_empty:
            sources.append(line)

    def medians(d: dict[Any, list[float]]) -> dict[Any, float]:
        return {k: statistics.median(v) for k, v in d.items() if v}

    return Rates(medians(s.sample), medians(s.rollout), medians(s.epoch), medians(s.startup), medians(s.stop), sources)


def measure_rates(paths: Iterable[Path], own: Path | None = None) -> Rates:
    """Rates from the done runs of the `--rates` databases at `paths` (pooled) and of the study's own
    database `own` (read if it exists, named if it has done runs), whose rates win where it has them:
    they were measured on the machine and schedule the study runs on."""
    own_path = Path(own) if own is not None and has_runs(own) else None
    seen = {own_path.resolve()} if own_path else set()
    listed = []
    for path in map(Path, paths):
        if path.resolve() not in seen:
            seen.add(path.resolve())
            listed.append(path)
    rates = _measure(listed, name_empty=True)
    if own_path is None:
        return rates
    mine = _measure([own_path], name_empty=False)
    return Rates(
        {**rates.sample_s, **mine.sample_s},
        {**rates.rollout_s, **mine.rollout_s},
        {**rates.epoch_s, **mine.epoch_s},
        {**rates.startup_s, **mine.startup_s},
        {**rates.stop_epoch, **mine.stop_epoch},
        mine.sources + rates.sources,
    )


# ---------------------------------------------------------------------- planned runs


def evaluations(upto: int, every: int, num_epochs: int) -> int:
    """Evaluated epochs among 1..upto: every `every`-th, and the last epoch of the schedule."""
    if every <= 0:
        return 0
    return upto // every + (1 if upto == num_epochs and num_epochs % every else 0)


def earliest_stop(num_epochs: int, every: int, episodes: int, patience: int, min_epochs: int) -> int:
    """The first epoch early stopping may end a run at (`num_epochs` without early stopping)."""
    if patience <= 0 or every <= 0 or episodes <= 0:
        return num_epochs
    first = -(-max(min_epochs, 1) // every) * every
    return min(first, num_epochs)


@dataclass(frozen=True)
class RunCost:
    """One run's time: measured (done), expected (low to high, typical), or why there is none."""

    state: str
    """'done', 'to train', 'part done' (resumes after a logged epoch), 'failed' (kept), 'no rate'."""
    low_s: float | None = None
    high_s: float | None = None
    typical_s: float | None = None
    """Where early stopping typically ends such a run (measured); `high_s` for a fixed length."""
    borrowed: bool = False
    """The rollout rate is the algorithm's other tasks' (marked ~)."""
    combo: str = ""
    """'algo obs_space' (and the device when not the CPU): what a missing rate is missing for."""


TO_TRAIN = ("to train", "part done")


def combo_of(run: PlannedRun) -> str:
    device = _device(run.config.train.device)
    return f"{run.config.algo} {run.labels.obs_space}" + ("" if device == "cpu" else f" on {device}")


def expected(run: PlannedRun, rates: Rates, done_epochs: int = 0) -> RunCost:
    """The run's expected time from `done_epochs` on (0: from scratch); a range with early stopping."""
    cfg, t, ev = run.config, run.config.train, run.config.eval
    key = (cfg.algo, run.labels.obs_space, _device(t.device))
    sample = rates.sample_s.get(key)
    episodes = ev.episodes if ev.every_epochs else 0
    rollout, borrowed = rates.rollout(key, run.labels.task) if episodes else (0.0, False)
    if sample is None or rollout is None:
        return RunCost("no rate", combo=combo_of(run))
    per_epoch = t.steps_per_epoch * t.batch_size * sample + rates.epoch_s.get(key, 0.0)
    per_eval = episodes * ev.horizon * rollout

    def evaluated(epoch: int) -> int:
        return evaluations(epoch, ev.every_epochs if episodes else 0, t.num_epochs)

    def upto(end: int) -> float:
        end = max(end, done_epochs)
        evals = evaluated(end) - evaluated(done_epochs)
        return rates.startup_s.get(key, 0.0) + (end - done_epochs) * per_epoch + evals * per_eval

    low = earliest_stop(t.num_epochs, ev.every_epochs, episodes, t.patience, t.min_epochs)
    if done_epochs and low <= done_epochs and ev.every_epochs:  # the next evaluation may end it
        low = min(t.num_epochs, (done_epochs // ev.every_epochs + 1) * ev.every_epochs)
    typical: float | None = upto(t.num_epochs)
    if low < t.num_epochs:
        stop = rates.stop_epoch.get((cfg.algo, run.labels.obs_space, run.labels.task, run.labels.dataset))
        typical = None if stop is None else upto(min(t.num_epochs, max(low, round(stop))))
    state = "part done" if done_epochs else "to train"
    return RunCost(state, upto(low), upto(t.num_epochs), typical, borrowed, combo_of(run))


def _recorded(db_path: Path | None) -> dict[str, tuple[RunStatus, float | None]]:
    """Status and measured time (the wall time, or the logged epochs' where more) of every run in
    the study's own database; none if it does not exist."""
    if db_path is None or not has_runs(db_path):
        return {}
    with open_study_db(db_path) as db:
        rows = db.execute(
            "SELECT r.run_id, r.status, r.wall_s, SUM(COALESCE(e.train_s, 0) + COALESCE(e.eval_s, 0)) "
            "FROM runs r LEFT JOIN epochs e ON e.run_id = r.run_id GROUP BY r.run_id"
        ).fetchall()
    out = {}
    for run_id, status, wall_s, logged in rows:
        if status in {s.value for s in RunStatus}:
            times = [v for v in (num(wall_s), num(logged)) if v is not None]
            out[str(run_id)] = (RunStatus(status), max(times) if times else None)
    return out


def _logged_epochs(run: PlannedRun) -> int:
    """The last epoch the run's folder logged (a resumed run continues after it)."""
    from demolearn.train.run_folder import read_run

    return max((_pos(r.get("epoch")) for r in read_run(run.config.out_dir).epochs()), default=0)


def plan_costs(
    runs: Sequence[PlannedRun], rates: Rates, db_path: Path | None, *, retry_failed: bool = False
) -> list[RunCost]:
    """Each run's cost: measured if done, else what is left to train (a failed run only if retried)."""
    recorded = _recorded(db_path)
    out = []
    for run in runs:
        status, seconds = recorded.get(run.run_id, (RunStatus.PENDING, None))
        if status is RunStatus.DONE:
            out.append(RunCost("done", seconds, seconds, seconds, combo=combo_of(run)))
        elif status is RunStatus.FAILED and not retry_failed:
            out.append(RunCost("failed", combo=combo_of(run)))
        else:
            done = _logged_epochs(run) if status in (RunStatus.RUNNING, RunStatus.FAILED) else 0
            out.append(expected(run, rates, min(done, run.config.train.num_epochs - 1)))
    return out


def parallel_wall(durations: Sequence[float], workers: int) -> float:
    """Wall time of `durations` handed out in order to `workers` slots as they free up."""
    slots = [0.0] * max(1, workers)
    for d in durations:
        heapq.heappush(slots, heapq.heappop(slots) + d)
    return max(slots)


def default_workers(runs: Sequence[PlannedRun]) -> int:
    """Runs at once on this machine: its CPUs over the runs' torch threads (one run per core by default)."""
    threads = max([1, *(r.config.train.num_threads for r in runs)])
    return max(1, (os.cpu_count() or 1) // threads)


# ---------------------------------------------------------------------- text


def fmt_duration(seconds: float) -> str:
    if seconds < 60:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def fmt_range(low: float, high: float) -> str:
    a, b = fmt_duration(low), fmt_duration(high)
    if a == b:
        return a
    (na, ua), (_, ub) = a.split(), b.split()
    return f"{na}-{b}" if ua == ub else f"{a}-{b}"


def cost_cell(c: RunCost) -> str:
    """A run's column in `study show`: '2.1 h', '~1.2-9.8 h', '3.1 h [1.2-9.8 h]', 'done, 40 min'..."""
    if c.state == "done":
        return "done" if c.low_s is None else f"done, {fmt_duration(c.low_s)}"
    if c.state == "failed":
        return "failed (kept)"
    if c.low_s is None or c.high_s is None:
        return "no rate"
    text = fmt_range(c.low_s, c.high_s)
    if c.typical_s is not None and c.low_s != c.high_s:
        text = f"{fmt_duration(c.typical_s)} [{text}]"
    return ("~" if c.borrowed else "") + text + (" left" if c.state == "part done" else "")


def _total_line(todo: list[RunCost], workers: int | None) -> str:
    lo, hi = sum(c.low_s or 0.0 for c in todo), sum(c.high_s or 0.0 for c in todo)
    typical = None if any(c.typical_s is None for c in todo) else sum(c.typical_s or 0.0 for c in todo)
    text = f"expected: {fmt_duration(typical) if typical is not None else fmt_range(lo, hi)}"
    if lo != hi:
        text += f" (range {fmt_range(lo, hi)} with early stopping)" if typical is not None else " with early stopping"
    text += f" for {runs_text(len(todo))}"
    if workers is not None:

        def wall(which: str) -> float:
            return parallel_wall([getattr(c, which) or 0.0 for c in todo], workers)

        span = fmt_range(wall("low_s"), wall("high_s"))
        text += f" on {workers} parallel worker{'' if workers == 1 else 's'} ≈ " + (
            f"{fmt_duration(wall('typical_s'))} wall ({span})" if typical is not None and lo != hi else f"{span} wall"
        )
    return text


def summary_lines(costs: Sequence[RunCost], rates: Rates, workers: int | None) -> list[str]:
    """The estimate's total line, what it leaves out, and where its rates came from."""
    todo = [c for c in costs if c.state in TO_TRAIN]
    done = [c for c in costs if c.state == "done"]
    failed = sum(c.state == "failed" for c in costs)
    missing = [c for c in costs if c.state == "no rate"]
    lines = [_total_line(todo, workers) if todo else "expected: nothing to train" + (" with a rate" if missing else "")]
    if done:
        spent = sum(c.low_s or 0.0 for c in done)
        lines[0] += f"; {len(done)} done already ({fmt_duration(spent)} measured, not counted)"
    if failed:
        lines[0] += f"; {failed} failed, kept (not counted: --retry-failed reruns them)"
    if missing:
        combos = ", ".join(sorted({c.combo for c in missing}))
        lines.append(
            f"note: {runs_text(len(missing))} have no measured rate ({combos}), not counted above: "
            "train one first, or pass --rates DB (a study database with done runs of it)"
        )
    borrowed = sum(c.borrowed for c in todo)
    if borrowed:
        lines.append(
            f"note: ~ marks {runs_text(borrowed)} whose task has no measured rollout rate: "
            "timed with their algorithm's other tasks' rate per env step"
        )
    if rates.sources:
        lines.append(
            "rates from " + "; ".join(rates.sources) + ": the CPU is not recorded, so on another machine "
            "times scale with its speed"
        )
    else:
        lines.append("rates: none (no done runs in --db, and no --rates DB given)")
    return lines
