"""What the report says beyond the tables: selection losses and how offline signals rank checkpoints.

Two questions of the paper's policy-selection study (`table:valid-full`):

- **How much does a selection criterion cost?** Each run's success under a criterion (lowest
  validation loss, last) against its best checkpoint: `loss = best - criterion` in points of
  success rate, never negative, averaged over a cell's seeds like the tables' cells.
- **Does the validation loss rank checkpoints?** Per run, Spearman's rank correlation between
  `-valid_loss` and rollout success over the evaluated epochs. rho = 1 would make the lowest
  loss the best checkpoint; the paper's finding is that it is far from it. rho is undefined for
  fewer than 3 evaluated epochs or a constant series (every rollout failed, say): such runs are
  counted apart, not as 0.

Spearman is Pearson's correlation of the ranks, ties getting their average rank (scipy's
`spearmanr` default), written with numpy so scipy is not a dependency.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from demolearn.study.plan import RunLabels
from demolearn.study.spec import Criterion
from demolearn.study.table import ColKey, RowKey

MIN_RANK_EPOCHS = 3
"""Fewest evaluated epochs a rank correlation is computed over (2 points always give +-1)."""


@dataclass(frozen=True)
class RunCurve:
    """One done run's per-epoch signals and its labels."""

    run_id: str
    labels: RunLabels
    epochs: tuple[int, ...]
    train_loss: tuple[float | None, ...]
    valid_loss: tuple[float | None, ...]
    success: tuple[float | None, ...]
    """Rollout success rate (fraction) at evaluated epochs, None elsewhere."""

    @classmethod
    def from_log(cls, run_id: str, labels: RunLabels, rows: Sequence[dict[str, Any]]) -> RunCurve:
        """From `log.jsonl` rows (`store.epochs`)."""

        def num(value: Any) -> float | None:  # a crafted database may hold text anywhere
            return float(value) if isinstance(value, int | float) and not isinstance(value, bool) else None

        def col(key: str) -> tuple[float | None, ...]:
            return tuple(num(r.get(key)) for r in rows)

        return cls(
            run_id,
            labels,
            tuple(int(r["epoch"]) for r in rows),
            col("train/loss"),
            col("valid/loss"),
            col("eval/success_rate"),
        )

    @property
    def still_rising(self) -> bool | None:
        """Whether the last evaluation is the run's best and beats the one before (None: under two evaluations)."""
        evals = [s for s in self.success if s is not None]
        if len(evals) < 2:
            return None
        return evals[-1] > evals[-2] and evals[-1] >= max(evals)

    @property
    def group(self) -> tuple[tuple[str, Any], ...]:
        """Labels without the seed: the seeds of one group share a learning-curve plot."""
        return tuple((k, v) for k, v in self.labels.as_dict().items() if k != "seed")


def rankdata(x: np.ndarray) -> np.ndarray:
    """Ranks 1..n, ties sharing their average rank."""
    order = np.argsort(x, kind="mergesort")
    ranks = np.empty(len(x), dtype=np.float64)
    ranks[order] = np.arange(1, len(x) + 1)
    _, inverse, counts = np.unique(x, return_inverse=True, return_counts=True)
    return (np.bincount(inverse, weights=ranks) / counts)[inverse]


def spearman(x: Sequence[float], y: Sequence[float]) -> float | None:
    """Spearman's rho of two equal-length series; None when undefined (short or constant)."""
    if len(x) != len(y):
        raise ValueError(f"series of lengths {len(x)} and {len(y)}")
    if len(x) < MIN_RANK_EPOCHS:
        return None
    rx, ry = rankdata(np.asarray(x, dtype=np.float64)), rankdata(np.asarray(y, dtype=np.float64))
    rx, ry = rx - rx.mean(), ry - ry.mean()
    denom = math.sqrt(float(rx @ rx) * float(ry @ ry))
    return None if denom == 0.0 else float(rx @ ry) / denom


@dataclass(frozen=True)
class RankResult:
    """One run's rank correlation between -validation loss and success."""

    run: RunCurve
    n_epochs: int
    """Evaluated epochs that also have a validation loss."""
    rho: float | None


def rank_correlation(run: RunCurve) -> RankResult:
    pairs = [(-v, s) for v, s in zip(run.valid_loss, run.success, strict=True) if v is not None and s is not None]
    return RankResult(run, len(pairs), spearman([p[0] for p in pairs], [p[1] for p in pairs]))


@dataclass(frozen=True)
class RankSummary:
    """Rank correlations over a study's runs."""

    n_runs: int
    n_defined: int
    mean_rho: float | None
    share_positive: float | None
    """Among the runs with a defined rho."""


def summarize_ranks(results: Sequence[RankResult]) -> RankSummary:
    rhos = [r.rho for r in results if r.rho is not None]
    if not rhos:
        return RankSummary(len(results), 0, None, None)
    return RankSummary(len(results), len(rhos), sum(rhos) / len(rhos), sum(r > 0 for r in rhos) / len(rhos))


@dataclass(frozen=True)
class SelectionLoss:
    """One table cell (row x column, all criteria): success per criterion and the loss against best."""

    row: RowKey
    col: tuple[str, str, str, str]
    """(task, dataset, subset, obs_space)."""
    success: dict[Criterion, float]
    """Mean success (fraction) over the cell's runs that have a value under every criterion."""
    loss: dict[Criterion, float]
    """Mean of per-run `best - criterion` (fraction), for each criterion other than best."""
    n: int


def selection_losses(
    rates: dict[str, dict[Criterion, float | None]],
    cells: dict[str, tuple[RowKey, ColKey]],
) -> list[SelectionLoss]:
    """Per-cell selection losses.

    `rates` maps a run id to its success under each criterion; `cells` maps it to its table cell
    (row, column with any criterion). Only runs with a value under every criterion count, so
    each cell compares the criteria on the same seeds.
    """
    grouped: dict[tuple[RowKey, tuple[str, str, str, str]], list[dict[Criterion, float]]] = {}
    for run_id, by_crit in rates.items():
        if run_id not in cells or any(v is None for v in by_crit.values()) or Criterion.BEST not in by_crit:
            continue
        row, (task, dataset, subset, obs_space, _) = cells[run_id]
        grouped.setdefault((row, (task, dataset, subset, obs_space)), []).append(
            {c: float(v) for c, v in by_crit.items() if v is not None}
        )
    out = []
    for (row, cell), runs in grouped.items():
        crits = list(runs[0])
        success = {c: sum(r[c] for r in runs) / len(runs) for c in crits}
        loss: dict[Criterion, float] = {
            c: sum(r[Criterion.BEST] - r[c] for r in runs) / len(runs) for c in crits if c is not Criterion.BEST
        }
        out.append(SelectionLoss(row, cell, success, loss, len(runs)))
    return out


def mean_losses(cells: Sequence[SelectionLoss]) -> dict[Criterion, tuple[float, float]]:
    """(mean, max) loss over cells for each criterion other than best."""
    out: dict[Criterion, tuple[float, float]] = {}
    for crit in (Criterion.LOWEST_VALID_LOSS, Criterion.LAST):
        values = [c.loss[crit] for c in cells if crit in c.loss]
        if values:
            out[crit] = (sum(values) / len(values), max(values))
    return out
