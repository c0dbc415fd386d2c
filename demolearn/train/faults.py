"""Test-only fault injection at named points of the training loop (`tests/faults/`).

Off unless the environment asks for it; each hook is one string comparison per call.

- `DEMOLEARN_FAULT_KILL_AT=<epoch>:<point>`: the process SIGKILLs itself at that point of that
  epoch. Points: `step<N>` (before gradient step N of the epoch, from 1), `evaluated` (after the
  epoch's evaluated checkpoint), `best` (after `best.pt`), `logged` (after the log line),
  `saved` (after `last.pt`).
- `DEMOLEARN_FAULT_NAN_AT=<epoch>:<step>`: that step's batch gets NaN actions (a poisoned
  batch, so the real update spreads NaN into the weights).
"""

from __future__ import annotations

import dataclasses
import os
import signal

import torch

from demolearn.data.sampler import Batch


def kill_point(epoch: int, point: str) -> None:
    if os.environ.get("DEMOLEARN_FAULT_KILL_AT") == f"{epoch}:{point}":
        os.kill(os.getpid(), signal.SIGKILL)


def poison(batch: Batch, epoch: int, step: int) -> Batch:
    if os.environ.get("DEMOLEARN_FAULT_NAN_AT") == f"{epoch}:{step}":
        return dataclasses.replace(batch, actions=torch.full_like(batch.actions, float("nan")))
    return batch
