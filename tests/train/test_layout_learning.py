"""Learning test: a robosuite 1.4-stamped file in the legacy `object` layout trains, and its policy
evaluates to success here (the env builds `object` in the file's layout), on Lift and Can.

The files are made the way robomimic's original ones look: generated demos converted to the
legacy layout and stamped `env_version` 1.4.1 with no explicit layout field. On Can, the same
checkpoint rolled out with the other layout's `object` is the control: it must do clearly worse.
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import pytest
import torch

from demolearn.data.layout import convert_layout, dataset_layout
from demolearn.demos.cli import build_dataset
from demolearn.envs.env_args import for_rollouts
from demolearn.envs.object_layout import LAYOUT_FIELD, ObjectLayout
from demolearn.envs.pool import EnvPool
from demolearn.train.build import algo_from_checkpoint
from demolearn.train.checkpoint import load_checkpoint
from demolearn.train.config import RunConfig, resolve_config
from demolearn.train.evaluate import run_rollouts
from demolearn.train.evaluate_checkpoint import evaluate_checkpoint
from demolearn.train.loop import train
from demolearn.train.observations import default_obs

SCHEDULE = [  # BC-RNN at a CI-sized schedule: a smaller LSTM and a 10x larger learning rate than the
    # paper's (400, 1e-4); measured on Can (54 demos, hidden 200): 0.95 of 20 rollouts after 1000 steps
    ("algo_config.rnn_hidden", "200"),
    ("train.lr", "1e-3"),
    ("train.steps_per_epoch", "100"),
]
DEMOS_AND_EPOCHS = {"lift": (30, 6), "can": (60, 10)}
EVAL = [("eval.every_epochs", "0"), ("eval.video_episodes", "0")]


def _legacy_1_4_file(task: str, num_demos: int, tmp_path: Path) -> Path:
    generated = tmp_path / f"{task}_15.hdf5"
    build_dataset(task=task, recipe="ph", num_demos=num_demos, out=generated, seed=2, workers=2, show_progress=False)
    legacy = tmp_path / f"{task}_legacy.hdf5"
    convert_layout(generated, legacy, ObjectLayout.LEGACY, show_progress=False)
    with h5py.File(legacy, "r+") as f:  # stamped as robosuite 1.4 wrote it: a version, no layout field
        env_args = json.loads(f["data"].attrs["env_args"])
        env_args.pop(LAYOUT_FIELD)
        env_args["env_version"] = "1.4.1"
        f["data"].attrs["env_args"] = json.dumps(env_args)
    assert dataset_layout(legacy) is ObjectLayout.LEGACY
    return legacy


@pytest.mark.slow
@pytest.mark.parametrize("task", ["lift", "can"])
def test_legacy_file_trains_and_evaluates(task: str, tmp_path: Path) -> None:
    num_demos, epochs = DEMOS_AND_EPOCHS[task]
    dataset = _legacy_1_4_file(task, num_demos, tmp_path)
    cfg = resolve_config(
        algo="bc_rnn",
        dataset=str(dataset),
        seed=0,
        out_dir=str(tmp_path / "run"),
        preset="ph",
        obs=default_obs(task, "low_dim"),
        overrides=[*SCHEDULE, ("train.num_epochs", str(epochs)), *EVAL],
    )
    result = train(cfg, show_progress=False)
    last = result.run_dir / "checkpoints" / "last.pt"
    ckpt = load_checkpoint(last)
    assert ckpt.env_args is not None and ckpt.env_args[LAYOUT_FIELD] == "legacy"  # the layout travels
    ev = evaluate_checkpoint(last, episodes=20, workers=2, seed=7000, show_progress=False)
    assert ev.success_rate >= 0.8, f"BC-RNN on a legacy {task} file reached only {ev.success_rate:.2f}"
    if task == "can":  # control: the same policy fed robosuite 1.5's field order
        config = RunConfig.from_json(ckpt.metadata["config"])
        torch.manual_seed(7000)
        wrong = {**ckpt.env_args, LAYOUT_FIELD: ObjectLayout.ROBOSUITE_1_5.value}
        with EnvPool(for_rollouts(wrong, config.obs.rgb), 2) as pool:
            bad = run_rollouts(
                algo_from_checkpoint(ckpt),
                pool,
                episodes=20,
                horizon=config.eval.horizon,
                seed=7000,
                show_progress=False,
            )
        assert bad.success_rate <= ev.success_rate - 0.4, (ev.success_rate, bad.success_rate)
