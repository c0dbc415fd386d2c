"""The run config: what one training run is, fully resolved and saved in its run folder.

Resolution order (later wins): the algorithm's and the trainer's defaults, the task's rollout
horizon and observation keys, the training profile's schedule, the algorithm's preset for
(observation space, dataset type, profile) (`algos.presets`), then `--set key=value` overrides.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any, TypeVar

from demolearn.algos.presets import ObsSpace, Profile, find_preset
from demolearn.configs import apply_override, from_dict, merge_dict, to_dict
from demolearn.envs.tasks import DatasetType, get_task
from demolearn.errors import DemolearnError
from demolearn.train.observations import ObsConfig, ObsVariant, default_obs


class Precision(str, Enum):
    """Arithmetic of the network trunks (heads and losses always run in fp32)."""

    FP32 = "fp32"
    BF16 = "bf16"
    AUTO = "auto"
    """bf16 where the device has fast bf16 arithmetic (AMX / AVX512-BF16 CPUs, bf16 GPUs), else fp32;
    resolved when the config is built, so `config.json` records what ran."""


def fast_bf16(device: str) -> bool:
    """Whether `device` runs bf16 matrix products natively (else autocast would be slower than fp32)."""
    import torch

    if device.startswith("cuda"):
        return bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported())
    probes = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")
    return any(bool(getattr(torch.cpu, name, lambda: False)()) for name in probes)


def runnable_precision(train: TrainConfig, device: str) -> Precision:
    """The precision a saved config runs at on `device`: bf16 only where it is native.

    bf16 is autocast only (the weights stay fp32), so a policy trained in bf16 on an AMX CPU or a
    GPU runs the same networks in fp32 elsewhere.
    """
    if train.precision is Precision.BF16 and not fast_bf16(device):
        return Precision.FP32
    return train.precision


def check_precision(train: TrainConfig) -> None:
    """Refuse to train in bf16 where the device has no native bf16 (`fast_bf16`).

    On such a CPU (e.g. AVX2-only AMD EPYC) oneDNN has no bf16 LSTM at all (BC-RNN and HBC would
    stop deep inside `nn.LSTM` with "could not create a primitive descriptor") and emulated bf16
    matrix products run slower than fp32. `auto` already resolves to fp32 there.
    """
    if runnable_precision(train, train.device) is not train.precision:
        raise DemolearnError(
            f"train.precision=bf16 but device '{train.device}' has no native bf16 "
            "(AMX / AVX512-BF16 CPU or a bf16 GPU): oneDNN has no bf16 LSTM there and "
            "bf16 products would run slower than fp32",
            "use train.precision=auto (fp32 here) or fp32",
            key="train.precision",
        )


def check_device(train: TrainConfig) -> None:
    """Refuse, before any work, a `train.device` this machine does not have (cpu, cuda[:N], mps)."""
    import torch

    fix = "use train.device=cpu, or a device this machine has"
    try:
        device = torch.device(train.device)
    except (RuntimeError, ValueError):
        raise DemolearnError(f"'{train.device}' is not a torch device", fix, key="train.device") from None
    if device.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            raise DemolearnError(
                f"train.device={train.device} but this machine has no usable CUDA GPU", fix, key="train.device"
            )
        if device.index is not None and device.index >= count:
            raise DemolearnError(
                f"train.device={train.device} but this machine has {count} CUDA GPU(s)", fix, key="train.device"
            )
    elif device.type == "mps":
        if not torch.backends.mps.is_available():
            raise DemolearnError(
                f"train.device={train.device} but this machine has no MPS device", fix, key="train.device"
            )
    elif device.type != "cpu":
        raise DemolearnError(
            f"train.device={train.device}: demolearn trains on cpu, cuda or mps", fix, key="train.device"
        )


@dataclass
class TrainConfig:
    """Optimization schedule and data selection."""

    num_epochs: int = 2000
    """N: number of epochs."""
    steps_per_epoch: int = 100
    """M: gradient steps per epoch."""
    batch_size: int = 100
    """Sequences per gradient step."""
    lr: float | None = None
    """If set, overrides the algorithm's main learning rate (`algo_config.lr`)."""
    filter_key: str | None = "train"
    """Demos to train on (None: all; falls back to all when the file has no such key)."""
    valid_filter_key: str | None = "valid"
    """Demos for the validation loss (None or absent: no validation)."""
    valid_batches: int = 10
    """Batches per validation-loss estimate."""
    num_threads: int = 2
    """torch CPU threads."""
    device: str = "cpu"
    """torch device (`cpu`, `cuda`)."""
    save_every_epochs: int = 0
    """Also keep a checkpoint every this many epochs (0: only best, last and evaluated ones)."""
    deterministic: bool = False
    """torch deterministic algorithms (bit-exact resume on CPU)."""
    precision: Precision = Precision.FP32
    """bf16 autocast of encoders, MLP and LSTM trunks (CPUs with AMX, GPUs); heads stay fp32."""
    patience: int = 0
    """Stop once the best rollout success rate has not improved for this many evaluations, or
    has reached 100% (0: run all `num_epochs`, the maximum either way)."""
    min_epochs: int = 0
    """With `patience`: never stop before this epoch."""

    def __post_init__(self) -> None:
        if self.num_epochs < 1 or self.steps_per_epoch < 1 or self.batch_size < 1:
            raise ValueError("train.num_epochs, train.steps_per_epoch and train.batch_size must be >= 1")
        if self.patience < 0 or self.min_epochs < 0:
            raise ValueError("train.patience and train.min_epochs must be >= 0")
        self.precision = Precision(self.precision)
        if self.precision is Precision.AUTO:
            self.precision = Precision.BF16 if fast_bf16(self.device) else Precision.FP32


MAX_EVAL_WORKERS = 64
"""Rollout worker processes at most (each holds a simulator; more than cores only adds switching)."""
VIDEO_SIZES = (16, 2048)
"""Smallest and largest rollout video frame side (2048: a 12 MB frame, past MuJoCo's usual buffers)."""


@dataclass
class EvalConfig:
    """Rollout evaluation during training."""

    every_epochs: int = 50
    """E: evaluate every this many epochs (and at the last epoch). 0 disables rollouts."""
    episodes: int = 50
    """Rollouts per evaluation."""
    horizon: int = 400
    """Maximum steps per rollout (paper appendix table)."""
    workers: int = 1
    """Parallel rollout worker processes."""
    video_episodes: int = 1
    """Episodes recorded into a video at each evaluation (0: none)."""
    video_camera: str = "agentview"
    """Camera for rollout videos."""
    video_size: int = 256
    """Video frame side in pixels."""
    video_skip: int = 5
    """A video frame every this many steps (robomimic's `experiment.video_skip`, also 5): a
    frame costs ~30 ms on a CPU renderer, six policy steps' worth. Written at 20 fps, so a video
    plays at `video_skip` times real time, as robomimic's do."""

    def __post_init__(self) -> None:
        if self.every_epochs < 0 or self.episodes < 0 or self.horizon < 1 or self.workers < 1:
            raise ValueError("eval.every_epochs/episodes must be >= 0, eval.horizon and eval.workers >= 1")
        if self.workers > MAX_EVAL_WORKERS:
            raise ValueError(f"eval.workers={self.workers}: at most {MAX_EVAL_WORKERS} rollout processes")
        if not VIDEO_SIZES[0] <= self.video_size <= VIDEO_SIZES[1]:
            raise ValueError(
                f"eval.video_size={self.video_size}: give a frame side from {VIDEO_SIZES[0]} to {VIDEO_SIZES[1]} pixels"
            )
        if self.video_skip < 1:
            raise ValueError("eval.video_skip must be >= 1 (1: a frame at every step)")


@dataclass
class RunConfig:
    """One training run: (config, dataset, seed) determine it."""

    algo: str = "bc_rnn"
    """Registered algorithm name."""
    dataset: str = ""
    """Path of the HDF5 dataset."""
    seed: int = 0
    """Seed of model init, sampling and rollouts."""
    out_dir: str = ""
    """Run folder."""
    preset: DatasetType = DatasetType.PH
    """Paper hyperparameter preset (dataset type)."""
    obs_space: ObsSpace = ObsSpace.LOW_DIM
    """Observation space of the preset."""
    profile: Profile = Profile.QUICK
    """Training length profile that was applied."""
    train: TrainConfig = field(default_factory=TrainConfig)
    """Optimization."""
    eval: EvalConfig = field(default_factory=EvalConfig)
    """Rollouts."""
    obs: ObsConfig = field(default_factory=ObsConfig)
    """Observation keys."""
    algo_config: Any = None
    """The algorithm's own typed config (resolved from the registry)."""

    def __post_init__(self) -> None:
        if not 0 <= self.seed < 2**32:
            raise ValueError(f"seed={self.seed}: give a seed from 0 to 2**32 - 1")

    def to_json(self) -> dict[str, Any]:
        return to_dict(self)

    def save(self, path: Path) -> None:
        from demolearn.fileio import atomic_write_text

        atomic_write_text(path, json.dumps(self.to_json(), indent=2))

    @classmethod
    def from_json(cls, data: dict[str, Any], source: str = "config") -> RunConfig:
        if not isinstance(data, dict):
            raise DemolearnError(
                f"the {source} is {type(data).__name__}, not a JSON object", "pass a config.json written by demolearn"
            )
        data = dict(data)
        algo_data = data.pop("algo_config", None) or {}
        if not isinstance(algo_data, dict):
            raise DemolearnError(
                f"algo_config is {type(algo_data).__name__}, not a JSON object",
                "pass a config.json written by demolearn",
                key="algo_config",
            )
        cfg = from_dict(cls, data)
        from demolearn.algos.base import get_algo  # torch: not needed to parse a config

        algo_cls = get_algo(cfg.algo)
        return dataclasses.replace(cfg, algo_config=from_dict(algo_cls.config_cls, algo_data, "algo_config."))

    @classmethod
    def load(cls, path: Path) -> RunConfig:
        p = Path(path)
        if not p.is_file():
            raise DemolearnError("config file not found", "pass RUN_DIR/config.json", path=p)
        try:
            data = json.loads(p.read_text())
        except json.JSONDecodeError as exc:
            raise DemolearnError(f"not valid JSON ({exc})", "fix or regenerate the config", path=p) from exc
        try:
            return cls.from_json(data)
        except DemolearnError as exc:
            raise DemolearnError(str(exc), path=p) from exc


def profile_values(profile: Profile, obs_space: ObsSpace, horizon: int) -> dict[str, Any]:
    """Train / eval settings of a profile (paper section 3.3 and appendix D)."""
    if profile is Profile.PAPER:
        if obs_space is ObsSpace.LOW_DIM:
            train = {"num_epochs": 2000, "steps_per_epoch": 100}
            ev = {"every_epochs": 50}
        else:
            train = {"num_epochs": 600, "steps_per_epoch": 500}
            ev = {"every_epochs": 20}
        return {"train": train, "eval": {**ev, "episodes": 50, "horizon": horizon}}
    if profile is Profile.CONVERGE:  # the paper's length as the most, stopped when done
        if obs_space is ObsSpace.LOW_DIM:
            train = {"num_epochs": 2000, "steps_per_epoch": 100, "patience": 5, "min_epochs": 100}
            ev = {"every_epochs": 10}
        else:
            train = {"num_epochs": 3000, "steps_per_epoch": 100, "patience": 5, "min_epochs": 200}
            ev = {"every_epochs": 20}
        return {"train": train, "eval": {**ev, "episodes": 20, "horizon": horizon}}
    # quick: sized for a 2-core CPU machine (minutes, not days)
    if obs_space is ObsSpace.LOW_DIM:
        return {
            "train": {"num_epochs": 30, "steps_per_epoch": 100},
            "eval": {"every_epochs": 10, "episodes": 20, "horizon": horizon},
        }
    return {
        "train": {"num_epochs": 20, "steps_per_epoch": 100, "batch_size": 16},
        "eval": {"every_epochs": 10, "episodes": 10, "horizon": horizon},
    }


E = TypeVar("E", bound=Enum)


def _choice(enum: type[E], value: E | str, key: str) -> E:
    try:
        return enum(value)
    except ValueError:
        raise DemolearnError(f"{value!r} is not a {key}", f"use one of {[e.value for e in enum]}", key=key) from None


def resolve_config(
    *,
    algo: str,
    dataset: str,
    seed: int = 0,
    out_dir: str = "",
    preset: DatasetType | str = DatasetType.PH,
    obs_space: ObsSpace | str = ObsSpace.LOW_DIM,
    profile: Profile | str = Profile.QUICK,
    task: str | None = None,
    obs_variant: ObsVariant | str = ObsVariant.DEFAULT,
    obs: ObsConfig | None = None,
    overrides: list[tuple[str, str]] | None = None,
) -> RunConfig:
    """Build a RunConfig: defaults + the task's + the profile's + the algorithm's preset + overrides.

    `task` (the dataset's; None: unknown) gives the rollout horizon for the dataset type (400 for an
    unknown task) and the paper's observation keys for `obs_space` and `obs_variant` (Lift's for an
    unknown task, `default_obs`); `obs` replaces those keys.
    """
    from demolearn.algos.base import get_algo

    preset, obs_space, profile = (
        _choice(DatasetType, preset, "preset"),
        _choice(ObsSpace, obs_space, "obs_space"),
        _choice(Profile, profile, "profile"),
    )
    horizon = get_task(task).horizon(preset) if task else 400
    obs = obs or default_obs(task, obs_space, obs_variant)
    algo_cls = get_algo(algo)
    found = find_preset(algo_cls.presets, obs_space, preset, profile)
    algo_cfg: Any = from_dict(
        algo_cls.config_cls, merge_dict(to_dict(algo_cls.config_cls()), found.algo), "algo_config."
    )
    values = profile_values(profile, obs_space, horizon)
    train = from_dict(
        TrainConfig, merge_dict(merge_dict(to_dict(TrainConfig()), values["train"]), found.train), "train."
    )
    ev = from_dict(EvalConfig, merge_dict(to_dict(EvalConfig()), values["eval"]), "eval.")
    try:
        cfg = RunConfig(
            algo=algo,
            dataset=dataset,
            seed=seed,
            out_dir=out_dir,
            preset=preset,
            obs_space=obs_space,
            profile=profile,
            train=train,
            eval=ev,
            obs=obs,
            algo_config=algo_cfg,
        )
    except ValueError as exc:
        raise DemolearnError(str(exc), "change that value", key="seed") from exc
    return with_overrides(cfg, overrides or [])


def with_overrides(cfg: RunConfig, overrides: list[tuple[str, str]]) -> RunConfig:
    """`cfg` with `--set key=value` overrides applied, `train.lr` carried into the algorithm's config."""
    for key, value in overrides:
        cfg = apply_override(cfg, key, value)
    if cfg.train.lr is not None:
        if not hasattr(cfg.algo_config, "lr"):
            raise DemolearnError(
                f"train.lr does not apply to '{cfg.algo}', which has several learning rates",
                "set them with algo_config.<part>.lr",
                key="train.lr",
            )
        cfg = dataclasses.replace(cfg, algo_config=dataclasses.replace(cfg.algo_config, lr=cfg.train.lr))
    return cfg
