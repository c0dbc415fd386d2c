"""Helpers of the worker and simulation fault tests: real simulator, real worker processes, real faults.

Workers are made to die, crash or hang through `DEMOLEARN_FAULT_SIM` (`envs.faults`): a
worker SIGKILLs itself, reads address 0, sleeps, or writes NaN velocities into its MuJoCo state at
a given step. Every call that could hang runs under `within`, so a regression fails the test
instead of hanging the suite.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

BOUND_S = 300.0
"""The longest any faulted run may take in these tests (a hang fails them at this bound)."""


def within(seconds: float, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> tuple[Any, BaseException | None]:
    """(result, exception) of `fn(*args, **kwargs)`; the test fails if it runs past `seconds`."""
    box: dict[str, Any] = {}

    def run() -> None:
        try:
            box["result"] = fn(*args, **kwargs)
        except BaseException as exc:  # noqa: BLE001 - handed to the test, which asserts on it
            box["error"] = exc

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(seconds)
    assert not thread.is_alive(), f"{getattr(fn, '__name__', fn)} still running after {seconds:.0f} s: it hangs"
    return box.get("result"), box.get("error")


def build_tiny_lift(out: Path) -> Path:
    """2 scripted Lift demos, written in this process (the source of extraction and evaluation tests)."""
    from demolearn.demos.cli import build_dataset

    build_dataset(task="lift", recipe="ph", num_demos=2, out=out, seed=5, workers=1, show_progress=False)
    return out


def untrained_bc(dataset: Path) -> Any:
    """A real BC policy (untrained) on the low-dim observations of a Lift dataset."""
    from demolearn.algos.base import get_algo
    from demolearn.data.arrays import load_demo_arrays
    from demolearn.train.observations import default_obs

    cls = get_algo("bc")
    data = load_demo_arrays(dataset, default_obs("lift", "low_dim").low_dim)
    return cls(cls.config_cls(actor_layers=(32,)), data.obs_specs(), 7, {})


def env_args_of(dataset: Path) -> dict[str, Any]:
    import json

    import h5py

    with h5py.File(dataset) as f:
        return dict(json.loads(f["data"].attrs["env_args"]))
