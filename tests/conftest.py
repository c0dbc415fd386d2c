"""Shared fixtures: small real datasets made by the real scripted demonstrators."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("DEMOLEARN_NO_PROGRESS", "1")


@pytest.fixture(scope="session")
def lift_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """12 scripted proficient Lift demos in robomimic's layout."""
    from demolearn.demos.cli import build_dataset

    out = tmp_path_factory.mktemp("data") / "lift_small.hdf5"
    build_dataset(task="lift", recipe="ph", num_demos=12, out=out, seed=3, workers=1, show_progress=False)
    return out


@pytest.fixture(scope="session")
def tiny_lift(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """2 scripted Lift demos (`tests.faults.injection.build_tiny_lift`), built once for the worker,
    simulation-fault and rollout-schedule tests, which only read it."""
    from tests.faults.injection import build_tiny_lift

    return build_tiny_lift(tmp_path_factory.mktemp("faults") / "lift_2.hdf5")
