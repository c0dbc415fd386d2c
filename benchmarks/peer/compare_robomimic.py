"""demolearn vs robomimic 0.3.0 training throughput, interleaved on one file, with the roofline beside.

    python benchmarks/peer/compare_robomimic.py --dataset FILE [--algos bc,bc_rnn] [--precision fp32|bf16|fp32,bf16]
        [--repeats N] [--steps N] [--robomimic-epochs N] [--roofline]

For each algorithm, alternates N rounds of `benchmarks/train_throughput.py` (demolearn, the
paper's PH low-dim hyperparameters, batch 100; one run per precision asked for) and
`../shared/peer/robomimic_bench.sh FILE ALGO` (robomimic's own `train.py` with the same
settings, fp32), so both see the same machine load, printing each run with the 1-minute load
average beside it, then per algorithm and precision:

    ratio: algo=A precision=P demolearn_best=X robomimic_best=Y ratio_best=R demolearn_median=.. robomimic_median=.. ratio_median=..

(best = the fastest round of each, the figure least disturbed by other work on a shared machine).
With `--roofline` it then runs `benchmarks/lstm_roofline.py` for the same model, given robomimic's
best figure and every measured one, and prints its bound beside them: the bound is raised to any
measured figure above it, so it is never below what an implementation ran at.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1]  # benchmarks/: train_throughput.py, lstm_roofline.py
PEER = BENCH.parent.parent / "shared" / "peer" / "robomimic_bench.sh"


def load() -> str:
    return Path("/proc/loadavg").read_text().split()[0]


def _run(cmd: list[str], env: dict[str, str] | None = None) -> str:
    proc = subprocess.run(cmd, check=False, capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        sys.exit(f"compare_robomimic: {' '.join(cmd)} failed (exit {proc.returncode}):\n{proc.stderr[-2000:]}")
    return proc.stdout


def _steps_per_s(cmd: list[str], pattern: str, env: dict[str, str] | None = None) -> float:
    out = _run(cmd, env)
    match = re.search(pattern, out)
    if match is None:
        sys.exit(f"compare_robomimic: no '{pattern}' in the output of {' '.join(cmd)}:\n{out[-2000:]}")
    return float(match.group(1))


def demolearn_steps_per_s(dataset: str, algo: str, precision: str, steps: int | None) -> float:
    cmd = [sys.executable, str(BENCH / "train_throughput.py"), "--algo", algo, "--dataset", dataset]
    if precision != "default":
        cmd += ["--precision", precision]
    if steps:
        cmd += ["--steps", str(steps)]
    return _steps_per_s(cmd, r"throughput: algo=\S+ steps_per_s=([\d.]+)")


def robomimic_steps_per_s(dataset: str, algo: str, peer: Path, epochs: int | None) -> float:
    cmd = ["bash", str(peer), dataset, algo] + ([str(epochs)] if epochs else [])
    return _steps_per_s(cmd, r"steps_per_s=([\d.]+)", env=dict(os.environ))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--algos", default="bc,bc_rnn")
    ap.add_argument(
        "--precision",
        default="default",
        help="demolearn's trunk precision(s), comma-separated: default, fp32, bf16 (robomimic runs fp32)",
    )
    ap.add_argument("--repeats", type=int, default=1, help="interleaved rounds")
    ap.add_argument("--steps", type=int, default=None, help="demolearn timed steps (default: the benchmark's)")
    ap.add_argument(
        "--robomimic-epochs",
        type=int,
        default=None,
        help="robomimic epochs of 100 steps, the first one untimed (default: the peer script's, 21 bc / 11 bc_rnn)",
    )
    ap.add_argument("--peer", type=Path, default=PEER, help="robomimic_bench.sh")
    ap.add_argument("--roofline", action="store_true", help="run benchmarks/lstm_roofline.py after each algorithm")
    args = ap.parse_args()
    if not args.peer.is_file():
        sys.exit(f"compare_robomimic: {args.peer} not found (pass --peer)")
    precisions = [p.strip() for p in args.precision.split(",") if p.strip()]
    dataset = str(Path(args.dataset).resolve())
    for algo in [a.strip() for a in args.algos.split(",") if a.strip()]:
        ours: dict[str, list[float]] = {p: [] for p in precisions}
        theirs: list[float] = []
        for i in range(args.repeats):
            for p in precisions:
                ours[p].append(demolearn_steps_per_s(dataset, algo, p, args.steps))
                print(
                    f"run {i + 1}/{args.repeats}: algo={algo} demolearn precision={p} steps_per_s={ours[p][-1]:.2f} "
                    f"load={load()}",
                    flush=True,
                )
            theirs.append(robomimic_steps_per_s(dataset, algo, args.peer, args.robomimic_epochs))
            print(
                f"run {i + 1}/{args.repeats}: algo={algo} robomimic precision=fp32 steps_per_s={theirs[-1]:.2f} "
                f"load={load()}",
                flush=True,
            )
        y_best, y_med = max(theirs), statistics.median(theirs)
        for p in precisions:
            x_best, x_med = max(ours[p]), statistics.median(ours[p])
            print(
                f"ratio: algo={algo} precision={p} demolearn_best={x_best:.2f} robomimic_best={y_best:.2f} "
                f"ratio_best={x_best / y_best:.2f} demolearn_median={x_med:.2f} robomimic_median={y_med:.2f} "
                f"ratio_median={x_med / y_med:.2f}",
                flush=True,
            )
        if args.roofline:
            measured = [f"robomimic_fp32={y_best:.3f}"] + [f"demolearn_{p}={max(v):.3f}" for p, v in ours.items()]
            cmd = [
                sys.executable,
                str(BENCH / "lstm_roofline.py"),
                "--model",
                algo,
                "--robomimic-steps-per-s",
                f"{y_best:.3f}",
                "--measured",
                ",".join(measured),
            ]
            out = _run(cmd)
            print(
                "\n".join(
                    line
                    for line in out.splitlines()
                    if line.startswith(("cpu:", "peak GEMM", "upper bound", "measured", "warning", "roofline:"))
                ),
                flush=True,
            )


if __name__ == "__main__":
    main()
