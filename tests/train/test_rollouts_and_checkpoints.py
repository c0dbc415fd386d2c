"""Checkpoints rebuild the policy alone; rollouts survive crashes; datasets without a simulator train."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from demolearn.algos.base import get_algo
from demolearn.envs.pool import EnvPool
from demolearn.train.build import algo_from_checkpoint
from demolearn.train.checkpoint import load_checkpoint
from demolearn.train.config import resolve_config
from demolearn.train.evaluate import run_rollouts
from demolearn.train.loop import train
from demolearn.train.observations import default_obs

SMALL = [
    ("train.num_epochs", "2"),
    ("train.steps_per_epoch", "5"),
    ("train.batch_size", "8"),
    ("eval.every_epochs", "2"),
    ("eval.episodes", "2"),
    ("eval.horizon", "15"),
    ("eval.video_episodes", "1"),
    ("algo_config.rnn_hidden", "32"),
]


def _cfg(dataset: Path, out: Path, algo: str = "bc_rnn", extra: list[tuple[str, str]] | None = None):
    over = SMALL if algo == "bc_rnn" else [o for o in SMALL if not o[0].startswith("algo_config")]
    return resolve_config(
        algo=algo,
        dataset=str(dataset),
        out_dir=str(out),
        obs=default_obs("lift", "low_dim"),
        overrides=over + (extra or []),
    )


def test_run_folder_checkpoint_reload_and_identical_actions(lift_dataset: Path, tmp_path: Path) -> None:
    result = train(_cfg(lift_dataset, tmp_path / "run"), show_progress=False)
    run = result.run_dir
    for name in (
        "config.json",
        "log.jsonl",
        "summary.json",
        "checkpoints/best.pt",
        "checkpoints/last.pt",
        "videos/epoch_2.mp4",
    ):
        assert (run / name).exists(), name
    summary = json.loads((run / "summary.json").read_text())
    for key in (
        "best_success_rate",
        "best_epoch",
        "last_success_rate",
        "success_by_epoch",
        "valid_loss_by_epoch",
        "lowest_valid_loss_success_rate",
    ):
        assert key in summary
    lines = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines()]
    assert [x["epoch"] for x in lines] == [1, 2] and "valid/loss" in lines[0]

    ckpt = load_checkpoint(run)  # a folder means its best checkpoint
    assert ckpt.path.name == "best.pt" and ckpt.env_args["env_name"] == "Lift"
    a, b = algo_from_checkpoint(ckpt), algo_from_checkpoint(load_checkpoint(run / "checkpoints" / "best.pt"))
    obs = {
        "robot0_eef_pos": torch.randn(3, 3),
        "robot0_eef_quat": torch.randn(3, 4),
        "robot0_gripper_qpos": torch.randn(3, 2),
        "object": torch.randn(3, 10),
    }
    a.reset(3)
    b.reset(3)
    for _ in range(3):
        torch.manual_seed(0)
        x = a.act(obs)
        torch.manual_seed(0)
        torch.testing.assert_close(x, b.act(obs), rtol=0, atol=0)


def test_eval_command_prints_each_episode_length(
    lift_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from demolearn.cli import main

    run = train(_cfg(lift_dataset, tmp_path / "run"), show_progress=False).run_dir
    assert main(["eval", str(run), "--episodes", "3", "--horizon", "12", "--seed", "3"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["episodes"] == 3 and len(out["lengths"]) == 3
    assert all(1 <= n <= 12 for n in out["lengths"])
    # a 2-epoch policy does not lift the cube in 12 steps: no success, so no pace
    assert out["success_rate"] == 0.0 and out["success_length"] is None
    # a video holds the recorded episode's first frame and one every --video-skip steps
    import imageio.v3 as iio

    for skip, frames in (("4", 1 + 12 // 4), ("1", 1 + 12)):
        video = tmp_path / f"skip{skip}.mp4"
        assert (
            main(
                [
                    "eval",
                    str(run),
                    "--episodes",
                    "2",
                    "--horizon",
                    "12",
                    "--seed",
                    "3",
                    "--video",
                    str(video),
                    "--video-episodes",
                    "1",
                    "--video-skip",
                    skip,
                ]
            )
            == 0
        )
        capsys.readouterr()
        assert sum(1 for _ in iio.imiter(video)) == frames, skip


class _NaNPolicy:
    """Wraps a real algorithm but emits a non-finite action on every 2nd episode's first step."""

    def __init__(self, algo) -> None:  # type: ignore[no-untyped-def]
        self.algo, self.obs_specs, self.calls = algo, algo.obs_specs, 0

    def reset(self, n: int) -> None:
        self.algo.reset(n)

    def reset_env(self, i: int) -> None:
        self.algo.reset_env(i)

    def act(self, obs):  # type: ignore[no-untyped-def]
        out = self.algo.act(obs)
        self.calls += 1
        if self.calls == 1:
            out[0] = float("nan")
        return out


def test_crashed_simulation_is_a_failed_episode(lift_dataset: Path, caplog: pytest.LogCaptureFixture) -> None:
    with h5py.File(lift_dataset) as f:
        env_args = json.loads(f["data"].attrs["env_args"])
    cls = get_algo("bc")
    from demolearn.data.arrays import load_demo_arrays

    data = load_demo_arrays(lift_dataset, default_obs("lift", "low_dim").low_dim)
    algo = cls(cls.config_cls(actor_layers=(32,)), data.obs_specs(), 7, {})
    with EnvPool(env_args, 1) as pool, caplog.at_level(logging.WARNING):
        res = run_rollouts(_NaNPolicy(algo), pool, episodes=3, horizon=10, show_progress=False)  # type: ignore[arg-type]
    assert res.crashes == 1 and res.successes[0] is False and res.episodes == 3
    assert res.lengths[1] == 10 and res.lengths[2] == 10  # the other episodes ran on
    assert any("crashed" in r.message for r in caplog.records)


def test_dataset_without_simulator_trains_with_last_checkpoint(lift_dataset: Path, tmp_path: Path) -> None:
    real = tmp_path / "real_robot.hdf5"
    shutil.copyfile(lift_dataset, real)
    with h5py.File(real, "a") as f:
        del f["data"].attrs["env_args"]
    result = train(_cfg(real, tmp_path / "run", algo="bc"), show_progress=False)
    s = result.summary
    assert s["rollouts"] is False and s["best_success_rate"] is None
    assert "env metadata" in s["rollouts_disabled_reason"]
    ckpt = load_checkpoint(result.run_dir)
    assert ckpt.env_args is None and ckpt.epoch == 2
    algo = algo_from_checkpoint(ckpt)
    act = algo.act(
        {
            "robot0_eef_pos": torch.zeros(1, 3),
            "robot0_eef_quat": torch.zeros(1, 4),
            "robot0_gripper_qpos": torch.zeros(1, 2),
            "object": torch.zeros(1, 10),
        }
    )
    assert act.shape == (1, 7) and np.isfinite(act.numpy()).all()


def test_success_length_averages_successful_episodes_only() -> None:
    from demolearn.train.evaluate import EvalResult

    res = EvalResult(
        success_rate=2 / 3,
        episodes=3,
        successes=[True, False, True],
        lengths=[120, 400, 180],
        crashes=0,
        wall_s=1.0,
        env_steps=700,
    )
    assert res.success_length == 150.0
    none = EvalResult(
        success_rate=0.0, episodes=1, successes=[False], lengths=[400], crashes=0, wall_s=1.0, env_steps=400
    )
    assert none.success_length is None
