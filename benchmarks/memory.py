"""Peak memory of training on an image dataset: held in RAM once, no per-sequence copies.

    python benchmarks/memory.py --dataset IMAGE_FILE [--algo bc_rnn] [--steps 5] [--batch-size 16]

Reports the dataset's uint8 image bytes, the model's parameter + optimizer bytes, the process's
peak RSS before loading (interpreter + torch + robosuite), after loading and after training
steps, and `(peak - baseline) / (dataset_bytes + model_bytes)` (goal: <= 1.3).
Last line: `memory: peak_rss_mb=<x> dataset_mb=<d> model_mb=<m> ratio=<r>`.
"""

from __future__ import annotations

import argparse
import resource

import torch

from demolearn.algos.base import get_algo
from demolearn.data.arrays import load_demo_arrays, low_dim_stats
from demolearn.data.hdf5_io import list_filter_keys, open_dataset
from demolearn.data.sampler import SequenceSampler
from demolearn.train.config import ObsConfig, resolve_config
from demolearn.train.loop import image_encoder_factory


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--algo", default="bc_rnn")
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--batch-size", type=int, default=16)
    args = ap.parse_args()
    torch.set_num_threads(2)
    with open_dataset(args.dataset) as f:
        first = f["data"][min(f["data"])]["obs"]
        rgb = tuple(k for k in first if k.endswith("_image"))
        low = tuple(k for k in ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos") if k in first)
        fk = "train" if "train" in list_filter_keys(f) else None
    cfg = resolve_config(algo=args.algo, dataset=args.dataset, obs_space="image", obs=ObsConfig(low_dim=low, rgb=rgb))
    base = rss_mb()
    data = load_demo_arrays(args.dataset, low + rgb, filter_key=fk)
    loaded = rss_mb()
    image_bytes = sum(v.nbytes for k, v in data.obs.items() if k in rgb)
    cls = get_algo(args.algo)
    algo = cls(cfg.algo_config, data.obs_specs(), data.action_dim, low_dim_stats(data),
               image_encoder_factory=image_encoder_factory(cfg))
    sampler = SequenceSampler(data, seq_length=algo.seq_length, batch_size=args.batch_size, seed=0)
    for _ in range(args.steps):
        algo.train_step(sampler.sample())
    params = sum(p.numel() * p.element_size() for p in algo.nets.parameters())
    model_bytes = 3 * params  # weights + Adam's two moments
    peak = rss_mb()
    mb = 1024 * 1024
    ratio = (peak - base) * mb / (image_bytes + model_bytes)
    print(f"samples={data.num_samples} images={rgb} baseline_rss_mb={base:.0f} after_load_rss_mb={loaded:.0f} "
          f"load_overhead={(loaded - base) * mb / image_bytes:.2f}x_of_images")
    print(f"memory: peak_rss_mb={peak:.0f} dataset_mb={image_bytes / mb:.0f} model_mb={model_bytes / mb:.0f} "
          f"ratio={ratio:.2f}")


if __name__ == "__main__":
    main()
