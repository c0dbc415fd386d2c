"""Recipes: job lists and robomimic-named filter keys; generation is reproducible and atomic."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import h5py
import numpy as np
import pytest

from demolearn.demos.cli import build_dataset
from demolearn.demos.recipes import make_jobs, make_masks
from demolearn.errors import DemolearnError


def test_mh_jobs_and_masks() -> None:
    jobs = make_jobs("can", "mh", 300)
    assert Counter(j.operator_id for j in jobs) == {
        op: 50 for op in ("better_1", "better_2", "okay_1", "okay_2", "worse_1", "worse_2")
    }
    written = [(j, f"demo_{j.index}") for j in jobs]
    masks = make_masks(written, "mh", seed=0)
    for key in (
        "train",
        "valid",
        "better",
        "okay",
        "worse",
        "worse_okay",
        "worse_better",
        "okay_better",
        "20_percent",
        "50_percent",
        "better_train",
        "better_valid",
        "20_percent_train",
        "50_percent_valid",
    ):
        assert key in masks, key
    assert len(masks["better"]) == 100 and len(masks["worse_okay"]) == 200
    assert len(masks["valid"]) == 30 and not set(masks["train"]) & set(masks["valid"])
    op = {f"demo_{j.index}": j.operator_id for j in jobs}
    # 90/10 and 20%/50% are sampled per operator
    assert Counter(op[n] for n in masks["valid"]) == {o: 5 for o in set(op.values())}
    assert Counter(op[n] for n in masks["20_percent"]) == {o: 10 for o in set(op.values())}
    assert set(masks["better_train"]) | set(masks["better_valid"]) == set(masks["better"])


def test_transport_pairs_and_paired_can() -> None:
    jobs = make_jobs("transport", "mh", 300)
    pairs = Counter((j.operator_id, j.partner_id) for j in jobs)
    assert len(pairs) == 6 and set(pairs.values()) == {50}
    paired = make_jobs("can", "paired", 200, seed=1)
    assert [j.variant for j in paired[:4]] == ["success", "toss", "success", "toss"]
    assert paired[0].init_seed == paired[1].init_seed != paired[2].init_seed
    mg = make_jobs("can", "mg", 26)  # the paper's 13 Can checkpoints, equally many rollouts each
    assert all(j.fixed_length == 150 for j in mg) and mg[0].skill < mg[-1].skill
    assert Counter(j.checkpoint for j in mg) == {c: 2 for c in range(13)}
    with pytest.raises(DemolearnError, match="Lift and Can"):
        make_jobs("square", "mg")
    with pytest.raises(DemolearnError, match="Can only"):
        make_jobs("lift", "paired")


def test_generation_is_reproducible_across_worker_counts(tmp_path: Path) -> None:
    a, b = tmp_path / "a.hdf5", tmp_path / "b.hdf5"
    build_dataset(task="lift", recipe="mh", num_demos=6, out=a, seed=11, workers=1, show_progress=False)
    build_dataset(task="lift", recipe="mh", num_demos=6, out=b, seed=11, workers=2, show_progress=False)
    with h5py.File(a) as fa, h5py.File(b) as fb:
        assert sorted(fa["data"]) == sorted(fb["data"])
        for name in fa["data"]:
            np.testing.assert_array_equal(fa["data"][name]["actions"][()], fb["data"][name]["actions"][()])
            np.testing.assert_array_equal(fa["data"][name]["states"][()], fb["data"][name]["states"][()])
            assert fa["data"][name].attrs["operator_id"] == fb["data"][name].attrs["operator_id"]
        assert sorted(fa["mask"]) == sorted(fb["mask"])
        tiers = {fa["data"][n].attrs["tier"] for n in fa["data"]}
        assert tiers == {"better", "okay", "worse"}


def test_killed_generation_leaves_no_file(tmp_path: Path) -> None:
    out = tmp_path / "killed.hdf5"
    env = {**os.environ, "DEMOLEARN_NO_PROGRESS": "1"}
    p = subprocess.Popen(
        [sys.executable, "-m", "demolearn.cli", "generate", "--task", "lift", "--num-demos", "50", "--out", str(out)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.time() + 300
    while not list(tmp_path.glob(".killed.hdf5.tmp-*")) and time.time() < deadline:
        time.sleep(0.1)
    time.sleep(2.0)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    assert not out.exists()
    # the next run cleans the dead writer's temp file and writes a complete dataset
    build_dataset(task="lift", recipe="ph", num_demos=2, out=out, seed=0, show_progress=False)
    assert out.exists() and not list(tmp_path.glob(".killed.hdf5.tmp-*"))
    with h5py.File(out) as f:
        assert f["data"].attrs["total"] > 0 and len(f["data"]) == 2
