"""Training throughput: gradient steps per second at batch 100 (sampling included).

    python benchmarks/train_throughput.py --algo bc|bc_rnn --dataset FILE [--precision fp32|bf16]

Measures what robomimic's `Time_Epoch` measures (batch gathering + forward/backward/step), on
the same low-dim keys and the paper's PH hyperparameters. Run beside
`../shared/peer/robomimic_bench.sh FILE ALGO` in the same session and compare ratios.
Last line: `throughput: algo=<a> steps_per_s=<x>`.
"""

from __future__ import annotations

import argparse
import resource
import time

import torch

from demolearn.algos.base import get_algo
from demolearn.data.arrays import load_demo_arrays, low_dim_stats
from demolearn.data.hdf5_io import list_filter_keys, open_dataset
from demolearn.data.sampler import SequenceSampler

KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--algo", required=True)
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--batch-size", type=int, default=100)
    ap.add_argument("--steps", type=int, default=None, help="timed steps (default bc 1000, bc_rnn 300)")
    ap.add_argument("--warmup", type=int, default=20)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--precision", default="fp32", choices=["fp32", "bf16"])
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    with open_dataset(args.dataset) as f:
        fk = "train" if "train" in list_filter_keys(f) else None
    data = load_demo_arrays(args.dataset, KEYS, filter_key=fk)
    cls = get_algo(args.algo)
    algo = cls(cls.config_cls(), data.obs_specs(), data.action_dim, low_dim_stats(data), "cpu",
               bf16=args.precision == "bf16")
    sampler = SequenceSampler(data, seq_length=algo.seq_length, batch_size=args.batch_size, seed=0)
    steps = args.steps or (1000 if args.algo == "bc" else 300)
    for _ in range(args.warmup):
        algo.train_step(sampler.sample())
    t0 = time.perf_counter()
    for _ in range(steps):
        algo.train_step(sampler.sample())
    dt = time.perf_counter() - t0
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"dataset={args.dataset} demos={len(data.demo_names)} samples={data.num_samples} "
          f"threads={args.threads} precision={args.precision} batch={args.batch_size} steps={steps} "
          f"seconds={dt:.1f} peak_rss_mb={rss:.0f}")
    print(f"throughput: algo={args.algo} steps_per_s={steps / dt:.2f}")


if __name__ == "__main__":
    main()
