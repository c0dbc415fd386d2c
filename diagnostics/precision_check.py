"""Equal success at lower precision: BC-RNN quick runs in fp32 and bf16, same seeds, side by side.

    python -m diagnostics.precision_check --dataset lift=LIFT_PH.hdf5 --dataset can=CAN_PH.hdf5 \
        --out ~/runs/precision [--seeds 0,1,2] [--precisions fp32,bf16] [--parallel 2] [--algo bc_rnn] \
        [--episodes 20] [--set KEY=VALUE ...]

A fast path that changes numerics (bf16 autocast) may be the default only if it reaches the
success of the fp32 path. Each (task, precision, seed) is one `demolearn train --profile quick`
run (one torch thread each, `--parallel` at a time); finished runs (a `summary.json`) are kept,
so an interrupted check resumes. Prints best / last success, mean ± std over seeds, per task and
precision, and the training steps/s of each. `--set` is passed on to every run's `demolearn train`.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

from demolearn.train.run_folder import read_run


def _runs(datasets: dict[str, str], precisions: list[str], seeds: list[int], out: Path) -> list[dict[str, object]]:
    return [
        {"task": t, "dataset": d, "precision": p, "seed": s, "dir": out / f"{t}_{p}_s{s}"}
        for t, d in datasets.items()
        for p in precisions
        for s in seeds
    ]


def _command(run: dict[str, object], algo: str, episodes: int, overrides: list[str]) -> list[str]:
    return [
        sys.executable,
        "-m",
        "demolearn.cli",
        "train",
        "--algo",
        algo,
        "--dataset",
        str(run["dataset"]),
        "--seed",
        str(run["seed"]),
        "--out",
        str(run["dir"]),
        "--profile",
        "quick",
        "--quiet",
        "--set",
        "train.num_threads=1",
        "--set",
        f"train.precision={run['precision']}",
        "--set",
        f"eval.episodes={episodes}",
    ] + [a for kv in overrides for a in ("--set", kv)]


def _mean_std(values: list[float]) -> str:
    if not values:
        return "-"
    std = statistics.pstdev(values) if len(values) > 1 else 0.0
    return f"{100 * statistics.mean(values):.1f} ± {100 * std:.1f} ({len(values)})"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", action="append", required=True, metavar="TASK=FILE")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--precisions", default="fp32,bf16")
    ap.add_argument("--parallel", type=int, default=2)
    ap.add_argument("--algo", default="bc_rnn")
    ap.add_argument("--episodes", type=int, default=20, help="rollouts per evaluation (the quick profile's 20)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="passed on to every run")
    args = ap.parse_args(argv)
    datasets = dict(item.split("=", 1) for item in args.dataset)
    runs = _runs(datasets, args.precisions.split(","), [int(s) for s in args.seeds.split(",")], args.out)
    todo = [r for r in runs if not read_run(str(r["dir"])).finished]
    print(f"{len(runs)} runs, {len(runs) - len(todo)} already done", flush=True)
    active: list[tuple[dict[str, object], subprocess.Popen[bytes], float]] = []
    while todo or active:
        while todo and len(active) < args.parallel:
            run = todo.pop(0)
            Path(str(run["dir"])).parent.mkdir(parents=True, exist_ok=True)
            log = open(f"{run['dir']}.log", "wb")  # noqa: SIM115 - closed with the process
            proc = subprocess.Popen(
                _command(run, args.algo, args.episodes, args.set), stdout=log, stderr=subprocess.STDOUT
            )
            active.append((run, proc, time.time()))
        time.sleep(5)
        for item in list(active):
            run, proc, t0 = item
            if proc.poll() is not None:
                active.remove(item)
                status = "ok" if proc.returncode == 0 else f"FAILED (exit {proc.returncode}, see {run['dir']}.log)"
                print(
                    f"{run['task']} {run['precision']} seed {run['seed']}: {status} in {time.time() - t0:.0f} s",
                    flush=True,
                )
    print("| task | precision | best success (%) | last success (%) | train steps/s |")
    print("|---|---|---|---|---|")
    for task in datasets:
        for precision in args.precisions.split(","):
            summaries = [
                s
                for r in runs
                if r["task"] == task
                and r["precision"] == precision
                and (s := read_run(str(r["dir"])).summary()) is not None
            ]
            best = [s["best_success_rate"] for s in summaries if s.get("best_success_rate") is not None]
            last = [s["last_success_rate"] for s in summaries if s.get("last_success_rate") is not None]
            speed = [s["train_steps_per_s"] for s in summaries if s.get("train_steps_per_s")]
            print(
                f"| {task} | {precision} | {_mean_std(best)} | {_mean_std(last)} | "
                f"{statistics.mean(speed) if speed else float('nan'):.1f} |"
            )


if __name__ == "__main__":
    main()
