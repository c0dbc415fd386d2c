"""The paper's result tables from a study's runs: rows algorithms, columns task x dataset.

Columns are task x dataset type (and subset), x observation space when the study has more than
one, x selection criterion when more than one is asked for. Rows are algorithms, with the
variant / grid point appended when the study has several. A cell is `mean ± std` of the success
rate in percent over the seeds, with the seed count in parentheses when it is not 3.

The std is the **population** std (ddof=0, numpy's default). The paper does not say, but its
numbers are population stds: with 50 rollouts a success rate is a multiple of 2%, and e.g.
CQL Square (MH) `0.7 ± 0.9` can only be seeds (0, 0, 2)%, whose population std is 0.94 and
sample std 1.15. Using the same convention keeps our cells comparable with the paper's.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import Enum

from demolearn.algos.titles import ALGO_TITLES
from demolearn.envs.tasks import TASKS
from demolearn.study.plan import RunLabels
from demolearn.study.spec import Criterion

CRITERION_NAMES = {Criterion.BEST: "best", Criterion.LOWEST_VALID_LOSS: "valid", Criterion.LAST: "last"}
EXPECTED_SEEDS = 3
"""The paper's seed count: cells with another count show it."""


class TableFormat(str, Enum):
    MD = "md"
    CSV = "csv"
    LATEX = "latex"


@dataclass(frozen=True)
class Stat:
    """A cell's summary: mean and std of success rates (fractions) over n seeds.

    The one statistic of the study layer: our table cells, the lessons' cells and the paper's
    numbers (`PaperCell.stat`) are all a `Stat`.
    """

    mean: float
    std: float
    n: int

    @classmethod
    def of(cls, values: Sequence[float]) -> Stat:
        """Mean and population std (ddof=0, as the paper's) of per-seed success rates."""
        m = sum(values) / len(values)
        return cls(m, math.sqrt(sum((v - m) ** 2 for v in values) / len(values)), len(values))

    def text(self, pm: str = " ± ") -> str:
        body = f"{100 * self.mean:.1f}{pm}{100 * self.std:.1f}"
        return body if self.n == EXPECTED_SEEDS else f"{body} ({self.n})"


def task_title(task: str) -> str:
    """A task's display name (`Tool Hang`), or its name when demolearn does not know it."""
    spec = TASKS.get(task)
    return spec.title if spec else task


def algo_title(algo: str) -> str:
    """An algorithm's display name (`BC-RNN`), or its name when demolearn does not know it."""
    return ALGO_TITLES.get(algo, algo)


RowKey = tuple[str, str, str]
"""(algo, variant, grid)."""
ColKey = tuple[str, str, str, str, Criterion]
"""(task, dataset, subset, obs_space, criterion)."""


@dataclass
class StudyTable:
    """Cells keyed by row and column, with their display labels."""

    rows: list[RowKey]
    cols: list[ColKey]
    cells: dict[tuple[RowKey, ColKey], Stat]
    row_labels: dict[RowKey, str]
    col_labels: dict[ColKey, str]
    criteria: tuple[Criterion, ...]


def _subset_name(subset: str) -> str:
    if subset.endswith("_percent"):
        return subset.replace("_percent", "%")
    return "-".join(p.capitalize() for p in subset.split("_"))


def col_label(key: ColKey, *, show_obs: bool, show_criterion: bool) -> str:
    task, dataset, subset, obs, crit = key
    name = task_title(task) + (f"-{_subset_name(subset)}" if subset else "")
    inner = dataset.upper() + (", " + ("ld" if obs == "low_dim" else "im") if show_obs else "")
    return f"{name} ({inner})" + (f" {CRITERION_NAMES[crit]}" if show_criterion else "")


def row_label(key: RowKey, *, show_variant: bool, show_grid: bool) -> str:
    algo, variant, grid = key
    parts = [algo_title(algo)]
    if show_variant:
        parts.append(variant)
    if show_grid and grid:
        parts.append(grid)
    return " ".join(parts)


def row_key(labels: RunLabels) -> RowKey:
    return labels.algo, labels.variant, labels.grid


def col_key(labels: RunLabels, criterion: Criterion) -> ColKey:
    return labels.task, labels.dataset, labels.subset, labels.obs_space, criterion


def build_table(
    labels: list[RunLabels],
    values: dict[Criterion, list[tuple[RunLabels, float | None]]],
) -> StudyTable:
    """Aggregate per-seed success rates into cells.

    `labels` are all the study's runs (done or not), so every planned row and column shows up
    in plan order; `values` are the done runs' success rates per criterion (None, e.g. a run
    without rollouts, counts as no value).
    """
    criteria = tuple(values)
    rows: dict[RowKey, None] = {}
    cols: dict[ColKey, None] = {}
    for lab in labels:
        rows[row_key(lab)] = None
        for crit in criteria:
            cols[col_key(lab, crit)] = None
    collected: dict[tuple[RowKey, ColKey], list[float]] = {}
    for crit, pairs in values.items():
        for lab, rate in pairs:
            if rate is None:
                continue
            collected.setdefault((row_key(lab), col_key(lab, crit)), []).append(float(rate))
    show_obs = len({c[3] for c in cols}) > 1
    show_variant = len({r[1] for r in rows}) > 1
    show_grid = len({r[2] for r in rows}) > 1
    return StudyTable(
        rows=list(rows),
        cols=list(cols),
        cells={k: Stat.of(v) for k, v in collected.items()},
        row_labels={r: row_label(r, show_variant=show_variant, show_grid=show_grid) for r in rows},
        col_labels={c: col_label(c, show_obs=show_obs, show_criterion=len(criteria) > 1) for c in cols},
        criteria=criteria,
    )


def footer(table: StudyTable) -> str:
    crit = ", ".join(c.value for c in table.criteria)
    return (
        f"Success rate (%) of the checkpoint chosen by: {crit}. Cells: mean ± population std (ddof=0, "
        f"the paper's convention) over seeds; (n) = number of seeds when not {EXPECTED_SEEDS}; "
        "- (empty in CSV) = no finished run."
    )


Paper = Callable[[RowKey, ColKey], Stat | None]
"""Looks up the paper's cell for a (row, column), or None."""


def _plain(cell: Stat | None, ref: Stat | None) -> str:
    text = cell.text() if cell else "-"
    return f"{text} [paper {ref.text()}]" if ref else text


def _csv_cell(cell: Stat | None, ref: Stat | None) -> str:
    return _plain(cell, ref) if cell or ref else ""


def _latex(cell: Stat | None, ref: Stat | None) -> str:
    def one(c: Stat) -> str:
        math_ = f"${100 * c.mean:.1f}\\pm{100 * c.std:.1f}$"
        return math_ if c.n == EXPECTED_SEEDS else f"{math_} ({c.n})"

    text = one(cell) if cell else "-"
    return f"{text} [{one(ref)}]" if ref else text


def _grid(
    table: StudyTable,
    paper: Paper | None,
    cell_text: Callable[[Stat | None, Stat | None], str],
) -> list[list[str]]:
    return [
        [table.row_labels[r]] + [cell_text(table.cells.get((r, c)), paper(r, c) if paper else None) for c in table.cols]
        for r in table.rows
    ]


def _latex_escape(text: str) -> str:
    return text.replace("\\", "\\textbackslash{}").replace("%", "\\%").replace("_", "\\_").replace("&", "\\&")


def render(table: StudyTable, fmt: TableFormat | str = TableFormat.MD, paper: Paper | None = None) -> str:
    """The table as Markdown, CSV or LaTeX (booktabs, like the paper's); `paper` adds its cells in brackets."""
    fmt = TableFormat(fmt)
    header = ["Algorithm"] + [table.col_labels[c] for c in table.cols]
    if fmt is TableFormat.MD:
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        lines += ["| " + " | ".join(row) + " |" for row in _grid(table, paper, _plain)]
        return "\n".join(lines) + f"\n\n{footer(table)}\n"
    if fmt is TableFormat.CSV:
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(header)
        writer.writerows(_grid(table, paper, _csv_cell))
        buf.write(f"# {footer(table)}\n")
        return buf.getvalue()
    lines = [
        "\\begin{tabular}{l" + "c" * len(table.cols) + "}",
        "\\toprule",
        " & ".join(f"\\textbf{{{_latex_escape(h)}}}" for h in header) + " \\\\",
        "\\midrule",
    ]
    lines += [" & ".join([_latex_escape(row[0]), *row[1:]]) + " \\\\" for row in _grid(table, paper, _latex)]
    note = _latex_escape(footer(table)).replace("±", "$\\pm$")
    lines += ["\\bottomrule", f"\\multicolumn{{{len(header)}}}{{l}}{{\\footnotesize {note}}} \\\\", "\\end{tabular}"]
    return "\n".join(lines) + "\n"
