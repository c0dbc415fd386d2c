"""demolearn vs robomimic 0.3.0 training throughput, back to back on one file.

    python benchmarks/compare_robomimic.py --dataset FILE [--algos bc,bc_rnn] [--precision fp32|bf16|default]

For each algorithm, runs `benchmarks/train_throughput.py` (demolearn, the paper's PH low-dim
hyperparameters, batch 100) and then `../shared/peer/robomimic_bench.sh FILE ALGO` (robomimic's own
`train.py` with the same settings), one after the other so both see the same machine load, and
prints one line per algorithm:

    ratio: algo=A demolearn_steps_per_s=X robomimic_steps_per_s=Y ratio=R

`--repeats N` alternates the pair N times and reports medians (the machine is shared and noisy).
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
PEER = HERE.parent.parent / "shared" / "peer" / "robomimic_bench.sh"


def _steps_per_s(cmd: list[str], pattern: str, env: dict[str, str] | None = None) -> float:
    proc = subprocess.run(cmd, check=False, capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        sys.exit(f"compare_robomimic: {' '.join(cmd)} failed (exit {proc.returncode}):\n{proc.stderr[-2000:]}")
    match = re.search(pattern, proc.stdout)
    if match is None:
        sys.exit(f"compare_robomimic: no '{pattern}' in the output of {' '.join(cmd)}:\n{proc.stdout[-2000:]}")
    return float(match.group(1))


def demolearn_steps_per_s(dataset: str, algo: str, precision: str, steps: int | None) -> float:
    cmd = [sys.executable, str(HERE / "train_throughput.py"), "--algo", algo, "--dataset", dataset]
    if precision != "default":
        cmd += ["--precision", precision]
    if steps:
        cmd += ["--steps", str(steps)]
    return _steps_per_s(cmd, r"throughput: algo=\S+ steps_per_s=([\d.]+)")


def robomimic_steps_per_s(dataset: str, algo: str, peer: Path) -> float:
    return _steps_per_s(["bash", str(peer), dataset, algo], r"steps_per_s=([\d.]+)", env=dict(os.environ))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--algos", default="bc,bc_rnn")
    ap.add_argument("--precision", default="default", choices=["default", "fp32", "bf16"],
                    help="demolearn's trunk precision (default: the algorithm's default)")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--steps", type=int, default=None, help="demolearn timed steps (default: the benchmark's)")
    ap.add_argument("--peer", type=Path, default=PEER, help="robomimic_bench.sh")
    args = ap.parse_args()
    if not args.peer.is_file():
        sys.exit(f"compare_robomimic: {args.peer} not found (pass --peer)")
    dataset = str(Path(args.dataset).resolve())
    for algo in [a.strip() for a in args.algos.split(",") if a.strip()]:
        ours, theirs = [], []
        for i in range(args.repeats):
            ours.append(demolearn_steps_per_s(dataset, algo, args.precision, args.steps))
            theirs.append(robomimic_steps_per_s(dataset, algo, args.peer))
            print(f"run {i + 1}/{args.repeats}: algo={algo} demolearn={ours[-1]:.2f} robomimic={theirs[-1]:.2f}",
                  flush=True)
        x, y = statistics.median(ours), statistics.median(theirs)
        print(f"ratio: algo={algo} demolearn_steps_per_s={x:.2f} robomimic_steps_per_s={y:.2f} ratio={x / y:.2f}",
              flush=True)


if __name__ == "__main__":
    main()
