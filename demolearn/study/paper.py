"""The paper's own numbers (`paper_results.toml`), looked up by the labels our runs carry.

Each number is named by (algo, task, dataset, subset, obs_space, variant, criterion), the same
labels `study.plan.RunLabels` gives a run, so a cell of our table finds the paper's cell
without a mapping table. A number reported in several tables (BC-RNN Square (PH) is in the
core, observation, hyperparameter, size and selection tables) is returned from the first
table listed in the file, the main-text table.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from demolearn.study.spec import Criterion
from demolearn.study.table import ColKey, RowKey, Stat

PAPER_RESULTS = Path(__file__).with_name("paper_results.toml")
KEY_FIELDS = ("algo", "task", "dataset", "subset", "obs_space", "variant", "criterion")
DEFAULTS = {"subset": "", "variant": "default", "criterion": Criterion.BEST.value}
PaperKey = tuple[str, str, str, str, str, str, str]


@dataclass(frozen=True)
class PaperCell:
    """One number of the paper: success rate mean and std in percent over 3 seeds."""

    mean: float
    std: float
    table: str
    """LaTeX label of the table it comes from (e.g. `table:core_low_dim_all`)."""
    title: str

    @property
    def stat(self) -> Stat:
        return Stat(self.mean / 100.0, self.std / 100.0, 3)


def _parse_cell(text: str) -> tuple[float, float] | None:
    if text.strip() == "-":
        return None
    mean, _, std = text.partition("±")
    return float(mean), float(std)


@lru_cache(maxsize=4)
def load_paper_results(path: Path = PAPER_RESULTS) -> dict[PaperKey, PaperCell]:
    """Every transcribed cell by its key (first table wins for a key reported twice)."""
    data = tomllib.loads(Path(path).read_text())
    out: dict[PaperKey, PaperCell] = {}
    for table in data["tables"]:
        for row in table["rows"]:
            if len(row["cells"]) != len(table["columns"]):
                raise ValueError(f"{path}: {table['label']} row {row} has {len(row['cells'])} cells")
            for col, text in zip(table["columns"], row["cells"], strict=True):
                value = _parse_cell(text)
                if value is None:
                    continue
                attrs = {**DEFAULTS, **table["fixed"], **{k: v for k, v in row.items() if k != "cells"}, **col}
                missing = [k for k in KEY_FIELDS if k not in attrs]
                if missing:
                    raise ValueError(f"{path}: {table['label']} cell lacks {missing}")
                key: PaperKey = tuple(str(attrs[k]) for k in KEY_FIELDS)  # type: ignore[assignment]
                out.setdefault(key, PaperCell(value[0], value[1], table["label"], table["title"]))
    return out


def paper_value(
    *,
    algo: str,
    task: str,
    dataset: str,
    obs_space: str = "low_dim",
    subset: str = "",
    variant: str = "default",
    criterion: Criterion | str = Criterion.BEST,
) -> PaperCell | None:
    """The paper's number for one cell, or None when the paper does not report it."""
    key = (algo, task, dataset, subset, obs_space, variant, Criterion(criterion).value)
    return load_paper_results().get(key)


def paper_cell(row: RowKey, col: ColKey) -> PaperCell | None:
    """The paper's cell for one of our table's (row, column) keys (None for a grid point: the paper has none)."""
    algo, variant, grid = row
    task, dataset, subset, obs_space, criterion = col
    if grid:
        return None
    return paper_value(
        algo=algo, task=task, dataset=dataset, obs_space=obs_space, subset=subset, variant=variant, criterion=criterion
    )


def paper_for_table(row: RowKey, col: ColKey) -> Stat | None:
    """`table.render`'s `paper` hook: `paper_cell` as a `Stat`."""
    cell = paper_cell(row, col)
    return cell.stat if cell else None
