"""Rollout workers: memory of an idle worker and env steps/s per worker, policy left out.

    python benchmarks/pool_workers.py [--task lift] [--steps 300] [--workers 2]

Starts an `EnvPool` (low-dim, no renderer) from a parent that holds torch, as `demolearn eval`
and training do, and steps every worker with random actions (a reset every 100 steps). Prints
`pool_workers: task=<t> workers=<w> start_s=<s> idle_rss_mb=<per worker> torch_in_worker=<bool>
wall_steps_per_s=<x> steps_per_cpu_s=<per worker>`: `steps_per_cpu_s` divides by each worker's
own CPU time, so it compares with the bare env rate even on a shared machine.
"""

from __future__ import annotations

import argparse
import os
import time


def rss_mb(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        return next(int(line.split()[1]) // 1024 for line in f if line.startswith("VmRSS:"))


def cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


def maps_torch(pid: int) -> bool:
    with open(f"/proc/{pid}/maps") as f:
        return "libtorch" in f.read()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="lift")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    import numpy as np
    import torch  # noqa: F401 - the parent of real rollout workers holds torch

    from demolearn.envs.pool import EnvPool
    from demolearn.envs.robosuite_env import make_env_args

    n = args.workers
    t0 = time.perf_counter()
    with EnvPool(make_env_args(args.task), n) as pool:
        start_s = time.perf_counter() - t0
        pids = [p.pid for p in pool._procs] if n > 1 else [os.getpid()]
        pool.call({i: ("reset", (i, False)) for i in range(n)})
        idle = [rss_mb(p) for p in pids]
        torch_in = [maps_torch(p) for p in pids]
        rng = np.random.default_rng(0)
        cpu0, t = [cpu_s(p) for p in pids], time.perf_counter()
        for step in range(args.steps):
            pool.call({i: ("step", (rng.uniform(-0.3, 0.3, pool.action_dim), False)) for i in range(n)})
            if step % 100 == 99:
                pool.call({i: ("reset", (step + i, False)) for i in range(n)})
        wall = time.perf_counter() - t
        per_cpu = [args.steps / (cpu_s(p) - c) for p, c in zip(pids, cpu0)]
    print(
        f"pool_workers: task={args.task} workers={n} start_s={start_s:.1f} idle_rss_mb={idle} "
        f"torch_in_worker={any(torch_in)} wall_steps_per_s={args.steps / wall:.1f} "
        f"steps_per_cpu_s={[round(x) for x in per_cpu]} load={os.getloadavg()[0]:.2f}"
    )


if __name__ == "__main__":
    main()
