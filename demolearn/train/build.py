"""The one way an `Algo` is built from a run config: for training, resuming, evaluation and benchmarks.

A fresh run builds it from the dataset's observation specs and statistics; a checkpoint holds the
same four things (config, specs, action size, statistics) in its metadata, so `algo_from_checkpoint`
is `build_algo` fed from the file.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from demolearn.algos.base import Algo, get_algo
from demolearn.data.arrays import ObsKeySpec
from demolearn.errors import DemolearnError
from demolearn.models.vision import ImageEncoderConfig, ImageEncoderKind
from demolearn.train.checkpoint import Checkpoint
from demolearn.train.config import Precision, RunConfig, runnable_precision

Stats = Mapping[str, tuple[Sequence[float], Sequence[float]]]


def image_encoder_config(config: RunConfig) -> ImageEncoderConfig | None:
    """The per-camera encoder a run's observations need (None for a low-dim run)."""
    if not config.obs.rgb:
        return None
    obs = config.obs
    return ImageEncoderConfig(
        kind=ImageEncoderKind(obs.image_encoder),
        num_keypoints=obs.num_keypoints,
        feature_dim=obs.image_feature_dim,
        random_crop=obs.random_crop,
        bf16=config.train.precision is Precision.BF16,
    )


def build_algo(
    config: RunConfig, obs_specs: Sequence[ObsKeySpec], action_dim: int, obs_stats: Stats, device: str | None = None
) -> Algo:
    """The run's algorithm with freshly initialised networks (seed torch before calling)."""
    images = image_encoder_config(config)
    return get_algo(config.algo)(
        config.algo_config,
        obs_specs,
        action_dim,
        obs_stats,
        device or config.train.device,
        image_encoder_factory=images.build if images is not None else None,
        bf16=config.train.precision is Precision.BF16,
    )


def algo_from_checkpoint(ckpt: Checkpoint, device: str = "cpu", *, with_optimizers: bool = False) -> Algo:
    """Rebuild the algorithm (and its policy) from a checkpoint alone."""
    meta = ckpt.metadata
    config = RunConfig.from_json(meta["config"])
    config.train.precision = runnable_precision(config.train, device)
    specs = [ObsKeySpec.from_json(s) for s in meta["obs_specs"]]
    stats = {k: (v[0], v[1]) for k, v in meta["obs_stats"].items()}
    algo = build_algo(config, specs, int(meta["action_dim"]), stats, device)
    try:
        algo.load_state_dict(ckpt.algo_state, with_optimizers=with_optimizers)
    except (RuntimeError, KeyError, ValueError) as exc:  # torch: missing keys, size mismatches
        raise DemolearnError(
            f"its weights do not fit the networks its config builds "
            f"({type(exc).__name__}: {' '.join(str(exc).split())[:300]})",
            "pass a checkpoint written by demolearn, unmodified",
            path=ckpt.path,
            key="algo_state",
        ) from exc
    return algo
