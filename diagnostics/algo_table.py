"""Success and training throughput of each algorithm on one dataset (quick profile, one seed).

    python -m diagnostics.algo_table --dataset lift_ph.hdf5 --preset ph [--algos bc,bc_rnn,...]
        [--out-dir runs/algo_table] [--set key=value ...]

Each algorithm is one `demolearn.train.train(config)` run, exactly what `demolearn train --algo A
--dataset F --preset P --profile quick` does; the rollout horizon is the task's (appendix table).
Rows are appended to `<out-dir>/results.jsonl` as each run finishes (so an interrupted table keeps
what it has) and the markdown table is printed at the end.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from demolearn.algos.base import algo_names
from demolearn.configs import parse_overrides
from demolearn.train.config import resolve_config
from demolearn.train.loop import train
from demolearn.train.observations import dataset_facts

ALL = ("bc", "bc_rnn", "hbc", "bcq", "cql", "iris")


def row(summary: dict, algo: str, wall_s: float) -> str:
    def pct(v: float | None) -> str:
        return "-" if v is None else f"{v:.2f}"

    return (
        f"| {algo} | {pct(summary['best_success_rate'])} (ep {summary['best_epoch']}) "
        f"| {pct(summary['lowest_valid_loss_success_rate'])} | {pct(summary['last_success_rate'])} "
        f"| {summary['train_steps_per_s']:.1f} | {wall_s:.0f} |"
    )


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--preset", default="ph", choices=["ph", "mh", "mg"])
    ap.add_argument("--algos", default=",".join(ALL))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out-dir", default="runs/algo_table")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args(argv)
    task_name, _ = dataset_facts(Path(args.dataset))
    if task_name is None:
        raise SystemExit(f"{args.dataset}: no known task in data.attrs['env_args']; this table needs a simulated task")
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for algo in args.algos.split(","):
        if algo not in algo_names():
            raise SystemExit(f"unknown algorithm '{algo}': choose from {', '.join(algo_names())}")
        cfg = resolve_config(
            algo=algo,
            dataset=args.dataset,
            seed=args.seed,
            out_dir=str(out / algo),
            preset=args.preset,
            obs_space="low_dim",
            profile="quick",
            task=task_name,
            overrides=parse_overrides(args.set),
        )
        t0 = time.time()
        summary = train(cfg, show_progress=False).summary
        wall = time.time() - t0
        record = {"algo": algo, "dataset": args.dataset, "preset": args.preset, "wall_s": wall, **summary}
        with open(out / "results.jsonl", "a") as f:
            f.write(json.dumps(record) + "\n")
        rows.append(row(summary, algo, wall))
        print(rows[-1], flush=True)
    print(f"\n{args.dataset} ({args.preset}, quick profile, seed {args.seed})\n")
    print("| algo | best success | success at lowest valid loss | last success | train steps/s | wall s |")
    print("|---|---|---|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
