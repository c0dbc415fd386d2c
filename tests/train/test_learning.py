"""Learning tests: BC-RNN, BC with a deterministic head, BC-Transformer, Diffusion Policy, IQL and TD3-BC trained briefly on real generated Lift demos solve the real task."""

from __future__ import annotations

from pathlib import Path

import pytest

from demolearn.demos.cli import build_dataset
from demolearn.train.config import resolve_config
from demolearn.train.evaluate_checkpoint import evaluate_checkpoint
from demolearn.train.loop import train
from demolearn.train.observations import default_obs


def lift_schedule(settings: list[tuple[str, str]], *, epochs: int, eval_every: int) -> list[tuple[str, str]]:
    """An algorithm's settings, then `epochs` x 100 steps with 10 selection rollouts every `eval_every`
    epochs (2 workers, no video), stopped at the first evaluation at 10/10. Selection keeps the earliest
    of the best and training does not depend on when the run stops, so a run stopped there selects the
    checkpoint the whole schedule would; `train.patience` past the run's evaluation count lets only
    "solved" stop it."""
    return [
        *settings,
        ("train.num_epochs", str(epochs)),
        ("train.steps_per_epoch", "100"),
        ("eval.every_epochs", str(eval_every)),
        ("eval.episodes", "10"),
        ("eval.workers", "2"),
        ("eval.video_episodes", "0"),
        ("train.patience", str(epochs)),
    ]


LEARNING_SCHEDULE = lift_schedule(
    [
        # A smaller LSTM and a larger learning rate than the paper's (400, 1e-4) keep this test to a
        # few minutes on a 2-core CPU: measured here, this setting reached 10/10 after 500 steps.
        ("algo_config.rnn_hidden", "128"),
        ("train.lr", "1e-3"),
    ],
    epochs=8,
    eval_every=4,
)


@pytest.fixture(scope="module")
def lift_ph100(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """100 scripted proficient Lift demos (built once for the learning tests)."""
    dataset = tmp_path_factory.mktemp("lift") / "lift_ph.hdf5"
    build_dataset(task="lift", recipe="ph", num_demos=100, out=dataset, seed=1, workers=2, show_progress=False)
    return dataset


def assert_learns_lift(
    algo: str, label: str, dataset: Path, out: Path, schedule: list[tuple[str, str]], threshold: float
) -> None:
    """Train on the PH preset (quick profile + schedule), then roll out the best checkpoint on 20
    fresh initial states (seed 5000, not the ones used for selection) and assert the success rate."""
    cfg = resolve_config(
        algo=algo,
        dataset=str(dataset),
        seed=0,
        out_dir=str(out / "run"),
        preset="ph",
        profile="quick",
        obs=default_obs("lift", "low_dim"),
        overrides=schedule,
    )
    result = train(cfg, show_progress=False)
    assert result.summary["best_success_rate"] is not None
    ev = evaluate_checkpoint(result.best_checkpoint, episodes=20, workers=2, seed=5000, show_progress=False)
    assert ev.success_rate >= threshold, f"{label} reached only {ev.success_rate:.2f} on Lift ({result.summary})"


@pytest.mark.slow
def test_bc_rnn_learns_lift(lift_ph100: Path, tmp_path: Path) -> None:
    assert_learns_lift("bc_rnn", "BC-RNN", lift_ph100, tmp_path, LEARNING_SCHEDULE, 0.8)


BC_DETERMINISTIC_SCHEDULE = lift_schedule(
    [
        # BC with a deterministic head (MSE), the paper's MLP and learning rate, 1000 steps. Measured
        # here on 200 Lift PH demos: 1.00 at epochs 10 / 20 / 30; on the recipe-1 data, whose operator
        # waited at rest before closing the gripper, 0.30 / 0.25 / 0.50 (docs/datasets.md).
        ("algo_config.head.kind", "deterministic"),
    ],
    epochs=10,
    eval_every=10,
)


@pytest.mark.slow
def test_bc_deterministic_head_learns_lift(lift_ph100: Path, tmp_path: Path) -> None:
    """A unimodal head learns PH data: the PH operator's close command is decided by the current state."""
    assert_learns_lift("bc", "BC (deterministic head)", lift_ph100, tmp_path, BC_DETERMINISTIC_SCHEDULE, 0.8)


DIFFUSION_SCHEDULE = lift_schedule(
    [
        # A U-Net of (32, 64, 128) (1/4 of the quick profile's widths), DDIM with 10 steps (the quick
        # profile's), a larger learning rate and a shorter warm-up than robomimic's (1e-4, 500 steps),
        # the cosine decay over this run's 2000 steps. Training is deterministic across machines (CI's
        # losses matched this machine's to the last digit). At 1500 steps (decay over 1500) it picked
        # epoch 15 at 10/10 selection rollouts but reached 15/20 fresh ones (CI, seventh session).
        # At 2000 steps (this schedule; one thread, 1.6 steps/s on the AMD CPU): selection 8/10 at
        # epoch 10, 10/10 at 20; fresh, this test's call (seed 5000, 2 workers): 20/20; with one
        # worker (the DDIM noise is drawn per batch, so outcomes move with the worker count):
        # 22/25 at seed 5000, 25/25 at seed 7000. Selection picked epoch 20, so the rollouts at
        # epoch 10 are not run (the same checkpoint, the same fresh result).
        ("algo_config.unet.down_dims", "[32, 64, 128]"),
        ("algo_config.unet.step_embed_dim", "32"),
        ("algo_config.lr", "1e-3"),
        ("algo_config.lr_warmup_steps", "100"),
        ("algo_config.lr_decay_steps", "2000"),
    ],
    epochs=20,
    eval_every=20,
)

BC_TRANSFORMER_SCHEDULE = lift_schedule(
    [
        # the quick profile's network (E=64, 2 layers, 4 heads, context 10, lr 5e-4 decaying over
        # 3000 steps) for 1000 steps, one rollout evaluation at the end. Measured here on 200 Lift PH
        # demos (same settings, 2-core CPU): 7/10 after 500 steps, 10/10 after 1000 steps. This test
        # passed (>= 16/20 fresh episodes; the exact count was not kept) in 15 min on the 2-core CPU
        # at load average ~12 (dataset 153 s, training and rollouts 755 s); ~97 s of CPU unloaded.
    ],
    epochs=10,
    eval_every=10,
)


@pytest.mark.slow
def test_diffusion_policy_learns_lift(lift_ph100: Path, tmp_path: Path) -> None:
    assert_learns_lift("diffusion_policy", "Diffusion Policy", lift_ph100, tmp_path, DIFFUSION_SCHEDULE, 0.8)


@pytest.mark.slow
def test_bc_transformer_learns_lift(lift_ph100: Path, tmp_path: Path) -> None:
    assert_learns_lift("bc_transformer", "BC-Transformer", lift_ph100, tmp_path, BC_TRANSFORMER_SCHEDULE, 0.8)


IQL_THRESHOLD = 0.8
IQL_SCHEDULE = lift_schedule(
    [
        # robomimic's IQL preset as it is (lr 1e-4, beta 1, expectile 0.9, unimodal Gaussian head),
        # 2000 steps. Measured here on a 200-demo recipe-2 Lift PH file, quick profile (20 rollouts at
        # epochs 10 / 20 / 30, one thread): 0.95 / 1.00 / 1.00. On recipe-1 data, whose operator
        # waited at rest before closing, the Gaussian reached 0.35 / 0.00 and only a GMM head learned
        # (docs/algorithms/iql.md).
    ],
    epochs=20,
    eval_every=10,
)


@pytest.mark.slow
def test_iql_learns_lift(lift_ph100: Path, tmp_path: Path) -> None:
    assert_learns_lift("iql", "IQL", lift_ph100, tmp_path, IQL_SCHEDULE, IQL_THRESHOLD)


TD3_BC_THRESHOLD = 0.6
"""Below the 0.95 measured at 6000 steps (0.70 at 5000): one seed, 20 fresh rollouts."""
TD3_BC_SCHEDULE = lift_schedule(
    [
        # TD3-BC with alpha 0.25 instead of the D4RL-tuned 2.5: with Lift's sparse 0/1 reward the
        # critics carry little signal this early, and lambda = alpha / mean |Q| lets their noise
        # dominate the BC term. Measured here on a 200-demo Lift PH file (20 rollouts per evaluation,
        # one thread): alpha 2.5, 3000 steps: 0.00 / 0.00 / 0.15 at epochs 10 / 20 / 30; alpha 0 (BC
        # through the same actor): 0.45 / 0.15 / 0.45; alpha 0.25, 6000 steps (3000 actor updates,
        # policy_freq 2): 0.00 / 0.05 / 0.25 / 0.45 / 0.70 / 0.95 at epochs 10 ... 60
        # (docs/algorithms/td3_bc.md).
        ("algo_config.alpha", "0.25"),
    ],
    epochs=60,
    eval_every=20,
)


@pytest.mark.slow
def test_td3_bc_learns_lift(lift_ph100: Path, tmp_path: Path) -> None:
    assert_learns_lift("td3_bc", "TD3-BC", lift_ph100, tmp_path, TD3_BC_SCHEDULE, TD3_BC_THRESHOLD)
