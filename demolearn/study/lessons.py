"""The paper's lessons (section 6), checked on a results database: ours beside the paper's, and a verdict.

Each lesson is a comparison between table cells the lesson's studies fill (`core`, `mh-quality`,
`dataset-size`), made on low-dim runs under the best-checkpoint criterion, with the paper's own
cells beside ours. A verdict is read off the numbers by one stated rule, never written by hand:

- a comparison "A above B" is **reproduced** when A's mean is at least `MARGIN` above B's on
  average over the informative cells and on no cell `MARGIN` below it; **reversed** when the
  average is `MARGIN` or more the other way; **within noise** otherwise;
- a cell where both sides reach `SATURATED` is not informative (every policy solves the task, so
  no ordering can show); with no informative cell the verdict is **saturated**;
- a lesson whose cells have no finished run is **not measured**.

`MARGIN` is 5 points: one rollout in 20 (the quick profile's evaluation) is 5 points, so smaller
differences are below what an evaluation can resolve. The verdict says what our data shows; why
it differs from the paper is for the reader (and `benchmarks/RESULTS.md`) to explain.

Each verdict says whether it rests on converged runs (`convergence.run_converged`): all the runs of the cells
it is read from ended converged, or how many of them did ("rests on 12/24 converged runs"). A
verdict on runs still rising compares points on learning curves, not what the learners reach.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from demolearn.study.convergence import CONVERGED_RULE, rising_note, run_convergence
from demolearn.study.paper import paper_value
from demolearn.study.spec import Criterion
from demolearn.study.status import RunStatus
from demolearn.study.store import ResultStore
from demolearn.study.table import Stat, algo_title, task_title

MARGIN = 0.05
SATURATED = 0.95
HUMAN = (("lift", "ph"), ("can", "ph"), ("lift", "mh"), ("can", "mh"))
MACHINE = (("lift", "mg"), ("can", "mg"))
PAPER_LOW_DIM_STEPS = 2000 * 100
"""The paper's low-dim schedule: 2000 epochs of 100 gradient steps."""
LESSON_STUDIES = ("core", "mh-quality", "dataset-size")


@dataclass(frozen=True)
class Basis:
    """How many of the runs a verdict is read from ended converged."""

    converged: int
    total: int
    unknown: int = 0
    """Runs with no early-stop reason and under two evaluations (counted as not converged)."""

    @property
    def all_converged(self) -> bool:
        return self.converged == self.total

    def text(self) -> str:
        if self.all_converged:
            return f"rests on converged runs only ({self.total}/{self.total})"
        few = f", {self.unknown} with too few evaluations to tell" if self.unknown else ""
        return f"rests on {self.converged}/{self.total} converged runs{few}"


@dataclass(frozen=True)
class Side:
    """One side of a comparison in one cell: ours and the paper's (either may be missing)."""

    name: str
    ours: Stat | None
    paper: Stat | None
    runs: tuple[str, ...] = ()
    """The run ids behind `ours`."""


@dataclass(frozen=True)
class Row:
    context: str
    high: Side
    """The side the lesson says is higher."""
    low: Side


@dataclass
class Lesson:
    key: str
    claim: str
    rows: list[Row] = field(default_factory=list)
    verdict: str = "not measured"
    mean_gap: float | None = None
    """Ours: mean of high - low over informative cells (fraction)."""
    paper_gap: float | None = None
    """The paper's: the same over the cells the paper reports."""
    note: str = ""
    basis: Basis | None = None
    """How many of the verdict's runs ended converged (None: not measured, or not marked)."""

    def sentence(self) -> str:
        if self.mean_gap is None:
            ours = "no informative cell" if self.verdict == "saturated" else "no finished runs"
        else:
            ours = f"{100 * self.mean_gap:+.1f} points on average over {self._informative()} informative cell(s)"
        paper = "" if self.paper_gap is None else f" (paper {100 * self.paper_gap:+.1f})"
        note = f" {self.note}" if self.note else ""
        basis = f", {self.basis.text()}" if self.basis else ""
        return f"{self.key} ({self.claim}): {self.verdict}{basis}: {ours}{paper}.{note}"

    def _informative(self) -> int:
        return sum(1 for r in self.rows if _informative(r))


def _informative(row: Row) -> bool:
    h, lo = row.high.ours, row.low.ours
    return h is not None and lo is not None and not (h.mean >= SATURATED and lo.mean >= SATURATED)


def _mean(cell: Stat | None) -> float:
    assert cell is not None, "only cells with a value reach here"
    return cell.mean


def verdict_rows(lesson: Lesson) -> list[Row]:
    """The rows a judged lesson's verdict is read from: its informative ones (all measured ones for
    "saturated", none for "not measured")."""
    measured = [r for r in lesson.rows if r.high.ours is not None and r.low.ours is not None]
    if lesson.verdict == "saturated":
        return measured
    return [] if lesson.verdict == "not measured" else [r for r in measured if _informative(r)]


def mark(lesson: Lesson, converged: dict[str, bool | None]) -> Lesson:
    """Fill the lesson's `basis` from its verdict's runs (`converged`: run id -> `run_converged`)."""
    runs = {run for r in verdict_rows(lesson) for run in (*r.high.runs, *r.low.runs)}
    if not runs:
        lesson.basis = None
        return lesson
    states = [converged.get(run) for run in runs]
    lesson.basis = Basis(sum(s is True for s in states), len(states), sum(s is None for s in states))
    return lesson


def judge(lesson: Lesson) -> Lesson:
    """Fill the lesson's verdict and gaps from its rows (the rule in the module docstring)."""
    measured = [r for r in lesson.rows if r.high.ours is not None and r.low.ours is not None]
    informative = [r for r in measured if _informative(r)]
    paper = [r for r in lesson.rows if r.high.paper is not None and r.low.paper is not None]
    if paper:
        lesson.paper_gap = sum(_mean(r.high.paper) - _mean(r.low.paper) for r in paper) / len(paper)
    if not measured:
        lesson.verdict = "not measured"
        return lesson
    if not informative:
        lesson.verdict = "saturated"
        return lesson
    gaps = [_mean(r.high.ours) - _mean(r.low.ours) for r in informative]
    lesson.mean_gap = sum(gaps) / len(gaps)
    if lesson.mean_gap >= MARGIN and min(gaps) > -MARGIN:
        lesson.verdict = "reproduced"
    elif lesson.mean_gap <= -MARGIN:
        lesson.verdict = "reversed"
    else:
        lesson.verdict = "within noise"
    return lesson


CellKey = tuple[str, str, str, str]
"""(algo, task, dataset, subset), low-dim, default variant."""


@dataclass(frozen=True)
class Cells:
    """A study's cells: each one's best-checkpoint statistic and the runs behind it."""

    stats: dict[CellKey, Stat] = field(default_factory=dict)
    runs: dict[CellKey, tuple[str, ...]] = field(default_factory=dict)

    def get(self, key: CellKey) -> Stat | None:
        return self.stats.get(key)

    def side(self, name: str, key: CellKey, paper: Stat | None) -> Side:
        return Side(name, self.stats.get(key), paper, self.runs.get(key, ()))


def _cells(store: ResultStore, study: str) -> Cells:
    """The study's done runs' best-checkpoint success per cell (`criterion_values` with run ids)."""
    if study not in store.studies():
        return Cells()
    grouped: dict[CellKey, list[tuple[str, float]]] = {}
    for run in store.runs(study):
        lab, rate = run.labels, run.best_success_rate
        if run.status is not RunStatus.DONE or rate is None:
            continue
        if lab.obs_space != "low_dim" or lab.variant != "default" or lab.grid:
            continue
        grouped.setdefault((lab.algo, lab.task, lab.dataset, lab.subset), []).append((run.run_id, rate))
    return Cells(
        {k: Stat.of([rate for _, rate in v]) for k, v in grouped.items()},
        {k: tuple(run for run, _ in v) for k, v in grouped.items()},
    )


def _paper(
    algo: str,
    task: str,
    dataset: str,
    subset: str = "",
    criterion: Criterion = Criterion.BEST,
) -> Stat | None:
    """The paper's low-dim cell, default variant."""
    cell = paper_value(algo=algo, task=task, dataset=dataset, subset=subset, criterion=criterion)
    return None if cell is None else cell.stat


def _best_of(
    cells: Cells,
    algos: Sequence[str],
    task: str,
    dataset: str,
    subset: str = "",
    source: Callable[..., Stat | None] | None = None,
) -> tuple[str, Stat | None, tuple[str, ...]]:
    """The algorithm with the highest mean among `algos` in one cell (ours, or the paper's with `source`),
    its cell, and the runs behind it (none for the paper's)."""
    found = [(a, source(a, task, dataset, subset) if source else cells.get((a, task, dataset, subset))) for a in algos]
    present = [(a, c) for a, c in found if c is not None]
    if not present:
        return "/".join(algo_title(a) for a in algos), None, ()
    a, c = max(present, key=lambda ac: ac[1].mean)
    return algo_title(a), c, () if source else cells.runs.get((a, task, dataset, subset), ())


def _ctx(task: str, dataset: str, subset: str = "") -> str:
    return f"{task_title(task)} ({dataset.upper()}{', ' + subset if subset else ''})"


def _pair(
    cells: Cells,
    hi: str,
    lo: str,
    task: str,
    dataset: str,
    subset: str = "",
    hi_subset: str | None = None,
) -> Row:
    hs = subset if hi_subset is None else hi_subset
    return Row(
        _ctx(task, dataset, subset if hi_subset is None else f"{hs or '100%'} vs {subset or '100%'}"),
        cells.side(algo_title(hi), (hi, task, dataset, hs), _paper(hi, task, dataset, hs)),
        cells.side(algo_title(lo), (lo, task, dataset, subset), _paper(lo, task, dataset, subset)),
    )


def _against_best_of(
    lesson: Lesson, cells: Cells, high: str, rivals: tuple[str, str], where: Sequence[tuple[str, str]]
) -> Lesson:
    """Rows of `high` against the better of `rivals` per cell (ours and the paper's picked separately)."""
    label = "/".join(algo_title(a) for a in rivals)
    for t, d in where:
        name, ours, runs = _best_of(cells, rivals, t, d)
        pname, paper, _ = _best_of(cells, rivals, t, d, source=_paper)
        lesson.rows.append(
            Row(
                _ctx(t, d),
                cells.side(algo_title(high), (high, t, d, ""), _paper(high, t, d)),
                Side(f"best of {label} ({name}; paper {pname})", ours, paper, runs),
            )
        )
    return lesson


def lessons(store: ResultStore) -> list[Lesson]:
    """Every lesson the database's studies bear on, judged."""
    core = _cells(store, "core")
    quality = _cells(store, "mh-quality")
    size = _cells(store, "dataset-size")
    out: list[Lesson] = []

    l1 = Lesson("L1", "history helps on human data: BC-RNN above BC on PH and MH")
    l1.rows = [_pair(core, "bc_rnn", "bc", t, d) for t, d in HUMAN]
    l1.note = rising_note(store, "core", ("bc", "bc_rnn"), ("ph", "mh"))
    out.append(judge(l1))

    reach = critic_reach_note(store)
    for lesson in (
        _against_best_of(
            Lesson("L2a", "batch RL is weak on human data: BC-RNN above the better of BCQ and CQL on PH and MH"),
            core,
            "bc_rnn",
            ("bcq", "cql"),
            HUMAN,
        ),
        _against_best_of(
            Lesson("L2b", "batch RL is strong on machine data: BCQ above the better of BC and BC-RNN on MG"),
            core,
            "bcq",
            ("bc", "bc_rnn"),
            MACHINE,
        ),
    ):
        lesson.note = reach
        out.append(judge(lesson))

    out.append(_selection_lesson(store))

    l5 = Lesson("L5", "more data helps: BC-RNN on 100% above 20% of PH and MH")
    for d in ("ph", "mh"):
        l5.rows.append(_pair(size, "bc_rnn", "bc_rnn", "can", d, "20_percent", hi_subset=""))
        l5.rows.append(_pair(size, "bc_rnn", "bc_rnn", "can", d, "20_percent", hi_subset="50_percent"))
    l5.note = rising_note(store, "dataset-size")
    out.append(judge(l5))

    mq = Lesson("MH-a", "operator quality: BC-RNN on the better operators' data above the worse ones'")
    mq.rows = [
        _pair(quality, "bc_rnn", "bc_rnn", "can", "mh", "worse", hi_subset="better"),
        _pair(quality, "bc_rnn", "bc_rnn", "can", "mh", "worse", hi_subset="okay"),
        _pair(quality, "bc_rnn", "bc_rnn", "can", "mh", "okay", hi_subset="better"),
    ]
    pace = pace_note(store)
    mq.note = " ".join(x for x in ("The paper finds this gap small for BC-RNN on Can (it is large for BC).", pace) if x)
    out.append(judge(mq))

    mw = Lesson("MH-b", "BC-RNN gains from 100 added worse demos: worse+X above X alone")
    mw.rows = [
        _pair(quality, "bc_rnn", "bc_rnn", "can", "mh", "okay", hi_subset="worse_okay"),
        _pair(quality, "bc_rnn", "bc_rnn", "can", "mh", "better", hi_subset="worse_better"),
    ]
    mw.note = " ".join(x for x in (pace, rising_note(store, "mh-quality")) if x)
    out.append(judge(mw))
    converged = {run: c for study in LESSON_STUDIES for run, (_, c) in run_convergence(store, study).items()}
    return [mark(lesson, converged) for lesson in out]


def pace_note(store: ResultStore, study: str = "mh-quality") -> str:
    """The pace of the study's policies: steps their best checkpoint's successful rollouts take.

    A policy that imitates slow demos can run out of the rollout horizon while still heading for
    success; beside the demos' lengths this tells whether it took on their pace. Read from the
    `eval/success_length` the training loop logs per evaluation (runs without it are skipped).
    """
    if study not in store.studies():
        return ""
    crit = store.criteria(study)
    paces: dict[str, list[float]] = {}
    horizons: set[int] = set()
    for run in store.runs(study):
        epoch = crit.get(run.run_id, {}).get(Criterion.BEST, (None, None))[0]
        if epoch is None or run.labels.obs_space != "low_dim":
            continue
        pace = next(
            (row.get("eval/success_length") for row in store.epochs(run.run_id) if row.get("epoch") == epoch), None
        )
        if pace is None:
            continue
        paces.setdefault(run.labels.subset or "all", []).append(float(pace))
        horizons.add(int((store.config_of(run.run_id) or {}).get("eval", {}).get("horizon", 0)))
    if not paces:
        return ""
    parts = [f"{subset} {sum(v) / len(v):.0f} ({len(v)} run{'s' if len(v) > 1 else ''})" for subset, v in paces.items()]
    return (
        "Steps the best checkpoint's successful rollouts take, mean over runs: "
        + "; ".join(parts)
        + f" (rollout horizon {', '.join(str(h) for h in sorted(horizons))})."
    )


def critic_reach_note(store: ResultStore) -> str:
    """How far back from the reward the `core` study's BCQ / CQL critics can have learned values.

    A one-step TD critic with Polyak targets backs the reward up about one transition per 1 / tau
    gradient steps, so a run of N steps reaches about N * tau transitions (`diagnostics/critic_reach.py`
    measures it on a run's checkpoints). Read from the finished runs' registered configs.
    """
    if "core" not in store.studies():
        return ""
    found: dict[tuple[str, str], tuple[float, float]] = {}
    for run in store.runs("core"):
        algo, dataset = run.labels.algo, run.labels.dataset
        if run.status is not RunStatus.DONE or algo not in ("bcq", "cql") or (algo, dataset) in found:
            continue
        cfg = store.config_of(run.run_id) or {}
        try:
            tau = float(cfg["algo_config"]["target_tau"])
            steps = int(cfg["train"]["num_epochs"]) * int(cfg["train"]["steps_per_epoch"])
        except (ValueError, KeyError, TypeError):
            continue
        found[(algo, dataset)] = (steps * tau, PAPER_LOW_DIM_STEPS * tau)
    if not found:
        return ""
    parts = [
        f"{algo_title(a)} {d.upper()} {ours:g} (paper's schedule {paper:g})"
        for (a, d), (ours, paper) in sorted(found.items())
    ]
    return (
        "Steps x target tau, the transitions a critic can back the reward up here: "
        + "; ".join(parts)
        + ". Below an episode's distance from its decisions to the reward, the critic ranks actions "
        "without signal there (docs/algorithms/bcq.md)."
    )


SELECTION_STUDIES = ("selection", "core")
"""Where L3's runs come from: the paper's selection study (Square, Transport) first, then core."""


def _evaluations(store: ResultStore, run_id: str) -> int:
    return sum(1 for e in store.epochs(run_id) if e.get("eval/success_rate") is not None)


def _selection_lesson(store: ResultStore) -> Lesson:
    """L3 from the selection and core studies' runs: the success the lowest-validation-loss
    checkpoint loses against the best (a run in both counts once)."""
    lesson = Lesson("L3", "validation loss is a poor selector: the best checkpoint above the lowest-loss one")
    paper_rows = [
        (_paper(a, t, "ph"), _paper(a, t, "ph", criterion=Criterion.LOWEST_VALID_LOSS))
        for a in ("bc", "bc_rnn")
        for t in ("square", "transport")
    ]
    paper_gaps = [b.mean - lo.mean for b, lo in paper_rows if b is not None and lo is not None]
    lesson.paper_gap = sum(paper_gaps) / len(paper_gaps)
    studies = [name for name in SELECTION_STUDIES if name in store.studies()]
    grouped: dict[tuple[str, str, str], tuple[list[float], list[float], list[str]]] = {}
    seen: set[str] = set()
    for study in studies:
        labels = {r.run_id: r.labels for r in store.runs(study)}
        for run_id, by in store.criteria(study).items():
            lab = labels[run_id]
            best, low = by.get(Criterion.BEST, (None, None))[1], by.get(Criterion.LOWEST_VALID_LOSS, (None, None))[1]
            if run_id in seen or best is None or low is None or lab.obs_space != "low_dim":
                continue
            seen.add(run_id)
            g = grouped.setdefault((lab.algo, lab.task, lab.dataset), ([], [], []))
            g[0].append(best)
            g[1].append(low)
            g[2].append(run_id)
    for (algo, task, dataset), (bests, lows, ids) in sorted(grouped.items()):
        lesson.rows.append(
            Row(
                f"{algo_title(algo)} {_ctx(task, dataset)}",
                Side("best", Stat.of(bests), _paper(algo, task, dataset), tuple(ids)),
                Side(
                    "lowest valid loss",
                    Stat.of(lows),
                    _paper(algo, task, dataset, criterion=Criterion.LOWEST_VALID_LOSS),
                    tuple(ids),
                ),
            )
        )
    if not studies:
        return lesson
    judge(lesson)
    if not lesson.rows:
        return lesson
    counts = sorted(_evaluations(store, run_id) for run_id in seen)
    tasks = sorted({task_title(t) for _, t, _ in grouped})
    lesson.note = (
        f"The paper's gap is over Square and Transport PH (table valid-full), where checkpoints differ most; "
        f"ours is over {', '.join(tasks)}, each run choosing among {counts[0]}-{counts[-1]} evaluated "
        f"checkpoints (median {counts[len(counts) // 2]})."
    )
    return lesson


def side_text(s: Side) -> str:
    ours = "-" if s.ours is None else s.ours.text()
    paper = "-" if s.paper is None else s.paper.text()
    return f"{s.name}: {ours} [paper {paper}]"


def render_markdown(items: Sequence[Lesson]) -> str:
    """The lessons as markdown: one sentence each, then its cells."""
    lines = []
    for lesson in items:
        lines.append(f"- **{lesson.sentence()}**")
        for r in lesson.rows:
            flag = "" if _informative(r) or r.high.ours is None or r.low.ours is None else " (saturated)"
            lines.append(f"  - {r.context}: {side_text(r.high)} vs {side_text(r.low)}{flag}")
    rule = (
        f"\nVerdicts: low-dim runs, best checkpoint; 'reproduced' = the lesson's side is >= "
        f"{100 * MARGIN:.0f} points higher on average over cells not saturated (both >= {100 * SATURATED:.0f}%) "
        f"and never {100 * MARGIN:.0f} points lower; (n) = seeds when not 3. {CONVERGED_RULE}"
    )
    return "\n".join(lines) + "\n" + rule + "\n"
