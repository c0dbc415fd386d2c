"""What the checkpoint diagnostics share: a run's evaluated checkpoints, the demos to judge them on
(with their discounted Monte-Carlo returns), the run's log by epoch, and the `RUN_DIR ...` command line.

The run folder is read through `demolearn.train.run_folder.read_run` (its one reader); the demos
through `demolearn.data.arrays.load_demo_arrays` with the checkpoint's own observation keys.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
import torch

from demolearn.data.arrays import DemoArrays, load_demo_arrays
from demolearn.train.checkpoint import load_checkpoint
from demolearn.train.run_folder import read_run


def bad_input(line: str) -> NoReturn:
    """One line on stderr naming the file and the fix; exit status 2."""
    print(line, file=sys.stderr)
    raise SystemExit(2)


def mc_returns(
    rewards: np.ndarray, dones: np.ndarray, starts: np.ndarray, lengths: np.ndarray, gamma: float
) -> np.ndarray:
    """Discounted return from every step to the end of its episode (a done ends the sum)."""
    out = np.zeros_like(rewards, dtype=np.float64)
    for s, n in zip(starts, lengths, strict=True):
        g = 0.0
        for t in range(s + n - 1, s - 1, -1):
            g = rewards[t] + gamma * (1.0 - dones[t]) * g
            out[t] = g
    return out


def epoch_log(run: Path) -> dict[int, dict[str, Any]]:
    """`log.jsonl`'s rows by epoch (an epoch logged twice, by a resumed run: the later row)."""
    return {int(row["epoch"]): row for row in read_run(run).epochs() if "epoch" in row}


def checkpoints(run: Path) -> list[tuple[int, Path]]:
    """The run's `checkpoints/epoch_N.pt`, in epoch order."""
    return [(k, p) for k, p in read_run(run).checkpoints().items() if isinstance(k, int)]


@dataclass
class RunDemos:
    """A run's evaluated checkpoints and the demos to judge them on, with their Monte-Carlo returns."""

    ckpts: list[tuple[int, Path]]
    cfg: dict[str, Any]
    path: str
    arrays: DemoArrays
    gamma: float
    returns: np.ndarray
    obs: dict[str, torch.Tensor]
    acts: torch.Tensor


def load_run_demos(
    run: Path, dataset: str | None, filter_key: str, *, algo: str | None = None, fix: str = ""
) -> RunDemos:
    """The run's `checkpoints/epoch_*.pt`, and the demos of `filter_key` with the checkpoint's observation keys.

    `algo`: the algorithm the caller reads; another run's is refused before its demos are loaded
    (`fix` ends that error line)."""
    ckpts = checkpoints(run)
    if not ckpts:
        bad_input(f"{run}: no checkpoints/epoch_*.pt (fix: pass a run folder whose evaluations kept checkpoints)")
    first = load_checkpoint(ckpts[0][1])
    cfg = first.metadata["config"]
    if algo is not None and cfg["algo"] != algo:
        bad_input(f"{ckpts[0][1]}: key 'algo' is {cfg['algo']!r} (fix: pass a {algo} run{fix})")
    path = dataset or cfg["dataset"]
    keys = tuple(s["key"] for s in first.metadata["obs_specs"])
    arrays = load_demo_arrays(path, keys, filter_key=filter_key)
    gamma = float(cfg["algo_config"].get("discount", 0.99))
    g = mc_returns(arrays.rewards, arrays.dones, arrays.starts, arrays.lengths, gamma)
    return RunDemos(
        ckpts,
        cfg,
        path,
        arrays,
        gamma,
        g,
        {k: torch.from_numpy(v) for k, v in arrays.obs.items()},
        torch.from_numpy(arrays.actions),
    )


def main_over_runs(
    description: str,
    per_run: Callable[..., None],
    filter_key: str,
    int_options: Mapping[str, int] | None = None,
    argv: list[str] | None = None,
) -> None:
    """`SCRIPT RUN_DIR [RUN_DIR ...] [--dataset FILE] [--filter-key KEY] [--NAME N ...]`: `per_run` on
    each run, one thread; each of `int_options` (name: default) is a `--name` flag passed on as a keyword.
    `argv`: the arguments (default: the command line's)."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--dataset", default=None, help="default: the dataset the run was trained on")
    ap.add_argument("--filter-key", default=filter_key)
    for name, default in (int_options or {}).items():
        ap.add_argument(f"--{name}", type=int, default=default)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    for run in args.runs:
        per_run(run, args.dataset, args.filter_key, **{name: getattr(args, name) for name in int_options or {}})
