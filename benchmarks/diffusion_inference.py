"""Diffusion Policy speed: training steps per second, and seconds per action chunk, DDIM against DDPM.

    python benchmarks/diffusion_inference.py --dataset FILE [--unet quick|paper] [--threads 1]

Low-dim Lift keys, batch 100 (robomimic's), the chosen U-Net (`quick`: (64, 128, 256), `paper`:
(256, 512, 1024)). Training: gradient steps per second, sampling included, after a warm-up. Inference:
one env's action chunk (To = 2 observations -> Tp = 16 actions, of which Ta = 8 are executed) with
the same weights through DDIM with 10 steps and DDPM with 100 (`--ddim-steps`, `--ddpm-steps`).
Wall-clock and CPU (process) time are both printed: on a loaded machine the CPU time is the
steadier number. Last lines: `train: steps_per_s=<x> steps_per_cpu_s=<y>` and
`chunk: sampler=<s> steps=<k> ms=<wall> cpu_ms=<cpu> ms_per_action=<wall / Ta>`.
"""

from __future__ import annotations

import argparse
import time

import torch

from demolearn.algos.diffusion_policy import DiffusionPolicy
from demolearn.configs import apply_override
from demolearn.data.arrays import load_demo_arrays, low_dim_stats
from demolearn.data.hdf5_io import list_filter_keys, open_dataset
from demolearn.data.sampler import SequenceSampler
from demolearn.train.build import build_algo
from demolearn.train.config import ObsConfig, resolve_config

KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object")
UNETS = {"quick": "[64, 128, 256]", "paper": "[256, 512, 1024]"}
EMBED = {"quick": "64", "paper": "256"}


def build(dataset: str, unet: str, sampler: str, steps: int) -> tuple[DiffusionPolicy, SequenceSampler]:
    cfg = resolve_config(algo="diffusion_policy", dataset=dataset, obs=ObsConfig(low_dim=KEYS))
    for key, value in (
        ("algo_config.unet.down_dims", UNETS[unet]),
        ("algo_config.unet.step_embed_dim", EMBED[unet]),
        ("algo_config.sampler", sampler),
        ("algo_config.num_inference_steps", str(steps)),
        ("algo_config.lr_warmup_steps", "0"),
    ):
        cfg = apply_override(cfg, key, value)
    with open_dataset(dataset) as f:
        fk = "train" if "train" in list_filter_keys(f) else None
    data = load_demo_arrays(dataset, KEYS, filter_key=fk)
    torch.manual_seed(0)
    algo = build_algo(cfg, data.obs_specs(), data.action_dim, low_dim_stats(data), "cpu")
    assert isinstance(algo, DiffusionPolicy)
    batches = SequenceSampler(
        data, seq_length=algo.seq_length, batch_size=cfg.train.batch_size, seed=0, history=algo.seq_history
    )
    return algo, batches


def time_chunks(algo: DiffusionPolicy, obs: dict[str, torch.Tensor], repeats: int) -> tuple[float, float]:
    """(wall, CPU) seconds per chunk."""
    algo.sample_chunks(obs)
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(repeats):
        algo.sample_chunks(obs)
    return (time.perf_counter() - t0) / repeats, (time.process_time() - c0) / repeats


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--unet", default="quick", choices=sorted(UNETS))
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--train-steps", type=int, default=100)
    ap.add_argument("--warmup", type=int, default=10)
    ap.add_argument("--ddim-steps", type=int, default=10)
    ap.add_argument("--ddpm-steps", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=5, help="chunks timed per sampler")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    algo, batches = build(args.dataset, args.unet, "ddim", args.ddim_steps)
    for _ in range(args.warmup):
        algo.train_step(batches.sample())
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(args.train_steps):
        algo.train_step(batches.sample())
    train_s, train_cpu = time.perf_counter() - t0, time.process_time() - c0
    params = sum(p.numel() for p in algo.policy.parameters())
    print(f"U-Net {args.unet} ({params / 1e6:.2f} M parameters), batch {batches.batch_size}, {args.threads} thread(s)")
    print(f"train: steps_per_s={args.train_steps / train_s:.2f} steps_per_cpu_s={args.train_steps / train_cpu:.2f}")

    ddpm, _ = build(args.dataset, args.unet, "ddpm", args.ddpm_steps)
    ddpm.load_state_dict(algo.state_dict())  # the same trained weights under the other sampler
    history = batches.sample().obs
    one_env = {k: v[:1, : algo.config.obs_horizon] for k, v in history.items()}
    ta = algo.config.action_horizon
    for name, policy, steps in (("ddim", algo, args.ddim_steps), ("ddpm", ddpm, args.ddpm_steps)):
        wall, cpu = time_chunks(policy, one_env, args.repeats)
        print(
            f"chunk: sampler={name} steps={steps} ms={wall * 1e3:.1f} cpu_ms={cpu * 1e3:.1f} "
            f"ms_per_action={wall * 1e3 / ta:.2f}"
        )


if __name__ == "__main__":
    main()
