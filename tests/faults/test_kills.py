"""SIGKILL at named points of real training runs, then `train --resume`: identical to an uninterrupted run.

Each case is a chain: one run is killed at three points in turn (`train.faults`,
`DEMOLEARN_FAULT_KILL_AT`), resumed after each kill, and finally run to its end. Compared with
an uninterrupted run of the same config: the final weights and optimizer state bit for bit,
`log.jsonl` and the TensorBoard scalars (minus wall-clock fields), `summary.json`, and which
epoch `best.pt` holds. The points cover every window of an epoch: inside the gradient steps,
after the evaluated checkpoint, after `best.pt`, after the log line, after `last.pt`.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import torch

from demolearn.train.checkpoint import load_checkpoint

SMALL = {
    "bc": ["algo_config.actor_layers=[32,32]"],
    "bc_rnn": ["algo_config.rnn_hidden=32"],
    "bc_transformer": ["algo_config.transformer.embed_dim=32"],
    "hbc": [
        "algo_config.actor.rnn_hidden=32",
        "algo_config.planner.vae.encoder_layers=[32]",
        "algo_config.planner.vae.decoder_layers=[32]",
        "algo_config.planner.vae.prior_layers=[32]",
    ],
    "bcq": [
        "algo_config.critic_layers=[32]",
        "algo_config.vae.encoder_layers=[32]",
        "algo_config.vae.decoder_layers=[32]",
    ],
    "cql": ["algo_config.critic_layers=[32]", "algo_config.actor_layers=[32]", "train.batch_size=16"],
    "iris": [
        "algo_config.actor.rnn_hidden=32",
        "algo_config.planner.vae.encoder_layers=[32]",
        "algo_config.planner.vae.decoder_layers=[32]",
        "algo_config.value.critic_layers=[32]",
    ],
    "iql": ["algo_config.critic_layers=[32]", "algo_config.value_layers=[32]", "algo_config.actor_layers=[32]"],
    "td3_bc": ["algo_config.critic_layers=[32]", "algo_config.actor_layers=[32]"],
    "diffusion_policy": ["algo_config.unet.down_dims=[16,32]", "algo_config.unet.step_embed_dim=16"],
}
COMMON = [
    "train.num_epochs=4",
    "train.steps_per_epoch=5",
    "train.batch_size=8",
    "train.deterministic=true",
    "train.num_threads=1",
    "eval.every_epochs=1",
    "eval.episodes=1",
    "eval.horizon=4",
    "eval.video_episodes=0",
    "train.valid_batches=2",
]
CHAINS: dict[str, tuple[str, str, str]] = {
    # three kills per run, each in a different window of an epoch; the 4-step rollouts never
    # succeed, so only epoch 1 writes best.pt
    "bc": ("1:step3", "1:best", "3:logged"),
    "bc_rnn": ("1:evaluated", "2:step1", "4:saved"),
    "bc_transformer": ("1:logged", "2:step3", "4:evaluated"),
    "hbc": ("1:logged", "2:step5", "3:evaluated"),
    "bcq": ("1:best", "3:step2", "4:logged"),
    "cql": ("2:step4", "3:saved", "4:evaluated"),
    "iris": ("1:best", "2:evaluated", "3:step2"),
    "iql": ("1:logged", "2:step3", "4:evaluated"),
    # 5 steps per epoch against TD3-BC's actor update every 2nd step: the epochs start out of phase,
    # so a resume that lost the step counter would update the actor on the wrong steps
    "td3_bc": ("1:best", "2:step4", "3:saved"),
    "bc_rnn-image": ("1:step2", "2:logged", "3:step4"),
    # the EMA weights and their step count, AdamW's state and the warm-up schedule all resume
    "diffusion_policy": ("1:best", "2:step3", "3:saved"),
}
TIMING = ("time", "train/steps_per_s", "eval/wall_s")


TRAIN = [sys.executable, "-m", "demolearn.cli", "train", "--quiet"]


def _env(fault: str | None) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("DEMOLEARN_FAULT")}
    env["DEMOLEARN_NO_PROGRESS"] = "1"
    if fault:
        env["DEMOLEARN_FAULT_KILL_AT"] = fault
    return env


def _cli(args: list[str], fault: str | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*TRAIN, *args], env=_env(fault), capture_output=True, text=True, timeout=600, check=False)


def _args(case: str, dataset: Path, out: Path) -> list[str]:
    algo = case.split("-")[0]
    image = case.endswith("-image")
    sets = COMMON + SMALL[algo] + (["eval.every_epochs=0"] if image else [])
    return [
        "--algo",
        algo,
        "--dataset",
        str(dataset),
        "--out",
        str(out),
        "--seed",
        "3",
        *(["--obs", "image"] if image else []),
        *[x for s in sets for x in ("--set", s)],
    ]


def _tensors(tree: Any, prefix: str = "") -> dict[str, Any]:
    """Flatten nested state dicts into {path: tensor or value}."""
    if isinstance(tree, dict):
        out: dict[str, Any] = {}
        for k, v in tree.items():
            out.update(_tensors(v, f"{prefix}{k}/"))
        return out
    if isinstance(tree, list | tuple):
        out = {}
        for i, v in enumerate(tree):
            out.update(_tensors(v, f"{prefix}{i}/"))
        return out
    return {prefix: tree}


def _same_state(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    fa, fb = _tensors(a), _tensors(b)
    if set(fa) != set(fb):
        return [f"keys differ: {sorted(set(fa) ^ set(fb))[:5]}"]
    bad = []
    for k, va in fa.items():
        vb = fb[k]
        same = torch.equal(va, vb) if isinstance(va, torch.Tensor) else va == vb
        if not same:
            bad.append(k)
    return bad


def _log_rows(run: Path) -> list[dict[str, Any]]:
    rows = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


def _tb_scalars(run: Path) -> dict[str, list[tuple[int, float]]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run / "tb"))
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"] if tag not in TIMING}


def _summary(run: Path) -> dict[str, Any]:
    s = json.loads((run / "summary.json").read_text())
    return {k: v for k, v in s.items() if k not in ("train_s", "train_steps_per_s")}


@pytest.fixture(scope="module")
def image_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from demolearn.demos.cli import build_dataset

    out = tmp_path_factory.mktemp("img") / "lift_img.hdf5"
    build_dataset(
        task="lift",
        recipe="ph",
        num_demos=4,
        out=out,
        seed=1,
        workers=1,
        show_progress=False,
        cameras=("agentview", "robot0_eye_in_hand"),
        image_size=40,
    )
    return out


def test_at_least_twenty_kill_points() -> None:
    points = [p for chain in CHAINS.values() for p in chain]
    assert len(points) >= 20
    assert {p.split(":")[1].rstrip("0123456789") for p in points} == {"step", "evaluated", "best", "logged", "saved"}
    assert {c.split("-")[0] for c in CHAINS} == set(SMALL)


@pytest.mark.parametrize("case", list(CHAINS))
def test_killed_three_times_then_resumed_matches_uninterrupted(
    case: str, lift_dataset: Path, image_dataset: Path, tmp_path: Path
) -> None:
    dataset = image_dataset if case.endswith("-image") else lift_dataset
    full, killed = tmp_path / "full", tmp_path / "killed"
    # the uninterrupted run goes on alongside the killed chain: one torch thread each, deterministic
    err_path = tmp_path / "full.stderr"
    with err_path.open("w") as err:
        uninterrupted = subprocess.Popen(
            [*TRAIN, *_args(case, dataset, full)], env=_env(None), stdout=subprocess.DEVNULL, stderr=err
        )
    try:
        r = _cli(_args(case, dataset, killed), fault=CHAINS[case][0])
        assert r.returncode == -signal.SIGKILL, f"not killed at {CHAINS[case][0]}: {r.returncode} {r.stderr[-500:]}"
        for fault in (*CHAINS[case][1:], None):
            r = _cli(["--resume", str(killed)], fault=fault)
            if fault:
                assert r.returncode == -signal.SIGKILL, f"not killed at {fault}: {r.returncode} {r.stderr[-500:]}"
            else:
                assert r.returncode == 0, r.stderr
        assert uninterrupted.wait(timeout=600) == 0, err_path.read_text()
    finally:
        uninterrupted.kill()  # only if a check above failed first: a finished process is left alone
        uninterrupted.wait()

    a, b = load_checkpoint(full / "checkpoints" / "last.pt"), load_checkpoint(killed / "checkpoints" / "last.pt")
    assert a.epoch == b.epoch == 4
    assert _same_state(a.algo_state, b.algo_state) == [], "weights or optimizer state differ"
    assert _log_rows(full) == _log_rows(killed)
    assert [r["epoch"] for r in _log_rows(killed)] == [1, 2, 3, 4]
    assert _tb_scalars(full) == _tb_scalars(killed)
    assert _summary(full) == _summary(killed)
    assert (
        load_checkpoint(full / "checkpoints" / "best.pt").epoch
        == load_checkpoint(killed / "checkpoints" / "best.pt").epoch
    )
    assert sorted(p.name for p in (full / "checkpoints").iterdir()) == sorted(
        p.name for p in (killed / "checkpoints").iterdir()
    )
