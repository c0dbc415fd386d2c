"""Learning tests: BC-RNN, IQL and TD3-BC trained briefly on real generated Lift demos solve the real task.

One 100-demo Lift PH dataset (scripted proficient demos, with the dataset's rewards and dones) is
generated once for the module. Each run selects its best checkpoint on 10 rollouts, which is then
evaluated on 20 rollouts from fresh initial states.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from demolearn.demos.dataset_build import build_dataset
from demolearn.train.config import resolve_config
from demolearn.train.evaluate_checkpoint import evaluate_checkpoint
from demolearn.train.loop import train
from demolearn.train.setup import default_obs

LEARNING_SCHEDULE = [
    # A smaller LSTM and a larger learning rate than the paper's (400, 1e-4) keep this test to a
    # few minutes on a 2-core CPU: measured here, this setting reached 10/10 after 500 steps.
    ("algo_config.rnn_hidden", "128"),
    ("train.lr", "1e-3"),
    ("train.num_epochs", "8"),
    ("train.steps_per_epoch", "100"),
    ("eval.every_epochs", "4"),
    ("eval.episodes", "10"),
    ("eval.workers", "2"),
    ("eval.video_episodes", "0"),
]


OFFLINE_RL_SCHEDULE = [
    # 1000 steps, selected on 10 rollouts after 500 and after 1000 steps
    ("train.num_epochs", "10"),
    ("train.steps_per_epoch", "100"),
    ("eval.every_epochs", "5"),
    ("eval.episodes", "10"),
    ("eval.workers", "2"),
    ("eval.video_episodes", "0"),
]
IQL_SCHEDULE = [
    # robomimic's IQL preset (batch 100) with a 10x larger actor learning rate (1e-3) to fit the budget
    ("algo_config.actor_lr", "1e-3"),
    *OFFLINE_RL_SCHEDULE,
]
TD3_BC_SCHEDULE = [
    # robomimic's TD3-BC preset as it is (batch 256, learning rates 3e-4)
    *OFFLINE_RL_SCHEDULE,
]


@pytest.fixture(scope="module")
def lift_ph(tmp_path_factory: pytest.TempPathFactory) -> Path:
    dataset = tmp_path_factory.mktemp("lift") / "lift_ph.hdf5"
    build_dataset(task="lift", recipe="ph", num_demos=100, out=dataset, seed=1, workers=2, show_progress=False)
    return dataset


def _train_and_evaluate(algo: str, schedule: list[tuple[str, str]], dataset: Path,
                        run: Path) -> tuple[float, dict[str, Any]]:
    cfg = resolve_config(algo=algo, dataset=str(dataset), seed=0, out_dir=str(run), preset="ph",
                         obs=default_obs("lift", "low_dim"), overrides=schedule)
    result = train(cfg, show_progress=False)
    assert result.summary["best_success_rate"] is not None
    # fresh initial states, not the ones used for selection
    ev = evaluate_checkpoint(result.best_checkpoint, episodes=20, workers=2, seed=5000, show_progress=False)
    return ev.success_rate, result.summary


@pytest.mark.slow
def test_bc_rnn_learns_lift(lift_ph: Path, tmp_path: Path) -> None:
    rate, summary = _train_and_evaluate("bc_rnn", LEARNING_SCHEDULE, lift_ph, tmp_path / "run")
    assert rate >= 0.8, f"BC-RNN reached only {rate:.2f} on Lift ({summary})"


@pytest.mark.slow
def test_iql_learns_lift(lift_ph: Path, tmp_path: Path) -> None:
    rate, summary = _train_and_evaluate("iql", IQL_SCHEDULE, lift_ph, tmp_path / "run")
    assert rate >= 0.8, f"IQL reached only {rate:.2f} on Lift ({summary})"


@pytest.mark.slow
def test_td3_bc_learns_lift(lift_ph: Path, tmp_path: Path) -> None:
    rate, summary = _train_and_evaluate("td3_bc", TD3_BC_SCHEDULE, lift_ph, tmp_path / "run")
    assert rate >= 0.8, f"TD3-BC reached only {rate:.2f} on Lift ({summary})"
