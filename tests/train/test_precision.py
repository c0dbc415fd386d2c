"""bf16 only where the device runs it natively.

On a CPU without AMX / AVX512-BF16 (e.g. an AVX2-only AMD EPYC) oneDNN has no bf16 LSTM: asking
for bf16 must stop with one clear line before anything is written, `auto` must resolve to fp32,
and a checkpoint trained in bf16 elsewhere must still load and act (in fp32: its weights are fp32).
"""

from __future__ import annotations

import copy
import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import demolearn.train.config as config_mod
from demolearn.errors import DemolearnError
from demolearn.train.build import algo_from_checkpoint
from demolearn.train.checkpoint import load_checkpoint
from demolearn.train.config import Precision, TrainConfig, fast_bf16, resolve_config
from demolearn.train.loop import train
from demolearn.train.observations import default_obs

SMALL = [
    ("train.num_epochs", "1"),
    ("train.steps_per_epoch", "3"),
    ("train.batch_size", "8"),
    ("eval.every_epochs", "0"),
    ("algo_config.rnn_hidden", "32"),
    ("train.num_threads", "1"),
]


def _cfg(dataset: Path, out: Path, precision: str) -> config_mod.RunConfig:
    return resolve_config(
        algo="bc_rnn",
        dataset=str(dataset),
        out_dir=str(out),
        obs=default_obs("lift", "low_dim"),
        overrides=[*SMALL, ("train.precision", precision)],
    )


@pytest.fixture
def no_native_bf16(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(config_mod, "fast_bf16", lambda device: False)


def test_auto_is_fp32_without_native_bf16(no_native_bf16: None) -> None:
    assert TrainConfig(precision=Precision.AUTO).precision is Precision.FP32


def test_bf16_refused_before_anything_is_written(no_native_bf16: None, lift_dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    with pytest.raises(DemolearnError) as err:
        train(_cfg(lift_dataset, out, "bf16"), show_progress=False)
    assert "train.precision" in str(err.value) and "fix: use train.precision=auto" in str(err.value)
    assert not out.exists()


@pytest.mark.skipif(fast_bf16("cpu"), reason="this CPU has native bf16: the refusal cannot happen here")
def test_cli_bf16_on_this_cpu_is_one_line_exit_2(lift_dataset: Path, tmp_path: Path) -> None:
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "demolearn.cli",
            "train",
            "--dataset",
            str(lift_dataset),
            "--out",
            str(tmp_path / "r"),
            "--algo",
            "bc_rnn",
            "--quiet",
            "--set",
            "train.precision=bf16",
            "--set",
            "train.num_epochs=1",
        ],
        check=False,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "train.precision" in lines[0], proc.stderr
    assert not (tmp_path / "r").exists()


def test_bf16_checkpoint_loads_and_acts_in_fp32(no_native_bf16: None, lift_dataset: Path, tmp_path: Path) -> None:
    result = train(_cfg(lift_dataset, tmp_path / "run", "fp32"), show_progress=False)
    ckpt = load_checkpoint(result.run_dir / "checkpoints" / "last.pt")
    as_bf16 = dataclasses.replace(ckpt, metadata=copy.deepcopy(ckpt.metadata))
    as_bf16.metadata["config"]["train"]["precision"] = "bf16"  # as if trained on an AMX CPU
    fp32, from_bf16 = algo_from_checkpoint(ckpt), algo_from_checkpoint(as_bf16)
    assert not from_bf16.bf16 and not from_bf16.nets["policy"].bf16
    obs = {
        "robot0_eef_pos": torch.randn(2, 3),
        "robot0_eef_quat": torch.randn(2, 4),
        "robot0_gripper_qpos": torch.randn(2, 2),
        "object": torch.randn(2, 10),
    }
    fp32.reset(2)
    from_bf16.reset(2)
    torch.manual_seed(0)
    a = fp32.act(obs)
    torch.manual_seed(0)
    torch.testing.assert_close(a, from_bf16.act(obs), rtol=0, atol=0)
