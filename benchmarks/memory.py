"""Peak memory of training on an image dataset: held in RAM once, no per-sequence copies.

    python benchmarks/memory.py --dataset IMAGE_FILE [--algo bc_rnn] [--steps 5] [--batch-size 16]
                                [--reference-demos 2]

Runs the same training twice, each in a fresh process (peak RSS is a high-water mark): on the
whole file, and on a copy of its first `--reference-demos` demos. The small run measures the
model's training footprint -- weights, gradients, Adam moments, activations of one batch, the
allocator's slack -- with almost no data. Then

    data_overhead = (peak_full - peak_small) / (images_full - images_small)

is what each byte of uint8 images costs in RAM during training (1.0: held exactly once), and the
goal `peak_full - baseline <= 1.3 x images_full + footprint_model` is checked.
Last line: `memory: peak_rss_mb=<x> dataset_mb=<d> model_footprint_mb=<m> data_overhead=<r> goal_met=<bool>`.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

import h5py

from demolearn.data.hdf5_io import demo_sort_key

MB = 1024 * 1024


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def measure(dataset: str, algo_name: str, steps: int, batch_size: int) -> dict[str, float]:
    """Load, build, train `steps` steps in this process; RSS figures in MB."""
    import torch

    from demolearn.data.arrays import load_demo_arrays, low_dim_stats
    from demolearn.data.hdf5_io import list_filter_keys, open_dataset
    from demolearn.data.sampler import SequenceSampler
    from demolearn.train.build import build_algo
    from demolearn.train.config import ObsConfig, resolve_config

    torch.set_num_threads(2)
    with open_dataset(dataset) as f:
        first = f["data"][min(f["data"])]["obs"]
        rgb = tuple(k for k in first if k.endswith("_image"))
        low = tuple(k for k in ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos") if k in first)
        fk = "train" if "train" in list_filter_keys(f) else None
    cfg = resolve_config(algo=algo_name, dataset=dataset, obs_space="image", obs=ObsConfig(low_dim=low, rgb=rgb))
    base = rss_mb()
    data = load_demo_arrays(dataset, low + rgb, filter_key=fk)
    loaded = rss_mb()
    algo = build_algo(cfg, data.obs_specs(), data.action_dim, low_dim_stats(data), "cpu")
    sampler = SequenceSampler(data, seq_length=algo.seq_length, batch_size=batch_size, seed=0, history=algo.seq_history)
    for _ in range(steps):
        algo.train_step(sampler.sample())
    params = sum(p.numel() * p.element_size() for p in algo.nets.parameters())
    return {
        "samples": data.num_samples,
        "baseline_mb": base,
        "loaded_mb": loaded,
        "peak_mb": rss_mb(),
        "images_mb": sum(v.nbytes for k, v in data.obs.items() if k in rgb) / MB,
        "params_x4_mb": 4 * params / MB,
    }  # weights, gradients, Adam's two moments


def copy_first_demos(src: str, dst: Path, n: int) -> None:
    """A file with the first `n` demos of `src` (and its env metadata), no filter keys."""
    with h5py.File(src, "r") as fin, h5py.File(dst, "w") as fout:
        data = fout.create_group("data")
        for key, value in fin["data"].attrs.items():
            data.attrs[key] = value
        names = sorted(fin["data"], key=demo_sort_key)
        for name in names[:n]:
            fin.copy(fin["data"][name], data, name=name)
        data.attrs["total"] = sum(int(data[name].attrs["num_samples"]) for name in data)


def run_child(dataset: str, args: argparse.Namespace) -> dict[str, float]:
    cmd = [
        sys.executable,
        __file__,
        "--dataset",
        dataset,
        "--algo",
        args.algo,
        "--steps",
        str(args.steps),
        "--batch-size",
        str(args.batch_size),
        "--single",
    ]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--algo", default="bc_rnn")
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--reference-demos", type=int, default=2)
    ap.add_argument("--single", action="store_true", help="measure this file only; print one JSON line")
    args = ap.parse_args()
    if args.single:
        print(json.dumps(measure(args.dataset, args.algo, args.steps, args.batch_size)))
        return
    with tempfile.TemporaryDirectory() as tmp:
        small_path = Path(tmp) / "first_demos.hdf5"
        copy_first_demos(args.dataset, small_path, args.reference_demos)
        small = run_child(str(small_path), args)
    full = run_child(args.dataset, args)
    footprint = small["peak_mb"] - small["baseline_mb"] - small["images_mb"]
    overhead = (full["peak_mb"] - small["peak_mb"]) / (full["images_mb"] - small["images_mb"])
    above_base = full["peak_mb"] - full["baseline_mb"]
    goal = 1.3 * full["images_mb"] + footprint
    for label, r in (("full", full), (f"first {args.reference_demos} demos", small)):
        print(
            f"{label}: samples={r['samples']} images_mb={r['images_mb']:.0f} baseline_rss_mb={r['baseline_mb']:.0f} "
            f"after_load_rss_mb={r['loaded_mb']:.0f} peak_rss_mb={r['peak_mb']:.0f} "
            f"load_overhead={(r['loaded_mb'] - r['baseline_mb']) / max(r['images_mb'], 1e-9):.2f}x"
        )
    print(
        f"model training footprint (small run, above baseline, less its images): {footprint:.0f} MB "
        f"(weights+grads+Adam alone: {full['params_x4_mb']:.0f} MB; the rest is activations and allocator)"
    )
    print(f"full run above baseline: {above_base:.0f} MB; goal 1.3 x images + footprint = {goal:.0f} MB")
    print(
        f"memory: peak_rss_mb={full['peak_mb']:.0f} dataset_mb={full['images_mb']:.0f} "
        f"model_footprint_mb={footprint:.0f} data_overhead={overhead:.2f} goal_met={above_base <= goal}"
    )


if __name__ == "__main__":
    main()
