"""Evaluation's schedule does not race: a reset overlaps the other envs' steps by a fixed count.

While one env resets (a hard reset rebuilds its model), the others go on stepping for
`RESET_OVERLAP_STEPS` loop steps before the reset's reply is waited for. Whatever the timing of
the workers, the commands each env receives, and so the episodes, are the same for a seed.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from demolearn.envs.pool import EnvPool
from demolearn.train.evaluate import RESET_OVERLAP_STEPS, run_rollouts
from tests.faults.injection import env_args_of, untrained_bc


def _commands(dataset: Path, step_delay_s: float) -> tuple[list[tuple[int, str, bytes]], Any]:
    """Every command sent to each env, in order, and the evaluation's result."""
    sent: list[tuple[int, str, bytes]] = []
    with EnvPool(env_args_of(dataset), 2) as pool:
        submit = pool.submit

        def recording_submit(jobs: dict[int, tuple[str, Any]], labels: Any = None) -> None:
            for slot, (cmd, arg) in sorted(jobs.items()):
                sent.append((slot, cmd, np.asarray(arg[0], dtype=np.float64).tobytes()))
            if step_delay_s and any(cmd == "step" for cmd, _ in jobs.values()):
                time.sleep(step_delay_s)  # slow steps: resets finish in fewer loop steps
            submit(jobs, labels)

        pool.submit = recording_submit  # type: ignore[method-assign]
        torch.manual_seed(0)
        result = run_rollouts(
            untrained_bc(dataset), pool, episodes=5, horizon=RESET_OVERLAP_STEPS + 5, seed=7, show_progress=False
        )
    return sent, result


def test_same_commands_and_episodes_whatever_the_timing(tiny_lift: Path) -> None:
    fast, a = _commands(tiny_lift, 0.0)
    slow, b = _commands(tiny_lift, 0.02)
    assert [c[:2] for c in fast] == [c[:2] for c in slow]
    assert fast == slow  # the same actions, bit for bit, to the same env at the same point
    assert (a.successes, a.lengths, a.env_steps) == (b.successes, b.lengths, b.env_steps)
    assert a.env_steps == sum(a.lengths) == 5 * (RESET_OVERLAP_STEPS + 5)  # untrained: every episode to the horizon
    resets = [slot for slot, cmd, _ in fast if cmd == "reset"]
    assert sorted(resets) == [0, 0, 0, 1, 1] or sorted(resets) == [0, 0, 1, 1, 1]
