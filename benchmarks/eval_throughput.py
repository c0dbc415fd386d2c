"""Evaluation throughput: wall time of K rollouts with 1..W workers, and env steps per second.

    python benchmarks/eval_throughput.py CHECKPOINT|RUN_DIR [--episodes 50] [--workers 1,2] [--horizon H]

Every setting rolls out the same episodes (same seeds). Prints, per worker count, the wall time,
env steps/s and the ratio to the ideal `serial_time / W` (goal: <= 1.25). Last line:
`eval_throughput: workers=<W> episodes=<K> wall_s=<t> env_steps_per_s=<x> vs_ideal=<r>`.
"""

from __future__ import annotations

import argparse


def main() -> None:
    # Imported here, not at module level: spawned rollout workers re-import this script as
    # `__mp_main__`, and torch at module level would put it back into every worker.
    import torch

    from demolearn.envs.env_args import for_rollouts
    from demolearn.envs.pool import EnvPool
    from demolearn.train.build import algo_from_checkpoint
    from demolearn.train.checkpoint import load_checkpoint
    from demolearn.train.config import RunConfig
    from demolearn.train.evaluate import run_rollouts

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--horizon", type=int, default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    ckpt = load_checkpoint(args.checkpoint)
    cfg = RunConfig.from_json(ckpt.metadata["config"])
    algo = algo_from_checkpoint(ckpt)
    horizon = args.horizon or cfg.eval.horizon
    serial = None
    for w in [int(x) for x in args.workers.split(",")]:
        with EnvPool(for_rollouts(ckpt.env_args, cfg.obs.rgb), w) as pool:
            torch.manual_seed(0)
            r = run_rollouts(algo, pool, episodes=args.episodes, horizon=horizon, seed=777, show_progress=False)
        if w == 1:
            serial = r.wall_s
        ideal = (serial / w) if serial else float("nan")
        print(
            f"eval_throughput: workers={w} episodes={r.episodes} wall_s={r.wall_s:.1f} "
            f"env_steps_per_s={r.env_steps / r.wall_s:.1f} success_rate={r.success_rate:.2f} "
            f"vs_ideal={r.wall_s / ideal:.2f}"
        )


if __name__ == "__main__":
    main()
