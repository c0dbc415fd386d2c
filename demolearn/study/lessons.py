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
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from demolearn.study.analysis import RunCurve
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


@dataclass(frozen=True)
class Side:
    """One side of a comparison in one cell: ours and the paper's (either may be missing)."""

    name: str
    ours: Stat | None
    paper: Stat | None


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

    def sentence(self) -> str:
        if self.mean_gap is None:
            ours = "no informative cell" if self.verdict == "saturated" else "no finished runs"
        else:
            ours = f"{100 * self.mean_gap:+.1f} points on average over {self._informative()} informative cell(s)"
        paper = "" if self.paper_gap is None else f" (paper {100 * self.paper_gap:+.1f})"
        note = f" {self.note}" if self.note else ""
        return f"{self.key} ({self.claim}): {self.verdict}: {ours}{paper}.{note}"

    def _informative(self) -> int:
        return sum(1 for r in self.rows if _informative(r))


def _informative(row: Row) -> bool:
    h, lo = row.high.ours, row.low.ours
    return h is not None and lo is not None and not (h.mean >= SATURATED and lo.mean >= SATURATED)


def _mean(cell: Stat | None) -> float:
    assert cell is not None, "only cells with a value reach here"
    return cell.mean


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


def _cells(store: ResultStore, study: str) -> dict[CellKey, Stat]:
    if study not in store.studies():
        return {}
    grouped: dict[CellKey, list[float]] = {}
    for labels, rate in store.criterion_values(study, Criterion.BEST):
        if rate is None or labels.obs_space != "low_dim" or labels.variant != "default" or labels.grid:
            continue
        grouped.setdefault((labels.algo, labels.task, labels.dataset, labels.subset), []).append(rate)
    return {k: Stat.of(v) for k, v in grouped.items()}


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
    cells: dict[CellKey, Stat],
    algos: Sequence[str],
    task: str,
    dataset: str,
    subset: str = "",
    source: Callable[..., Stat | None] | None = None,
) -> tuple[str, Stat | None]:
    """The algorithm with the highest mean among `algos` in one cell (ours, or the paper's with `source`)."""
    found = [(a, source(a, task, dataset, subset) if source else cells.get((a, task, dataset, subset))) for a in algos]
    present = [(a, c) for a, c in found if c is not None]
    if not present:
        return "/".join(algo_title(a) for a in algos), None
    a, c = max(present, key=lambda ac: ac[1].mean)
    return algo_title(a), c


def _ctx(task: str, dataset: str, subset: str = "") -> str:
    return f"{task_title(task)} ({dataset.upper()}{', ' + subset if subset else ''})"


def _pair(
    cells: dict[CellKey, Stat],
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
        Side(algo_title(hi), cells.get((hi, task, dataset, hs)), _paper(hi, task, dataset, hs)),
        Side(algo_title(lo), cells.get((lo, task, dataset, subset)), _paper(lo, task, dataset, subset)),
    )


def _against_best_of(
    lesson: Lesson, cells: dict[CellKey, Stat], high: str, rivals: tuple[str, str], where: Sequence[tuple[str, str]]
) -> Lesson:
    """Rows of `high` against the better of `rivals` per cell (ours and the paper's picked separately)."""
    label = "/".join(algo_title(a) for a in rivals)
    for t, d in where:
        name, ours = _best_of(cells, rivals, t, d)
        pname, paper = _best_of(cells, rivals, t, d, source=_paper)
        lesson.rows.append(
            Row(
                _ctx(t, d),
                Side(algo_title(high), cells.get((high, t, d, "")), _paper(high, t, d)),
                Side(f"best of {label} ({name}; paper {pname})", ours, paper),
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
    return out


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


def rising_note(store: ResultStore, study: str, algos: Sequence[str] = (), datasets: Sequence[str] = ()) -> str:
    """Runs still learning when their schedule ended: the last evaluation is their best and beats the one before.

    A lesson judged on such runs compares points on rising curves, not what the learners reach;
    the count per cell says where a longer schedule could change the verdict. Read from the
    logged evaluations; runs with fewer than two are skipped.
    """
    if study not in store.studies():
        return ""
    counts: dict[str, list[int]] = {}
    for run in store.runs(study):
        lab = run.labels
        if (
            run.status is not RunStatus.DONE
            or lab.obs_space != "low_dim"
            or (algos and lab.algo not in algos)
            or (datasets and lab.dataset not in datasets)
        ):
            continue
        rising = RunCurve.from_log(run.run_id, lab, store.epochs(run.run_id)).still_rising
        if rising is None:
            continue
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


def _selection_lesson(store: ResultStore) -> Lesson:
    """L3 from core's runs: the success the lowest-validation-loss checkpoint loses against the best."""
    lesson = Lesson("L3", "validation loss is a poor selector: the best checkpoint above the lowest-loss one")
    paper_rows = [
        (_paper(a, t, "ph"), _paper(a, t, "ph", criterion=Criterion.LOWEST_VALID_LOSS))
        for a in ("bc", "bc_rnn")
        for t in ("square", "transport")
    ]
    paper_gaps = [b.mean - lo.mean for b, lo in paper_rows if b is not None and lo is not None]
    if "core" not in store.studies():
        lesson.paper_gap = sum(paper_gaps) / len(paper_gaps)
        return lesson
    crit = store.criteria("core")
    labels = {r.run_id: r.labels for r in store.runs("core")}
    grouped: dict[tuple[str, str, str], tuple[list[float], list[float]]] = {}
    for run_id, by in crit.items():
        lab = labels[run_id]
        best, low = by.get(Criterion.BEST, (None, None))[1], by.get(Criterion.LOWEST_VALID_LOSS, (None, None))[1]
        if best is None or low is None or lab.obs_space != "low_dim":
            continue
        g = grouped.setdefault((lab.algo, lab.task, lab.dataset), ([], []))
        g[0].append(best)
        g[1].append(low)
    for (algo, task, dataset), (bests, lows) in sorted(grouped.items()):
        lesson.rows.append(
            Row(
                f"{algo_title(algo)} {_ctx(task, dataset)}",
                Side("best", Stat.of(bests), _paper(algo, task, dataset)),
                Side(
                    "lowest valid loss",
                    Stat.of(lows),
                    _paper(algo, task, dataset, criterion=Criterion.LOWEST_VALID_LOSS),
                ),
            )
        )
    judge(lesson)
    lesson.paper_gap = sum(paper_gaps) / len(paper_gaps)  # the paper's cells are not ours (Lift, Can)
    if lesson.rows:
        lesson.note = (
            "The paper's gap is over Square and Transport PH (table valid-full), where checkpoints "
            "differ most; ours is over the quick profile's three evaluated checkpoints."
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
        f"and never {100 * MARGIN:.0f} points lower; (n) = seeds when not 3."
    )
    return "\n".join(lines) + "\n" + rule + "\n"
