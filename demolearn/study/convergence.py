"""Whether a study's runs ended converged: the one rule (`run_converged`) behind the lessons' marking
of each verdict ("rests on 12/24 converged runs") and the count of runs still rising (`rising_note`).
A run's stop reason is read from the database (schema 3) or found again from its logged evaluations."""

from __future__ import annotations

from collections.abc import Sequence

from demolearn.study.analysis import RunCurve
from demolearn.study.status import RunStatus
from demolearn.study.store import ResultStore, RunRow
from demolearn.train.selection import early_stop

EARLY_STOPS = frozenset({"solved", "patience"})
"""The stop reasons of early stopping (`train.selection.stop_reason`): the run ended converged."""


def run_converged(stop_reason: str | None, curve: RunCurve) -> bool | None:
    """Whether a run ended converged: the one rule behind the verdicts' marking and `rising_note`.

    Converged when early stopping ended it ("solved": best success 100%; "patience": that many
    evaluations followed the best without beating it), or when its best evaluation is 100% (nothing
    left to rise to: what "solved" would have said); otherwise (a fixed schedule's "num_epochs", or
    no reason recorded) when it is not still rising at its end, i.e. its last evaluation is not its
    best above the one before (`RunCurve.still_rising`). None: no reason and under two evaluations.
    """
    if stop_reason in EARLY_STOPS:
        return True
    evals = [s for s in curve.success if s is not None]
    if evals and max(evals) >= 1.0:
        return True
    rising = curve.still_rising
    return None if rising is None else not rising


def stop_reason_of(store: ResultStore, run: RunRow, curve: RunCurve) -> str | None:
    """Why the run's training ended: as recorded (schema 3), else early stopping's rule re-applied to its
    logged evaluations under its registered `train.patience` (a row older than the column: the rule is a
    function of the evaluations alone, so it finds where the run stopped). None: unknown or no early stopping.
    """
    if run.stop_reason is not None:
        return run.stop_reason
    train = (store.config_of(run.run_id) or {}).get("train")
    patience, min_epochs = (train.get("patience"), train.get("min_epochs", 0)) if isinstance(train, dict) else (0, 0)
    if not isinstance(patience, int) or not isinstance(min_epochs, int) or patience <= 0 or not curve.epochs:
        return None
    success = {e: s for e, s in zip(curve.epochs, curve.success, strict=True) if s is not None}
    return early_stop(patience, min_epochs, success, curve.epochs[-1])


def run_convergence(store: ResultStore, study: str) -> dict[str, tuple[RunRow, bool | None]]:
    """run id -> (run, `run_converged`) for the study's done low-dim runs (none when it has no such study)."""
    if study not in store.studies():
        return {}
    out: dict[str, tuple[RunRow, bool | None]] = {}
    for run in store.runs(study):
        if run.status is not RunStatus.DONE or run.labels.obs_space != "low_dim":
            continue
        curve = RunCurve.from_log(run.run_id, run.labels, store.epochs(run.run_id))
        out[run.run_id] = (run, run_converged(stop_reason_of(store, run, curve), curve))
    return out


def rising_note(store: ResultStore, study: str, algos: Sequence[str] = (), datasets: Sequence[str] = ()) -> str:
    """Runs still learning when their schedule ended: not converged by `run_converged`, i.e. not stopped
    early and the last evaluation is their best (below 100%) and beats the one before.

    A lesson judged on such runs compares points on rising curves, not what the learners reach;
    the count per cell says where a longer schedule could change the verdict. Read from the
    logged evaluations; runs with fewer than two are skipped.
    """
    counts: dict[str, list[int]] = {}
    for run, converged in run_convergence(store, study).values():
        lab = run.labels
        if (algos and lab.algo not in algos) or (datasets and lab.dataset not in datasets) or converged is None:
            continue
        rising = not converged
        cell = f"{lab.algo} {lab.task} {lab.dataset}" + (f"/{lab.subset}" if lab.subset else "")
        count = counts.setdefault(cell, [0, 0])
        count[1] += 1
        count[0] += int(rising)
    cells = {cell: c for cell, c in counts.items() if c[0]}
    if not cells:
        return ""
    n, total = sum(c[0] for c in counts.values()), sum(c[1] for c in counts.values())
    return (
        f"Runs still rising at their last evaluation (best = last, above the one before): {n} of {total} "
        "(" + "; ".join(f"{cell} {c[0]} of {c[1]}" for cell, c in cells.items()) + ")."
    )


CONVERGED_RULE = (
    "'Rests on converged runs' = every run of the verdict's cells ended converged: stopped early "
    "(solved or patience), reached 100%, or not still rising (its last evaluation is not its best above the one before)."
)
