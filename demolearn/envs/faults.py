"""Test-only fault injection into the simulator, read from the environment when an env is built.

The fault tests (`tests/faults/`) need a simulator that dies, crashes, hangs or blows up inside
the worker processes of generation, extraction and evaluation, which start from a fresh
interpreter (`spawn`) and so run no test code: an environment variable, inherited by every
worker, is the one way in. `RobosuiteEnv` asks `SimFault.from_environ` once, at construction,
and strikes the fault at most once.
"""

from __future__ import annotations

import ctypes
import os
import signal
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from demolearn.errors import DemolearnError

FAULT_ENV = "DEMOLEARN_FAULT_SIM"
"""Test-only fault injection, read when an env is built: `KIND:AT` makes the env, once, at step AT
of an episode (steps since the last reset) or at the end of its first reset (`AT` = `reset`),
die by SIGKILL (`kill`), segfault (`segv`), hang (`hang`), or get NaN velocities (`nan`: an
instability, found by the step's or the reset's checks)."""

FAULT_KINDS = ("kill", "segv", "hang", "nan")


@dataclass(frozen=True)
class SimFault:
    """One fault of `FAULT_ENV`: what happens, and when."""

    kind: str
    """One of `FAULT_KINDS`."""
    at: int | None
    """The step of an episode it strikes before (steps since the last reset), or None: at the end
    of a reset."""

    @classmethod
    def from_environ(cls) -> SimFault | None:
        """The fault `FAULT_ENV` asks for, or None if it is not set."""
        spec = os.environ.get(FAULT_ENV)
        if not spec:
            return None
        kind, _, at = spec.partition(":")
        if kind not in FAULT_KINDS or not (at.isdigit() or at == "reset"):
            raise DemolearnError(
                f"{FAULT_ENV}={spec!r}", f"use KIND:STEP or KIND:reset, KIND one of {', '.join(FAULT_KINDS)}"
            )
        return cls(kind, int(at) if at.isdigit() else None)

    def strike(self, sim: Any) -> None:
        """Do it to this process and its robosuite `sim`."""
        if self.kind == "kill":
            os.kill(os.getpid(), signal.SIGKILL)
        elif self.kind == "segv":
            ctypes.string_at(0)  # a real invalid read
        elif self.kind == "hang":
            time.sleep(3600)
        else:
            sim.data.qvel[:] = np.nan
