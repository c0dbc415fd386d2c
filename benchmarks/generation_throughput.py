"""Generation throughput: scripted demos per minute per task, with 1 and 2 workers.

    python benchmarks/generation_throughput.py [--tasks lift,can] [--num-demos 10] [--workers 1,2]

Each setting generates the same demos (same seed) into a temporary file; the time includes
worker start-up. Prints one line per (task, workers):
`generation: task=<t> workers=<w> demos=<n> wall_s=<s> first_demo_s=<f> demos_per_min=<x> attempts=<a>`
(`first_demo_s`: from the start of generation, worker start-up included, to the first demo written).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from demolearn.demos.cli import build_dataset


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default="lift,can")
    ap.add_argument("--num-demos", type=int, default=10)
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--recipe", default="ph")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for task in args.tasks.split(","):
            for w in (int(x) for x in args.workers.split(",")):
                out = Path(tmp) / f"{task}_{w}.hdf5"
                t0 = time.time()
                _, stats = build_dataset(
                    task=task,
                    recipe=args.recipe,
                    num_demos=args.num_demos,
                    out=out,
                    seed=0,
                    workers=w,
                    show_progress=False,
                )
                dt = time.time() - t0
                print(
                    f"generation: task={task} workers={w} demos={stats['kept']} wall_s={dt:.1f} "
                    f"first_demo_s={stats['first_demo_s']:.1f} "
                    f"demos_per_min={60 * stats['kept'] / dt:.1f} attempts={stats['attempts']}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
