"""Training throughput: gradient steps per second (sampling included), low-dim or image.

    python benchmarks/train_throughput.py --algo bc|bc_rnn|bc_transformer|hbc|bcq|cql|iris --dataset FILE [--precision fp32|bf16]
    python benchmarks/train_throughput.py --algo bc_rnn --obs image --dataset IMAGE_FILE   # batch 16
    python benchmarks/train_throughput.py --algo bc_rnn --obs image --dataset IMAGE_FILE --device cuda

Measures what robomimic's `Time_Epoch` measures (batch gathering + forward/backward/step), on
the same low-dim keys and the paper's PH hyperparameters. Run beside
`../shared/peer/robomimic_bench.sh FILE ALGO` in the same session and compare ratios.
On `--device cuda` each batch is copied to the GPU inside the timed step (as `demolearn train`
does) and the GPU is synchronized before the clock stops.
Last line: `throughput: algo=<a> steps_per_s=<x>`.
"""

from __future__ import annotations

import argparse
import dataclasses
import resource
import time
from pathlib import Path

import torch

from demolearn.algos.base import get_algo
from demolearn.data.arrays import load_demo_arrays, low_dim_stats
from demolearn.data.hdf5_io import list_filter_keys, open_dataset
from demolearn.data.sampler import SequenceSampler
from demolearn.train.build import build_algo
from demolearn.train.config import ObsConfig, resolve_config

KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--algo", required=True)
    ap.add_argument("--dataset", required=True)
    ap.add_argument(
        "--obs",
        default="low_dim",
        choices=["low_dim", "image"],
        help="image: eef pos / quat / gripper + every *_image key, the paper's image preset",
    )
    ap.add_argument("--image-encoder", default="resnet18", choices=["resnet18", "shallow_conv"])
    ap.add_argument("--batch-size", type=int, default=None, help="default 100 low-dim, 16 image")
    ap.add_argument("--steps", type=int, default=None, help="timed steps (default bc 1000, bc_rnn 300)")
    ap.add_argument("--warmup", type=int, default=20)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--precision", default="fp32", choices=["fp32", "bf16"])
    ap.add_argument("--device", default="cpu", help="torch device: cpu or cuda")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    with open_dataset(args.dataset) as f:
        fk = "train" if "train" in list_filter_keys(f) else None
        first = f["data"][min(f["data"])]["obs"]
        rgb = tuple(k for k in first if k.endswith("_image")) if args.obs == "image" else ()
    keys = KEYS if args.obs == "low_dim" else KEYS[:3] + rgb
    batch_size = args.batch_size or (100 if args.obs == "low_dim" else 16)
    cfg = resolve_config(
        algo=args.algo,
        dataset=args.dataset,
        obs_space=args.obs,
        obs=ObsConfig(low_dim=keys[:3] if rgb else keys, rgb=rgb, image_encoder=args.image_encoder),
        overrides=[("train.precision", args.precision), ("train.device", args.device)],
    )
    cls = get_algo(args.algo)
    if not rgb:  # low-dim: the algorithm's defaults (the shapes the targets name)
        cfg = dataclasses.replace(cfg, algo_config=cls.config_cls())
    data = load_demo_arrays(args.dataset, keys, filter_key=fk, next_obs=cls.needs_next_obs)
    algo = build_algo(cfg, data.obs_specs(), data.action_dim, low_dim_stats(data), args.device)
    sampler = SequenceSampler(data, seq_length=algo.seq_length, batch_size=batch_size, seed=0, history=algo.seq_history)
    steps = args.steps or (20 if rgb else 1000 if args.algo == "bc" else 300)
    cuda = algo.device.type == "cuda"
    for _ in range(args.warmup):
        algo.train_step(sampler.sample().to(algo.device) if cuda else sampler.sample())
    if cuda:
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(steps):
        algo.train_step(sampler.sample().to(algo.device) if cuda else sampler.sample())
    if cuda:
        torch.cuda.synchronize()
    dt = time.perf_counter() - t0
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(
        f"dataset={args.dataset} demos={len(data.demo_names)} samples={data.num_samples} "
        f"threads={args.threads} device={args.device} precision={args.precision} batch={batch_size} steps={steps} obs={args.obs} "
        f"seconds={dt:.1f} peak_rss_mb={rss:.0f} load={Path('/proc/loadavg').read_text().split()[0]}"
    )
    name = args.algo + (f"_image_{args.image_encoder}" if rgb else "")
    print(f"throughput: algo={name} steps_per_s={steps / dt:.3f}")


if __name__ == "__main__":
    main()
