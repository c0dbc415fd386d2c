"""One training run, top to bottom: a function of (config, dataset, seed) that returns a result.

`train(config)` loads the dataset into memory, builds the algorithm, runs N epochs of M gradient
steps, logs train / validation loss, evaluates every E epochs with rollouts, keeps checkpoints
(best success, last, every evaluated epoch) and writes `summary.json`. It can run in a worker
process; `train(config, resume=True)` continues a killed run from its last checkpoint.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Collection
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from demolearn.algos.base import Algo, get_algo
from demolearn.data.arrays import DemoArrays, load_demo_arrays, low_dim_stats
from demolearn.data.sampler import SequenceSampler
from demolearn.data.validate import Scan, require_valid
from demolearn.envs.object_layout import with_layout
from demolearn.errors import DemolearnError
from demolearn.fileio import atomic_write_text
from demolearn.progress import progress
from demolearn.train.checkpoint import load_checkpoint, save_checkpoint
from demolearn.train.config import Precision, RunConfig, TrainConfig
from demolearn.train.logger import RunLogger
from demolearn.train.selection import summarize

log = logging.getLogger(__name__)


@dataclass
class RunResult:
    """What a finished run returns (also written to `summary.json`)."""

    run_dir: Path
    summary: dict[str, Any]

    @property
    def best_checkpoint(self) -> Path:
        return self.run_dir / "checkpoints" / "best.pt"


def image_encoder_factory(config: RunConfig) -> object:
    """Per-camera image encoder builder for configs with image keys (None for low-dim runs)."""
    if not config.obs.rgb:
        return None
    from demolearn.models.vision import make_image_encoder_factory

    return make_image_encoder_factory(config)


def _load_split(config: RunConfig, split: tuple[str | None, str | None], keys: tuple[str, ...],
                next_obs: bool) -> tuple[DemoArrays, DemoArrays | None]:
    train_key, valid_key = split
    train = load_demo_arrays(config.dataset, keys, filter_key=train_key, next_obs=next_obs, checked=True)
    valid = (load_demo_arrays(config.dataset, keys, filter_key=valid_key, next_obs=next_obs, checked=True)
             if valid_key else None)
    return train, valid


def _can_roll_out(env_args: dict[str, Any] | None) -> str | None:
    """None if rollouts are possible, else the reason they are not."""
    if env_args is None:
        return "the dataset has no env metadata"
    try:
        import robosuite
    except ImportError:
        return "robosuite is not installed"
    if env_args.get("env_name") not in robosuite.ALL_ENVIRONMENTS:
        return f"env '{env_args.get('env_name')}' is not a robosuite env"
    return None


def rollout_env_args(env_args: dict[str, Any], config: RunConfig) -> dict[str, Any]:
    """The dataset's env, with cameras on only if the policy needs them."""
    import copy

    args = copy.deepcopy(env_args)
    kw = args.setdefault("env_kwargs", {})
    cams = [k[: -len("_image")] for k in config.obs.rgb]
    kw["use_camera_obs"] = bool(cams)
    kw["has_offscreen_renderer"] = bool(cams)
    if cams:
        kw["camera_names"] = cams
    return args


def train(config: RunConfig, *, resume: bool = False, show_progress: bool = True) -> RunResult:
    """Run (or resume) one training run and return its summary."""
    from demolearn.envs.pool import EnvPool
    from demolearn.train.evaluate import run_rollouts

    run_dir = Path(config.out_dir)
    ckpt_dir = run_dir / "checkpoints"
    split = split_keys(config.train, preflight(config).masks, config.dataset)  # before anything is written
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(config.train.num_threads)
    if config.train.deterministic:
        torch.use_deterministic_algorithms(True)
    torch.manual_seed(config.seed)
    keys = tuple(config.obs.low_dim) + tuple(config.obs.rgb)
    algo_cls = get_algo(config.algo)

    # ------------------------------------------------------------------ data and model
    train_data, valid_data = _load_split(config, split, keys, algo_cls.needs_next_obs)
    stats = low_dim_stats(train_data) if config.obs.normalize else {}
    algo: Algo = algo_cls(config.algo_config, train_data.obs_specs(), train_data.action_dim, stats,
                          config.train.device, image_encoder_factory=image_encoder_factory(config),
                          bf16=config.train.precision is Precision.BF16)
    sampler = SequenceSampler(train_data, seq_length=algo.seq_length, batch_size=config.train.batch_size,
                              seed=config.seed, goal_offset=algo.goal_offset)
    # the layout of `object` the policy trains on travels in its checkpoints (`envs.object_layout`)
    env_args = with_layout(train_data.env_args) if train_data.env_args is not None else None
    no_rollout = _can_roll_out(env_args) if config.eval.every_epochs and config.eval.episodes else "rollouts off"
    if no_rollout and config.eval.every_epochs and config.eval.episodes:
        log.warning("rollouts disabled: %s; policies are selected by the last checkpoint", no_rollout)
    if env_args is not None and not no_rollout:
        from demolearn.envs.robosuite_env import RobosuiteEnv  # noqa: F401  (validates importability early)

    history: dict[str, Any] = {"train_loss": {}, "valid_loss": {}, "success": {}, "eval": {}}
    start_epoch = 1
    if resume and (ckpt_dir / "last.pt").exists():
        ck = load_checkpoint(ckpt_dir / "last.pt")
        algo.load_state_dict(ck.algo_state, with_optimizers=True)
        assert ck.trainer_state is not None
        ts = ck.trainer_state
        sampler.load_state_dict({"rng": json.loads(ts["sampler_rng"]), "perm": ts["sampler_perm"],
                                 "pos": int(ts["sampler_pos"])})
        torch.set_rng_state(ts["torch_rng"])
        history = json.loads(ts["history"])
        start_epoch = ck.epoch + 1
    config.save(run_dir / "config.json")
    logger = RunLogger(run_dir, resume=resume)

    pool = None
    best = max(history["success"].values(), default=-1.0)
    cfg_json = config.to_json()
    try:
        for epoch in range(start_epoch, config.train.num_epochs + 1):
            t0 = time.time()
            totals: dict[str, float] = {}
            bar = progress(total=config.train.steps_per_epoch, desc=f"epoch {epoch}/{config.train.num_epochs}",
                           enabled=show_progress, leave=False)
            for _ in range(config.train.steps_per_epoch):
                for k, v in algo.train_step(sampler.sample().to(algo.device)).items():
                    totals[k] = totals.get(k, 0.0) + v
                bar.update(1)
            bar.close()
            metrics = {f"train/{k}": v / config.train.steps_per_epoch for k, v in totals.items()}
            train_s = time.time() - t0
            metrics["train/steps_per_s"] = config.train.steps_per_epoch / train_s
            history.setdefault("train_s", {})[str(epoch)] = train_s
            history["train_loss"][str(epoch)] = metrics["train/loss"]
            if valid_data is not None:
                vloss = validation_loss(algo, valid_data, config)
                metrics["valid/loss"] = vloss
                history["valid_loss"][str(epoch)] = vloss

            evaluate_now = not no_rollout and (epoch % config.eval.every_epochs == 0 or epoch == config.train.num_epochs)
            if evaluate_now:
                assert env_args is not None
                if pool is None:
                    pool = EnvPool(rollout_env_args(env_args, config), config.eval.workers,
                                   render=(config.eval.video_camera, config.eval.video_size)
                                   if config.eval.video_episodes else None)
                with torch.random.fork_rng():
                    torch.manual_seed(config.seed * 100003 + epoch)
                    result = run_rollouts(algo, pool, episodes=config.eval.episodes, horizon=config.eval.horizon,
                                          seed=config.seed * 100003, video_episodes=config.eval.video_episodes,
                                          video_path=run_dir / "videos" / f"epoch_{epoch}.mp4",
                                          desc=f"eval epoch {epoch}", show_progress=show_progress)
                metrics["eval/success_rate"] = result.success_rate
                metrics["eval/wall_s"] = result.wall_s
                history["success"][str(epoch)] = result.success_rate
                history["eval"][str(epoch)] = result.to_json()
                save_checkpoint(ckpt_dir / f"epoch_{epoch}.pt", algo, config=cfg_json, env_args=env_args,
                                epoch=epoch, with_optimizers=False, extra={"success_rate": result.success_rate})
                if result.success_rate > best:
                    best = result.success_rate
                    save_checkpoint(ckpt_dir / "best.pt", algo, config=cfg_json, env_args=env_args, epoch=epoch,
                                    with_optimizers=False, extra={"success_rate": result.success_rate})
            if config.train.save_every_epochs and epoch % config.train.save_every_epochs == 0:
                save_checkpoint(ckpt_dir / f"epoch_{epoch}.pt", algo, config=cfg_json, env_args=env_args,
                                epoch=epoch, with_optimizers=False)
            logger.log(epoch, metrics)
            sstate = sampler.state_dict()
            trainer_state = {"sampler_rng": json.dumps(sstate["rng"]), "sampler_perm": sstate["perm"],
                             "sampler_pos": sstate["pos"], "torch_rng": torch.get_rng_state(),
                             "history": json.dumps(history)}
            save_checkpoint(ckpt_dir / "last.pt", algo, config=cfg_json, env_args=env_args, epoch=epoch,
                            trainer_state=trainer_state)
    finally:
        if pool is not None:
            pool.close()
        logger.close()
    if no_rollout:  # no simulator: the last checkpoint is the selected policy
        import shutil

        shutil.copyfile(ckpt_dir / "last.pt", ckpt_dir / "best.pt")
    summary = summarize(history, rollouts=no_rollout is None)
    train_s = sum(history.get("train_s", {}).values())
    summary.update({"algo": config.algo, "dataset": config.dataset, "seed": config.seed,
                    "num_epochs": config.train.num_epochs, "rollouts_disabled_reason": no_rollout,
                    "train_s": train_s, "train_steps_per_s":
                        config.train.num_epochs * config.train.steps_per_epoch / train_s if train_s else None})
    atomic_write_text(run_dir / "summary.json", json.dumps(summary, indent=2))
    return RunResult(run_dir, summary)


@torch.no_grad()
def validation_loss(algo: Algo, data: DemoArrays, config: RunConfig) -> float:
    """Mean loss over a fixed set of validation batches (same batches every epoch)."""
    sampler = SequenceSampler(data, seq_length=algo.seq_length, batch_size=config.train.batch_size,
                              seed=12345, goal_offset=algo.goal_offset)
    n = max(1, min(config.train.valid_batches, len(sampler) // config.train.batch_size or 1))
    losses = [algo.validation_losses(sampler.sample().to(algo.device))["loss"] for _ in range(n)]
    return float(np.mean(losses))


def preflight(config: RunConfig) -> Scan:
    """Validate the dataset with the validator `dataset validate` runs, then check the config's keys.

    Stops with one line on the first problem of any demo (train and validation demos alike), a
    file without observations, or an observation key the dataset lacks. Images are checked by
    shape and dtype here and decompressed by the loader.
    """
    sc = require_valid(config.dataset, full=False)
    if sc.raw:
        raise DemolearnError("has no observations", "run `demolearn dataset extract-obs`",
                             path=config.dataset, key=f"data/{sc.demos[0].name}/obs")
    for k in tuple(config.obs.low_dim) + tuple(config.obs.rgb):
        if k not in sc.obs:
            raise DemolearnError(f"observation key missing (has {sorted(sc.obs)})",
                                 "pick keys the dataset has with --set obs.low_dim=..., or re-extract",
                                 path=config.dataset, key=f"data/{sc.demos[0].name}/obs/{k}")
    return sc


def split_keys(train: TrainConfig, masks: Collection[str], path: str) -> tuple[str | None, str | None]:
    """The (train, validation) filter keys to load, or one line saying why the file does not fit.

    A filter key that is set and missing is an error, except the defaults (`train` / `valid`) on a
    file that has no train key: then every demo trains and nothing validates, as robomimic does for
    a file without filter keys, unless the file has the validation key (training on all demos would
    train on the validation demos).
    """
    default = TrainConfig()
    train_key, valid_key = train.filter_key, train.valid_filter_key
    fix = f"use one of {sorted(masks) or '(none)'}, or make them with `demolearn dataset split`"
    for name, key, field in (("train", train_key, "filter_key"), ("validation", valid_key, "valid_filter_key")):
        if key is not None and key not in masks and key != getattr(default, field):
            raise DemolearnError(f"no {name} filter key '{key}' (train.{field})", fix, path=path, key=f"mask/{key}")
    if train_key is not None and train_key not in masks:
        if valid_key is not None and valid_key in masks:
            raise DemolearnError(f"has the validation filter key '{valid_key}' but no train key '{train_key}': "
                                 "training on all demos would train on the validation demos", fix, path=path,
                                 key=f"mask/{train_key}")
        log.warning("%s has no filter key '%s': training on all demos, no validation loss", path, train_key)
        return None, None
    return train_key, valid_key if valid_key in masks else None
