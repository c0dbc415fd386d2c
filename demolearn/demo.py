"""`make demo` / `demolearn demo`: generate Lift demos, train BC-RNN, evaluate 50 rollouts.

The embedded default: 200 scripted proficient Lift demos, BC-RNN with the paper's PH low-dim
hyperparameters, a training schedule sized for a 2-core CPU, then 50 evaluation rollouts of the
selected checkpoint. The last line printed is machine-readable.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from demolearn.configs import parse_overrides

DEMO_OVERRIDES = [
    ("train.num_epochs", "20"),
    ("train.steps_per_epoch", "100"),
    ("train.precision", "auto"),
    ("eval.every_epochs", "10"),
    ("eval.episodes", "20"),
    ("eval.workers", "2"),
]
"""The demo's schedule on top of the quick profile: 2000 steps, bf16 where the CPU has it.

On Lift PH (200 demos, paper PH hyperparameters) fp32 and bf16 learn alike and bf16 trains
faster on an AMX CPU (`python -m diagnostics.precision_check`; see benchmarks/RESULTS.md, "BC-RNN
success, fp32 against bf16"). `--set train.precision=fp32` gives the fp32 path."""


def run_demo(args: argparse.Namespace) -> int:
    # torch is imported only after generation: a parent without torch forks its generation
    # workers (they start with robosuite loaded) instead of spawning fresh interpreters
    from demolearn.demos.cli import build_dataset

    t0 = time.time()
    work = Path(args.workdir)
    dataset = work / "lift_ph.hdf5"
    if not dataset.exists():
        print(f"[1/3] generating {args.num_demos} scripted Lift demos -> {dataset}")
        build_dataset(
            task="lift", recipe="ph", num_demos=args.num_demos, out=dataset, seed=args.seed, workers=args.workers
        )
    else:
        print(f"[1/3] using existing dataset {dataset}")
    t_gen = time.time() - t0
    from demolearn.train.config import resolve_config
    from demolearn.train.evaluate_checkpoint import evaluate_checkpoint
    from demolearn.train.loop import train

    print("[2/3] training BC-RNN (paper PH low-dim hyperparameters)")
    overrides = DEMO_OVERRIDES + parse_overrides(args.set)
    cfg = resolve_config(
        algo="bc_rnn",
        dataset=str(dataset),
        seed=args.seed,
        out_dir=str(work / "run"),
        preset="ph",
        obs_space="low_dim",
        profile="quick",
        task="lift",
        overrides=overrides,
    )
    result = train(cfg, force=True)  # the demo's run folder is its own: a rerun replaces it
    t_train = time.time() - t0 - t_gen
    print("[3/3] evaluating the best checkpoint with 50 rollouts")
    video = work / "rollout.mp4"
    ev = evaluate_checkpoint(
        result.best_checkpoint, episodes=50, workers=args.workers, seed=10_000, video=video, video_episodes=2
    )
    wall = time.time() - t0
    print(f"dataset:    {dataset}")
    print(f"run folder: {result.run_dir}")
    print(f"checkpoint: {result.best_checkpoint}")
    print(f"video:      {video}")
    print(f"timings:    generate {t_gen:.0f} s, train {t_train:.0f} s, eval {ev.wall_s:.0f} s")
    print(f"demo: task=lift algo=bc_rnn success_rate={ev.success_rate:.2f} episodes={ev.episodes} wall_s={wall:.0f}")
    return 0
