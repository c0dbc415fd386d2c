"""One training run, top to bottom: a function of (config, dataset, seed) that returns a result.

`train(config)` loads the dataset into memory, builds the algorithm, runs N epochs of M gradient
steps, logs train / validation loss, evaluates every E epochs with rollouts, keeps checkpoints
(best success, last, every evaluated epoch) and writes `summary.json`. It can run in a worker
process; `train(config, resume=True)` continues a killed run from its last checkpoint, bit for
bit (`TrainerState`), refusing a changed config or dataset.

Each epoch: gradient steps (a non-finite loss stops the run, `last.pt` keeps the last good
epoch) -> validation loss -> rollouts and the evaluated checkpoint -> log line -> `last.pt`.
"""

from __future__ import annotations

import logging
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from demolearn.algos.base import Algo, get_algo
from demolearn.configs import to_dict
from demolearn.data.arrays import DemoArrays, low_dim_stats
from demolearn.data.sampler import SequenceSampler
from demolearn.envs.env_args import for_rollouts, rollouts_unavailable
from demolearn.envs.object_layout import with_layout
from demolearn.errors import DemolearnError
from demolearn.fileio import atomic_copy, atomic_write_text, sha256_file
from demolearn.progress import progress
from demolearn.train import faults
from demolearn.train.build import build_algo
from demolearn.train.checkpoint import load_checkpoint, save_checkpoint
from demolearn.train.config import RunConfig, check_device, check_precision
from demolearn.train.inputs import Split, load_split, preflight
from demolearn.train.logger import RunLogger
from demolearn.train.run_folder import RunFolder, read_run
from demolearn.train.selection import stop_reason, summarize
from demolearn.train.state import History, TrainerState, strict_json

log = logging.getLogger(__name__)

CHANGEABLE_ON_RESUME = (
    "out_dir",
    "dataset",
    "train.num_epochs",
    "train.num_threads",
    "eval.workers",
    "train.patience",
    "train.min_epochs",
)
"""Config keys a resumed run may change: how long it runs and where, not what it computes (the
dataset may move: its bytes are checked by sha256 instead)."""


class TrainingDiverged(DemolearnError):
    """A loss became NaN or infinite."""


@dataclass
class RunResult:
    """What a finished run returns (also written to `summary.json`)."""

    run_dir: Path
    summary: dict[str, Any]

    @property
    def best_checkpoint(self) -> Path:
        return read_run(self.run_dir).checkpoint_path("best")


@dataclass
class _Run:
    """What the epochs work on (built once per process)."""

    config: RunConfig
    folder: RunFolder
    algo: Algo
    sampler: SequenceSampler
    valid_data: DemoArrays | None
    env_args: dict[str, Any] | None
    no_rollout: str | None
    """Why rollouts are off (None: they are on)."""
    meta: dict[str, Any]
    """Checkpoint metadata of every save: the config and the dataset's sha256."""


def train(config: RunConfig, *, resume: bool = False, force: bool = False, show_progress: bool = True) -> RunResult:
    """Run (or resume) one training run and return its summary.

    A new run needs an empty (or missing) `config.out_dir`; `force` clears an existing one.
    """
    check_device(config.train)
    check_precision(config.train)
    split = preflight(config)  # the dataset and the config agree, before anything is written
    folder = RunFolder(Path(config.out_dir), resume=resume, force=force)
    try:
        return _train(config, split, folder, resume, show_progress)
    except BaseException:
        folder.discard_if_unstarted()  # a run that never started leaves no folder the next `train` refuses
        raise
    finally:
        folder.release()


def _train(config: RunConfig, split: Split, folder: RunFolder, resume: bool, show_progress: bool) -> RunResult:
    torch.set_num_threads(config.train.num_threads)
    if config.train.deterministic:
        # cuBLAS is deterministic only with a fixed workspace, read when CUDA makes its first handle
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        torch.use_deterministic_algorithms(True)
    torch.manual_seed(config.seed)
    run = _setup(config, split, folder)
    state = _start(run, resume)
    config.save(folder.record.config_path)
    logger = RunLogger(folder.path, first_epoch=state.epoch + 1)
    evaluator = _Evaluator(run, show_progress)
    stop = _stop_reason(config, state.history, state.epoch)  # a resumed run that had already stopped
    try:
        for epoch in range(state.epoch + 1, config.train.num_epochs + 1):
            if stop is not None:
                break
            metrics = _train_epoch(run, state.history, epoch, show_progress)
            metrics.update(evaluator.evaluate_and_checkpoint(state.history, epoch))
            logger.log(epoch, metrics)
            faults.kill_point(epoch, "logged")
            state = TrainerState.capture(epoch, state.history, run.sampler.state_dict())
            save_checkpoint(
                folder.last,
                run.algo,
                env_args=run.env_args,
                epoch=epoch,
                trainer_state=state.to_checkpoint(),
                **run.meta,
            )
            faults.kill_point(epoch, "saved")
            stop = _stop_reason(config, state.history, epoch)
    finally:
        evaluator.close()
        logger.close()
    return _summarise(run, state.history, stop or "num_epochs")


def _stop_reason(config: RunConfig, history: History, epoch: int) -> str | None:
    return stop_reason(config.train.patience, config.train.min_epochs, history, epoch)


def _setup(config: RunConfig, split: Split, folder: RunFolder) -> _Run:
    """Data in memory, the algorithm, the sampler, and whether rollouts can run."""
    keys = tuple(config.obs.low_dim) + tuple(config.obs.rgb)
    train_data, valid_data = load_split(config, split, keys, get_algo(config.algo).needs_next_obs)
    stats = low_dim_stats(train_data) if config.obs.normalize else {}
    algo = build_algo(config, train_data.obs_specs(), train_data.action_dim, stats)
    sampler = SequenceSampler(
        train_data,
        seq_length=algo.seq_length,
        batch_size=config.train.batch_size,
        seed=config.seed,
        goal_offset=algo.goal_offset,
        history=algo.seq_history,
    )
    # the layout of `object` the policy trains on travels in its checkpoints (`envs.object_layout`)
    env_args = with_layout(train_data.env_args) if train_data.env_args is not None else None
    wants = bool(config.eval.every_epochs and config.eval.episodes)
    no_rollout = rollouts_unavailable(env_args) if wants else "rollouts off"
    if no_rollout and wants:
        log.warning("rollouts disabled: %s; policies are selected by the last checkpoint", no_rollout)
    meta = {"config": config.to_json(), "dataset_sha256": sha256_file(config.dataset)}
    return _Run(config, folder, algo, sampler, valid_data, env_args, no_rollout, meta)


def _start(run: _Run, resume: bool) -> TrainerState:
    """A fresh state, or the one in `last.pt` (after checking the run is the same run)."""
    folder = run.folder
    if not (resume and folder.last.is_file()):
        folder.rewind(0, None)
        return TrainerState(0, History(), run.sampler.state_dict(), torch.get_rng_state())
    ckpt = load_checkpoint(folder.last)
    _check_same_run(run, ckpt.metadata)
    if ckpt.trainer_state is None:
        raise DemolearnError("has no trainer state", "resume from a last.pt written by train", path=folder.last)
    state = TrainerState.from_checkpoint(ckpt.trainer_state, ckpt.epoch)
    run.algo.load_state_dict(ckpt.algo_state, with_optimizers=True)
    run.sampler.load_state_dict(state.sampler)
    state.restore_rng()
    folder.rewind(state.epoch, state.history.best_epoch)
    return state


def _flat(data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in data.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _check_same_run(run: _Run, saved_meta: dict[str, Any]) -> None:
    """A resumed run must train on the same bytes with the same settings as the run it continues."""
    path = run.folder.last
    saved_sha = saved_meta.get("dataset_sha256")
    if saved_sha is not None and saved_sha != run.meta["dataset_sha256"]:
        raise DemolearnError(
            f"the dataset {run.config.dataset} changed since this run started (sha256 "
            f"{saved_sha[:12]} -> {run.meta['dataset_sha256'][:12]})",
            "train a new run on it (another --out), or restore the original file",
            path=path,
            key="dataset_sha256",
        )
    old, new = _flat(to_dict(RunConfig.from_json(saved_meta["config"]))), _flat(run.config.to_json())
    for key in sorted(set(old) | set(new)):
        if key not in CHANGEABLE_ON_RESUME and old.get(key) != new.get(key):
            raise DemolearnError(
                f"resuming with {key}={new.get(key)!r}, but the run was trained with {old.get(key)!r}",
                f"resume without changing it (a resumed run may change "
                f"only {', '.join(CHANGEABLE_ON_RESUME[2:])}), or train a new run",
                path=path,
                key=key,
            )


def _train_epoch(run: _Run, history: History, epoch: int, show_progress: bool) -> dict[str, float]:
    """M gradient steps, then the validation loss; stops at the first non-finite loss."""
    cfg = run.config.train
    t0 = time.time()
    totals: dict[str, float] = {}
    bar = progress(
        total=cfg.steps_per_epoch, desc=f"epoch {epoch}/{cfg.num_epochs}", enabled=show_progress, leave=False
    )
    for step in range(1, cfg.steps_per_epoch + 1):
        faults.kill_point(epoch, f"step{step}")
        batch = faults.poison(run.sampler.sample().to(run.algo.device), epoch, step)
        for k, v in run.algo.train_step(batch).items():
            if not math.isfinite(v):
                raise TrainingDiverged(
                    f"training diverged at epoch {epoch}, step {step}: {k} is {v}",
                    f"lower the learning rate or check the dataset; checkpoints/last.pt holds epoch {epoch - 1}",
                    path=run.folder.path,
                )
            totals[k] = totals.get(k, 0.0) + v
        bar.update(1)
    bar.close()
    train_s = time.time() - t0
    metrics = {f"train/{k}": v / cfg.steps_per_epoch for k, v in totals.items()}
    metrics["train/steps_per_s"] = cfg.steps_per_epoch / train_s
    history.train_s[epoch] = train_s
    history.train_loss[epoch] = metrics["train/loss"]
    if run.valid_data is not None:
        vloss = validation_loss(run.algo, run.valid_data, run.config)
        metrics["valid/loss"] = history.valid_loss[epoch] = vloss
    return metrics


class _Evaluator:
    """Rollouts of the current weights at evaluated epochs, over one env pool kept for the run."""

    def __init__(self, run: _Run, show_progress: bool) -> None:
        self.run, self.show_progress = run, show_progress
        self._pool: Any = None

    def evaluate_and_checkpoint(self, history: History, epoch: int) -> dict[str, float]:
        run, cfg = self.run, self.run.config
        folder = run.folder
        metrics: dict[str, float] = {}
        if not run.no_rollout and (epoch % cfg.eval.every_epochs == 0 or epoch == cfg.train.num_epochs):
            from demolearn.train.evaluate import rollout_threads, run_rollouts

            pool = self._env_pool()
            with torch.random.fork_rng(), rollout_threads(pool):  # the training generator stays put
                torch.manual_seed(cfg.seed * 100003 + epoch)
                result = run_rollouts(
                    run.algo,
                    pool,
                    episodes=cfg.eval.episodes,
                    horizon=cfg.eval.horizon,
                    seed=cfg.seed * 100003,
                    video_episodes=cfg.eval.video_episodes,
                    video_skip=cfg.eval.video_skip,
                    video_path=folder.video(epoch),
                    desc=f"eval epoch {epoch}",
                    show_progress=self.show_progress,
                )
            metrics = {"eval/success_rate": result.success_rate, "eval/wall_s": result.wall_s}
            if result.success_length is not None:
                metrics["eval/success_length"] = result.success_length
            previous_best = history.best_epoch
            history.success[epoch] = result.success_rate
            history.eval[epoch] = result.to_json()
            save_checkpoint(
                folder.epoch_checkpoint(epoch),
                run.algo,
                env_args=run.env_args,
                epoch=epoch,
                with_optimizers=False,
                extra={"success_rate": result.success_rate},
                **run.meta,
            )
            faults.kill_point(epoch, "evaluated")
            if previous_best is None or result.success_rate > history.success[previous_best]:
                atomic_copy(folder.epoch_checkpoint(epoch), folder.best)
                faults.kill_point(epoch, "best")
        elif cfg.train.save_every_epochs and epoch % cfg.train.save_every_epochs == 0:
            save_checkpoint(
                folder.epoch_checkpoint(epoch),
                run.algo,
                env_args=run.env_args,
                epoch=epoch,
                with_optimizers=False,
                **run.meta,
            )
        return metrics

    def _env_pool(self) -> Any:
        if self._pool is None:
            from demolearn.envs.pool import EnvPool

            cfg, env_args = self.run.config, self.run.env_args
            assert env_args is not None
            render = (cfg.eval.video_camera, cfg.eval.video_size) if cfg.eval.video_episodes else None
            self._pool = EnvPool(for_rollouts(env_args, cfg.obs.rgb), cfg.eval.workers, render=render)
        return self._pool

    def close(self) -> None:
        if self._pool is not None:
            self._pool.close()
            self._pool = None


def _summarise(run: _Run, history: History, stop: str) -> RunResult:
    """`summary.json`; without rollouts the last checkpoint is the selected policy (`best.pt`).

    `stopped` says why training ended ("num_epochs", or early stopping's "solved" / "patience")
    and after which epoch and gradient step."""
    cfg, folder = run.config, run.folder
    if run.no_rollout:
        atomic_copy(folder.last, folder.best)
    summary = summarize(history, rollouts=run.no_rollout is None)
    train_s = sum(history.train_s.values())
    steps = summary["last_epoch"] * cfg.train.steps_per_epoch
    summary.update(
        {
            "algo": cfg.algo,
            "dataset": cfg.dataset,
            "seed": cfg.seed,
            "num_epochs": cfg.train.num_epochs,
            "rollouts_disabled_reason": run.no_rollout,
            "stopped": {"reason": stop, "epoch": summary["last_epoch"], "step": steps},
            "train_s": train_s,
            "train_steps_per_s": steps / train_s if train_s else None,
        }
    )
    atomic_write_text(folder.record.summary_path, strict_json(summary, indent=2))
    return RunResult(folder.path, summary)


@torch.no_grad()
def validation_loss(algo: Algo, data: DemoArrays, config: RunConfig) -> float:
    """Mean loss over a fixed set of validation batches (same batches every epoch)."""
    sampler = SequenceSampler(
        data,
        seq_length=algo.seq_length,
        batch_size=config.train.batch_size,
        seed=12345,
        goal_offset=algo.goal_offset,
        history=algo.seq_history,
    )
    n = max(1, min(config.train.valid_batches, len(sampler) // config.train.batch_size or 1))
    losses = [algo.validation_losses(sampler.sample().to(algo.device))["loss"] for _ in range(n)]
    return float(np.mean(losses))
