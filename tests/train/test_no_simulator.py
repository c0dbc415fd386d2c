"""Training needs no simulator when rollouts are off: with `robosuite` and `mujoco` unimportable
(as on a GPU machine that has torch and h5py but no MuJoCo), a low-dim BC run trains, checkpoints
and writes its summary. Rollouts on, the same run warns and goes on without them."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

# `python -c RUNNER train ...`: `demolearn train` with robosuite and mujoco unimportable (a meta-path finder ahead
# of every other refuses them), then which of them got loaded anyway (none may) and which were tried.
RUNNER = """
import importlib.abc, sys

BLOCKED = ("robosuite", "mujoco")
tried = []


class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            tried.append(name)
            raise ModuleNotFoundError(f"No module named {name!r} (blocked by the test)", name=name)
        return None


sys.meta_path.insert(0, Block())
for name in BLOCKED:
    try:
        __import__(name)
    except ModuleNotFoundError:
        pass
    else:
        raise SystemExit(f"the block failed: {name} imported")
tried.clear()
from demolearn.cli import main

code = main(sys.argv[1:])
loaded = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
print("simulator modules loaded:", loaded, "imports tried:", sorted(set(tried)))
sys.exit(code or (3 if loaded else 0))
"""

ARGS = [
    "--algo",
    "bc",
    "--quiet",
    "--set",
    "train.num_epochs=1",
    "--set",
    "train.steps_per_epoch=5",
    "--set",
    "train.batch_size=16",
    "--set",
    "train.num_threads=1",
    "--set",
    "train.valid_batches=1",
    "--set",
    "algo_config.actor_layers=[64,64]",
]


def _train_without_simulator(dataset: Path, out: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "DEMOLEARN_NO_PROGRESS": "1"}
    return subprocess.run(
        [sys.executable, "-c", RUNNER, "train", "--dataset", str(dataset), "--out", str(out), *ARGS, *extra],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


@pytest.mark.parametrize("every_epochs", [0, 1], ids=["rollouts_off", "rollouts_on_unavailable"])
def test_low_dim_bc_trains_without_robosuite_or_mujoco(lift_dataset: Path, tmp_path: Path, every_epochs: int) -> None:
    run = tmp_path / "run"
    out = _train_without_simulator(
        lift_dataset, run, "--set", f"eval.every_epochs={every_epochs}", "--set", "eval.episodes=1"
    )
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert "simulator modules loaded: []" in out.stdout, out.stdout
    if every_epochs:
        assert "rollouts disabled: robosuite is not installed" in out.stderr, out.stderr
    assert (run / "checkpoints" / "last.pt").is_file()
    summary = json.loads((run / "summary.json").read_text())
    assert len(summary["train_loss_by_epoch"]) == 1
    assert summary["best_success_rate"] is None
