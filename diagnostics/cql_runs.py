"""CQL's runs in a study database, one row each: success per evaluated epoch and, at the last
logged epoch, what says whether the critic has settled (issue 13, part 2).

    python -m diagnostics.cql_runs ~/studies/lessons/study.sqlite [--study core]

Columns: success (%) at each evaluated epoch; at the last epoch the policy's entropy, the
Lagrange multiplier alpha', the CQL gap (logsumexp Q minus Q of the data's action, which alpha'
holds near its threshold) and the mean TD target; the run's wall time. Read-only.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from demolearn.errors import DemolearnError
from demolearn.study.store import ResultStore, RunStatus

DATASET_ORDER = ("mg", "ph", "mh")
COLUMNS = (
    ("entropy", "train/actor/entropy", 1),
    ("alpha'", "train/critic/alpha_prime", 2),
    ("CQL gap", "train/critic/cql_gap", 1),
    ("Q target", "train/critic/q_target", 1),
)


def cql_rows(store: ResultStore, study: str) -> list[str]:
    """Markdown table lines for the study's finished CQL runs, by dataset type, task, seed."""
    runs = [r for r in store.runs(study) if r.labels.algo == "cql" and r.status == RunStatus.DONE]
    runs.sort(
        key=lambda r: (
            DATASET_ORDER.index(r.labels.dataset) if r.labels.dataset in DATASET_ORDER else len(DATASET_ORDER),
            r.labels.task != "lift",
            r.labels.task,
            r.labels.seed,
        )
    )
    lines = [
        "| CQL | seed | success by epoch | " + " | ".join(c[0] for c in COLUMNS) + " | wall |",
        "|---|---|---|" + "---|" * len(COLUMNS) + "---|",
    ]
    for run in runs:
        epochs = store.epochs(run.run_id)
        evals = [e for e in epochs if "eval/success_rate" in e]
        curve = " / ".join(f"{100 * e['eval/success_rate']:.0f}" for e in evals) or "-"
        last = epochs[-1] if epochs else {}
        vals = [f"{last[key]:.{nd}f}" if key in last else "-" for _, key, nd in COLUMNS]
        name = f"{run.labels.task.capitalize()} {run.labels.dataset.upper()}"
        wall = f"{run.wall_s / 60:.1f} min" if run.wall_s else "-"
        lines.append(f"| {name} | {run.labels.seed} | {curve} | " + " | ".join(vals) + f" | {wall} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("db", type=Path)
    p.add_argument("--study", default="core")
    args = p.parse_args(argv)
    try:
        with ResultStore(args.db, readonly=True) as store:
            study = store.resolve_study(args.study)
            print("\n".join(cql_rows(store, study)))
    except DemolearnError as exc:
        print(f"cql_runs: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
