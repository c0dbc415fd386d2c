"""`demolearn report DB --out report.html`: one self-contained HTML file about a study.

Self-contained means it opens from disk with no network and no file beside it: figures are PNG
data URIs, small videos are base64 `<video>` sources, the style sheet is inline, and there is no
script. What it holds, all read from the results database (never from the run folders, which on
a cluster may be on other nodes; videos are the exception, embedded when this machine has them):

- the study's tables under the best and last criteria, the same cells as `study table`, with the
  paper's number beside ours wherever the paper reports that cell, and which paper table it is;
- the policy-selection comparison (`table:valid-full`): the success each criterion (lowest
  validation loss, last) loses against the best checkpoint, per cell and on average;
- how well the validation loss ranks checkpoints: per-run Spearman rho of -loss vs success;
- learning curves per group of seeds (`study.plots`);
- rollout videos of each run's selected checkpoints;
- every run's state and the node that trained it.
"""

from __future__ import annotations

import base64
import html
import os
import time
import urllib.parse
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from demolearn.fileio import atomic_write_text
from demolearn.study.analysis import (
    RankResult,
    RunCurve,
    SelectionLoss,
    mean_losses,
    rank_correlation,
    selection_losses,
    summarize_ranks,
)
from demolearn.study.convergence import CONVERGED_RULE
from demolearn.study.lessons import MARGIN, SATURATED, Lesson, lessons, side_text
from demolearn.study.outcome import Artifact
from demolearn.study.paper import PaperCell, paper_cell
from demolearn.study.plan import RunLabels
from demolearn.study.plots import learning_curves
from demolearn.study.spec import Criterion
from demolearn.study.status import RunStatus
from demolearn.study.store import ResultStore, RunRow
from demolearn.study.table import (
    ColKey,
    RowKey,
    StudyTable,
    build_table,
    col_key,
    col_label,
    footer,
    row_key,
)
from demolearn.train.run_folder import RunFiles

TABLE_CRITERIA = (Criterion.BEST, Criterion.LAST)
NAMES = {
    Criterion.BEST: "best checkpoint",
    Criterion.LOWEST_VALID_LOSS: "lowest validation loss",
    Criterion.LAST: "last checkpoint",
}
"""Criteria as the report's prose names them (the tables' short names are for narrow columns)."""
EMBED_VIDEO_BYTES = 2 * 1024 * 1024
"""Videos up to this size are embedded; larger ones are linked by path."""
EMBED_VIDEO_TOTAL = 32 * 1024 * 1024
"""Embedded videos in all: past it, further videos are linked, so a big study's report stays openable."""

STYLE = """
body { font-family: system-ui, sans-serif; margin: 24px; color: #222; max-width: 1400px; }
table { border-collapse: collapse; margin: 8px 0 4px; font-size: 13px; }
th, td { border: 1px solid #ccc; padding: 4px 8px; text-align: center; vertical-align: top; }
th { background: #f0f3f7; } td.row { text-align: left; font-weight: 600; }
.paper { color: #6a4c93; font-size: 11px; } .note { color: #555; font-size: 12px; }
.bad { color: #b00020; } figure { margin: 12px 0; } figure img { border: 1px solid #ddd; }
video { width: 256px; margin-right: 8px; } h2 { border-bottom: 2px solid #dde; padding-bottom: 4px; }
"""


@dataclass
class ReportData:
    """Everything the page shows, read from the database in one go."""

    study: str
    db_path: Path
    runs: list[RunRow]
    tables: dict[Criterion, StudyTable]
    curves: list[RunCurve]
    criteria: dict[str, dict[Criterion, tuple[int | None, float | None]]]
    artifacts: dict[str, list[Artifact]]
    lessons: list[Lesson]
    """Over the whole database (core, mh-quality and dataset-size, whichever it holds)."""
    page_dir: Path | None = None
    """The folder the page is written to: a linked video's href is relative to it (None: absolute)."""


def collect(store: ResultStore, study: str) -> ReportData:
    runs = store.runs(study)
    labels = [r.labels for r in runs]
    tables = {c: build_table(labels, {c: store.criterion_values(study, c)}) for c in Criterion}
    done = [r for r in runs if r.status is RunStatus.DONE]
    curves = [RunCurve.from_log(r.run_id, r.labels, store.epochs(r.run_id)) for r in done]
    return ReportData(
        study,
        store.path,
        runs,
        tables,
        curves,
        store.criteria(study),
        {r.run_id: store.artifact_files(r.run_id) for r in done},
        lessons(store),
    )


def _esc(value: object) -> str:
    return html.escape(str(value))


def _keys(labels: RunLabels, crit: Criterion) -> tuple[RowKey, ColKey]:
    return row_key(labels), col_key(labels, crit)


class _Sources:
    """Numbers the paper tables the report cites, in order of first use, for footnote marks."""

    def __init__(self) -> None:
        self.tables: dict[str, str] = {}

    def mark(self, cell: PaperCell) -> str:
        self.tables.setdefault(cell.table, cell.title)
        n = list(self.tables).index(cell.table) + 1
        return f'<sup title="{_esc(cell.table)}">[{n}]</sup>'

    def html(self) -> str:
        if not self.tables:
            return '<p class="note">The paper reports none of these cells.</p>'
        items = "".join(f"<li><code>{_esc(label)}</code>: {_esc(title)}</li>" for label, title in self.tables.items())
        return f'<p class="note">Paper numbers (mean ± std over 3 seeds) come from:</p><ol class="note">{items}</ol>'


def _study_table(table: StudyTable, sources: _Sources) -> str:
    head = "".join(f"<th>{_esc(table.col_labels[c])}</th>" for c in table.cols)
    body = []
    for r in table.rows:
        tds = []
        for c in table.cols:
            cell = table.cells.get((r, c))
            text = cell.text() if cell else "-"
            ref = paper_cell(r, c)
            paper = f'<br><span class="paper">paper {_esc(ref.stat.text())}{sources.mark(ref)}</span>' if ref else ""
            tds.append(f'<td><span class="ours">{_esc(text)}</span>{paper}</td>')
        body.append(f'<tr><td class="row">{_esc(table.row_labels[r])}</td>{"".join(tds)}</tr>')
    return (
        f'<table class="study"><tr><th>Algorithm</th>{head}</tr>{"".join(body)}</table>'
        f'<p class="note">{_esc(footer(table))}</p>'
    )


def _pct(x: float | None, signed: bool = False) -> str:
    if x is None:
        return "-"
    return f"{100 * x:+.1f}" if signed else f"{100 * x:.1f}"


def _selection(data: ReportData, sources: _Sources) -> str:
    cells_of = {r.run_id: _keys(r.labels, Criterion.BEST) for r in data.runs}
    rates = {rid: {c: v[1] for c, v in by.items()} for rid, by in data.criteria.items()}
    losses = selection_losses(rates, cells_of)
    if not losses:
        return '<p class="note">No finished run with rollouts yet.</p>'
    any_table = data.tables[Criterion.BEST]
    lvl, last = Criterion.LOWEST_VALID_LOSS, Criterion.LAST
    rows = []
    paper_gaps: dict[Criterion, list[float]] = {lvl: [], last: []}
    ours_matched: dict[Criterion, list[float]] = {lvl: [], last: []}
    for s in losses:
        col = (*s.col, Criterion.BEST)
        name = f"{any_table.row_labels.get(s.row, s.row[0])} / {col_label(col, show_obs=True, show_criterion=False)}"
        ref = {c: paper_cell(s.row, (*s.col, c)) for c in Criterion}
        paper_cells = []
        for crit in (lvl, last):
            best_ref, crit_ref = ref[Criterion.BEST], ref[crit]
            if best_ref and crit_ref:  # the paper reports both (its best is the same number in every table)
                gap = (best_ref.mean - crit_ref.mean) / 100
                paper_gaps[crit].append(gap)
                ours_matched[crit].append(s.loss.get(crit, 0.0))
                paper_cells.append(f"{_pct(gap)}{sources.mark(crit_ref)}")
            else:
                paper_cells.append("-")
        rows.append(_selection_row(name, s, paper_cells))
    summary = []
    for crit, (mean, worst) in mean_losses(losses).items():
        line = (
            f"<li>{_esc(NAMES[crit])}: loses {_pct(mean)} points of success on average "
            f"(at most {_pct(worst)}) over {len(losses)} cells"
        )
        if paper_gaps[crit]:
            k = len(paper_gaps[crit])
            line += (
                f"; on the {k} cells the paper reports, ours {_pct(sum(ours_matched[crit]) / k)} vs "
                f"the paper's {_pct(sum(paper_gaps[crit]) / k)}"
            )
        summary.append(line + "</li>")
    head = (
        "<tr><th>cell</th><th>seeds</th><th>best</th><th>lowest valid loss</th><th>last</th>"
        "<th>loss: lowest valid loss</th><th>loss: last</th><th>paper loss: lowest valid loss</th>"
        "<th>paper loss: last</th></tr>"
    )
    return (
        f'<ul>{"".join(summary)}</ul><table class="selection">{head}{"".join(rows)}</table>'
        '<p class="note">Success rate (%) of the checkpoint each criterion picks, mean over the seeds that '
        "have all three; loss = best - criterion in points, per run then averaged.</p>"
    )


def _selection_row(name: str, s: SelectionLoss, paper_cells: list[str]) -> str:
    lvl, last = Criterion.LOWEST_VALID_LOSS, Criterion.LAST
    tds = [
        _esc(name),
        str(s.n),
        _pct(s.success.get(Criterion.BEST)),
        _pct(s.success.get(lvl)),
        _pct(s.success.get(last)),
        _pct(s.loss.get(lvl)),
        _pct(s.loss.get(last)),
        *paper_cells,
    ]
    return "<tr>" + "".join(f"<td{' class=row' if i == 0 else ''}>{t}</td>" for i, t in enumerate(tds)) + "</tr>"


def _ranking(results: list[RankResult]) -> str:
    summary = summarize_ranks(results)
    if summary.n_defined == 0:
        head = (
            f"<p>No run has a defined rank correlation yet ({summary.n_runs} runs: each needs 3 or more "
            "evaluated epochs whose success rates are not all equal).</p>"
        )
    else:
        head = (
            f"<p>Spearman rho between -validation loss and rollout success over each run's evaluated epochs: "
            f"mean <b>{summary.mean_rho:+.2f}</b> over {summary.n_defined} runs, positive in "
            f"<b>{100 * (summary.share_positive or 0):.0f}%</b> of them; {summary.n_runs - summary.n_defined} "
            "runs undefined (under 3 evaluated epochs, or a constant success or loss).</p>"
        )
    rows = "".join(
        f"<tr><td>{_esc(r.run.run_id)}</td><td class=row>{_esc(r.run.labels.describe())}"
        f"</td><td>{r.n_epochs}</td><td>{'-' if r.rho is None else f'{r.rho:+.2f}'}</td></tr>"
        for r in results
    )
    return (
        f'{head}<details><summary>per run</summary><table class="ranking"><tr><th>run</th><th>labels</th>'
        f"<th>evaluated epochs</th><th>rho</th></tr>{rows}</table></details>"
    )


def _curves(curves: list[RunCurve]) -> str:
    groups: dict[tuple[tuple[str, Any], ...], list[RunCurve]] = {}
    for c in curves:
        groups.setdefault(c.group, []).append(c)
    if not groups:
        return '<p class="note">No finished run yet.</p>'
    out = []
    for runs in groups.values():
        title = runs[0].labels.describe().rsplit(" seed", 1)[0]  # the group: labels less the seed
        out.append(
            f'<figure><img class="curve" alt="{_esc(title)}" src="{learning_curves(runs, title)}">'
            f"<figcaption class=note>{_esc(title)}: {len(runs)} seeds (mean ± std)</figcaption></figure>"
        )
    return "".join(out)


def _link(path: Path, data: ReportData) -> tuple[str, str]:
    """(href, text) of a linked file: relative to the page and to the database, so that a page and a
    database moved together with their runs keep working and name no home folder."""
    root = data.db_path.resolve().parent
    shown = os.path.relpath(path, root) if path.is_relative_to(root) else str(path)
    if data.page_dir is None:
        return path.as_uri(), shown
    return urllib.parse.quote(os.path.relpath(path, data.page_dir.resolve())), shown


def _videos(data: ReportData, budget: int = EMBED_VIDEO_TOTAL) -> str:
    out = []
    for run in data.runs:
        videos = {Path(a.path).name: a for a in data.artifacts.get(run.run_id, []) if a.kind == "video"}
        items = []
        picked: dict[int, list[str]] = {}  # epoch -> the criteria that select it: one video each
        for crit, (epoch, rate) in sorted(
            data.criteria.get(run.run_id, {}).items(), key=lambda kv: list(Criterion).index(kv[0])
        ):
            if epoch is not None:
                picked.setdefault(epoch, []).append(f"{NAMES[crit]} ({_pct(rate)}%)")
        for epoch, names in picked.items():
            art = videos.get(RunFiles.video(epoch))
            if art is None:
                continue
            caption = f"epoch {epoch}: {', '.join(names)}"
            path = Path(art.path)
            if not path.is_absolute():  # a row of an older or hand-made database: relative to the database
                path = data.db_path.resolve().parent / path
            size = path.stat().st_size if path.is_file() else None
            if size is not None and size <= EMBED_VIDEO_BYTES and size <= budget:
                budget -= size
                src = "data:video/mp4;base64," + base64.b64encode(path.read_bytes()).decode("ascii")
                items.append(
                    f'<figure><video controls muted src="{src}"></video><figcaption class=note>'
                    f"{_esc(caption)}</figcaption></figure>"
                )
            else:
                recorded = "" if art.bytes is None else f"{art.bytes / 1e6:.1f} MB, "
                why = f"{recorded}not on this machine" if size is None else f"{size / 1e6:.1f} MB, not embedded"
                href, shown = _link(path, data)
                items.append(f'<p class=note>{_esc(caption)}: <a href="{_esc(href)}">{_esc(shown)}</a> ({why})</p>')
        if items:
            out.append(
                f"<h4>{_esc(run.labels.describe())} <code>{_esc(run.run_id)}</code></h4>"
                f'<div style="display:flex;flex-wrap:wrap">{"".join(items)}</div>'
            )
    return "".join(out) or '<p class="note">No run recorded rollout videos (eval.video_episodes = 0).</p>'


def _lessons(items: list[Lesson]) -> str:
    if not items:
        return '<p class="note">No lesson studies in this database.</p>'
    parts = []
    for lesson in items:
        rows = "".join(
            f'<tr><td class="row">{_esc(r.context)}</td><td>{_esc(side_text(r.high))}</td>'
            f"<td>{_esc(side_text(r.low))}</td></tr>"
            for r in lesson.rows
        )
        table = (
            f"<table><tr><th>cell</th><th>higher, per the lesson</th><th>lower</th></tr>{rows}</table>" if rows else ""
        )
        parts.append(f'<p class="lesson"><b>{_esc(lesson.sentence())}</b></p>{table}')
    rule = (
        f'<p class="note">Verdicts are read off the numbers: low-dim runs, best checkpoint; '
        f"reproduced = at least {100 * MARGIN:.0f} points higher on average over the cells where not both "
        f"sides reach {100 * SATURATED:.0f}%, and never {100 * MARGIN:.0f} points lower "
        f"(<code>demolearn/study/lessons.py</code>). {_esc(CONVERGED_RULE)}</p>"
    )
    return "".join(parts) + rule


def _runs(runs: list[RunRow]) -> str:
    rows = []
    for r in runs:
        err = f'<span class="bad">{_esc(r.error)}</span>' if r.error else ""
        wall = "-" if r.wall_s is None else f"{r.wall_s:.0f} s"
        rows.append(
            f"<tr><td>{_esc(r.run_id)}</td><td class=row>{_esc(r.labels.describe())}</td>"
            f"<td>{_esc(r.status)}</td><td>{_esc(r.node or '-')}</td><td>{_esc(r.attempts)}</td><td>{wall}</td>"
            f"<td>{_pct(r.best_success_rate)}</td><td>{err}</td></tr>"
        )
    return (
        "<details><summary>all runs</summary><table class=runs><tr><th>run</th><th>labels</th><th>status</th>"
        "<th>node</th><th>tries</th><th>wall</th><th>best %</th><th>error</th></tr>"
        f"{''.join(rows)}</table></details>"
    )


def render_html(data: ReportData, video_budget: int = EMBED_VIDEO_TOTAL) -> str:
    """The whole page; at most `video_budget` bytes of video embedded (0: every video linked by path)."""
    sources = _Sources()
    counts = {s: sum(r.status is s for r in data.runs) for s in RunStatus}
    tables = "".join(
        f"<h3>Criterion: {_esc(NAMES[c])}</h3>{_study_table(data.tables[c], sources)}" for c in TABLE_CRITERIA
    )
    selection = _selection(data, sources)  # before the sources list: it cites the selection table too
    sections = [
        ("Results", tables + sources.html()),
        ("Policy selection: what each criterion loses against the best checkpoint", selection),
        ("Do offline signals rank checkpoints?", _ranking([rank_correlation(c) for c in data.curves])),
        ("Learning curves", _curves(data.curves)),
        ("Rollout videos of the selected checkpoints", _videos(data, video_budget)),
        ("The paper's lessons on this database", _lessons(data.lessons)),
        ("Runs", _runs(data.runs)),
    ]
    body = "".join(f"<section><h2>{_esc(title)}</h2>{content}</section>" for title, content in sections)
    status = ", ".join(f"{n} {s}" for s, n in counts.items())
    return (
        f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>study {_esc(data.study)}</title>'
        f"<style>{STYLE}</style></head><body><h1>Study <code>{_esc(data.study)}</code></h1>"
        f'<p class="note">{len(data.runs)} runs: {status}. Database <code>{_esc(data.db_path)}</code>, '
        f"report written {time.strftime('%Y-%m-%d %H:%M')}.</p>{body}</body></html>\n"
    )


def write_report(db_path: Path, out: Path, study: str | None = None, video_budget: int = EMBED_VIDEO_TOTAL) -> Path:
    """Read the database, write the HTML report atomically, return its path."""
    with ResultStore(Path(db_path), readonly=True) as store:
        data = collect(store, store.resolve_study(study))
    data.page_dir = Path(out).parent
    atomic_write_text(Path(out), render_html(data, video_budget))
    return Path(out)
