"""robomimic 0.3.0 on an image file: memory of holding it in RAM, and image BC-RNN steps/s.

Run with the robomimic peer venv (created by `../shared/peer/robomimic_bench.sh --setup`):

    ~/.cache/robomimic-peer-venv/bin/python benchmarks/peer/robomimic_image.py IMAGE_FILE [--steps 20] [--device cuda]

The config is robomimic's own: `config_factory("bc")`, then its paper helpers
`modify_config_for_default_image_exp` and `modify_bc_rnn_config_for_dataset(task lift, ph,
image)` (ResNet-18 conv + spatial softmax, crop randomization, LSTM 1000, GMM 5), then batch 16,
`hdf5_cache_mode="all"` (the whole dataset in RAM, as demolearn holds it), the `train` filter key,
low-dim keys eef pos / quat / gripper qpos and every `*_image` key in the file. No rollouts.
`--device cuda` sets robomimic's `train.cuda` and synchronizes the GPU before the clock stops.
Prints two lines, the same fields as `benchmarks/memory.py` and `benchmarks/image_throughput.py`:
`peer-memory: baseline_rss_mb=.. after_load_rss_mb=.. peak_rss_mb=.. image_mb=.. model_mb=..`
`peer-throughput: algo=bc_rnn_image steps_per_s=..`
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import resource
import time
from typing import Any


def rss_mb() -> float:
    """Current resident set size (MB)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def paper_image_config(args: argparse.Namespace) -> tuple[Any, list[str]]:  # Any: robomimic's Config, imported late
    """robomimic's own image BC-RNN config for the file (the paper helpers, then batch, cache and keys), and
    the file's `*_image` keys."""
    import h5py
    import robomimic
    from robomimic.config import config_factory

    gpc_path = os.path.join(os.path.dirname(robomimic.__file__), "scripts", "generate_paper_configs.py")
    spec = importlib.util.spec_from_file_location("robomimic_generate_paper_configs", gpc_path)
    gpc = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gpc)
    with h5py.File(args.dataset, "r") as f:
        first = f["data"][min(f["data"])]["obs"]
        rgb = [k for k in first if k.endswith("_image")]
        masks = list(f["mask"]) if "mask" in f else []
    config = config_factory("bc")
    config = gpc.modify_config_for_default_image_exp(config)
    config = gpc.modify_bc_rnn_config_for_dataset(config, task_name="lift", dataset_type="ph", hdf5_type="image")
    with config.values_unlocked():
        config.train.data = os.path.abspath(args.dataset)
        config.train.hdf5_cache_mode = "all"
        config.train.hdf5_filter_key = "train" if "train" in masks else None
        config.train.hdf5_validation_filter_key = None
        config.experiment.validate = False
        config.train.batch_size = args.batch_size
        config.train.cuda = args.device == "cuda"
        config.train.num_data_workers = 0
        config.observation.modalities.obs.low_dim = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos"]
        config.observation.modalities.obs.rgb = rgb
    return config, rgb


def image_bytes_of(dataset: str, rgb: list[str], filtered: bool) -> int:
    """Bytes of the images robomimic holds: every `rgb` key of the train demos (all demos if not `filtered`)."""
    import h5py

    image_bytes = 0
    with h5py.File(dataset, "r") as f:
        names = [n.decode() for n in f["mask/train"][:]] if filtered else list(f["data"])
        for n in names:
            for k in rgb:
                image_bytes += f[f"data/{n}/obs/{k}"].size
    return image_bytes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    args = ap.parse_args()

    import robomimic
    import robomimic.utils.file_utils as FileUtils
    import robomimic.utils.obs_utils as ObsUtils
    import robomimic.utils.train_utils as TrainUtils
    import torch
    from robomimic.algo import algo_factory

    torch.set_num_threads(2)
    config, rgb = paper_image_config(args)
    ObsUtils.initialize_obs_utils_with_config(config)
    shape_meta = FileUtils.get_shape_metadata_from_dataset(
        dataset_path=config.train.data, all_obs_keys=config.all_obs_keys, verbose=False
    )
    base = rss_mb()
    trainset, _ = TrainUtils.load_data_for_training(config, obs_keys=shape_meta["all_obs_keys"])
    loaded = rss_mb()
    image_bytes = image_bytes_of(args.dataset, rgb, bool(config.train.hdf5_filter_key))
    model = algo_factory(
        algo_name=config.algo_name,
        config=config,
        obs_key_shapes=shape_meta["all_shapes"],
        ac_dim=shape_meta["ac_dim"],
        device=torch.device(args.device),
    )
    loader = torch.utils.data.DataLoader(
        trainset,
        sampler=trainset.get_dataset_sampler(),
        batch_size=args.batch_size,
        shuffle=True,
        num_workers=0,
        drop_last=True,
    )
    it = iter(loader)

    def step() -> None:
        nonlocal it
        try:
            batch = next(it)
        except StopIteration:
            it = iter(loader)
            batch = next(it)
        inp = model.process_batch_for_training(batch)
        inp = model.postprocess_batch_for_training(inp, obs_normalization_stats=None)
        model.train_on_batch(inp, epoch=1, validate=False)

    model.set_train()
    for _ in range(args.warmup):
        step()
    sync = torch.cuda.synchronize if args.device == "cuda" else (lambda: None)
    sync()
    t0 = time.perf_counter()
    for _ in range(args.steps):
        step()
    sync()
    dt = time.perf_counter() - t0
    params = sum(p.numel() * p.element_size() for p in model.nets.parameters())
    print(
        f"peer-memory: robomimic={robomimic.__version__} baseline_rss_mb={base:.0f} after_load_rss_mb={loaded:.0f} "
        f"load_overhead={(loaded - base) * 2**20 / image_bytes:.2f}x_of_images peak_rss_mb={peak_mb():.0f} "
        f"image_mb={image_bytes / 2**20:.0f} model_mb={3 * params / 2**20:.0f}"
    )
    print(
        f"peer-throughput: algo=bc_rnn_image device={args.device} batch={args.batch_size} steps={args.steps} "
        f"steps_per_s={args.steps / dt:.3f}"
    )


if __name__ == "__main__":
    main()
