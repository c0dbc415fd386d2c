"""How far back from the reward an offline critic (BCQ, CQL, IQL, TD3-BC) has learned values.

    python -m diagnostics.critic_reach RUN_DIR [RUN_DIR ...] [--dataset FILE] [--filter-key train]

A one-step TD critic learns a state's value only once the reward has been backed up to it, one
transition per round of "fit Q to r + gamma Q_target, let the target catch up". With Polyak
targets (tau) a round takes about 1/tau gradient steps, so a run of N steps can carry the reward
back roughly N * tau transitions. This script measures it on a run's own data: every step of a
successful demo is binned by k, the number of steps until the demo's first reward, and each bin
prints the critic's mean Q(s, a_demo) (min over the ensemble) beside the mean discounted
Monte-Carlo return G of the same steps (what a correct critic gives them), with their ratio.
Steps of demos that never see a reward (G = 0) make the last row.

The last line of each checkpoint: `reach: run=R epoch=E steps=S tau=T reach=K` where K is the
largest k bin whose Q / G is at least 0.5 (the value has arrived there) and S * tau the estimate
above.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import torch

from demolearn.train.build import algo_from_checkpoint
from demolearn.train.checkpoint import load_checkpoint
from diagnostics.run_demos import bad_input, load_run_demos, main_over_runs

BINS = (0, 1, 5, 10, 20, 40, 80, 160, 10**9)


def steps_to_reward(rewards: np.ndarray, starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """k for every step: steps until its demo's first positive reward at or after it (-1: none)."""
    out = np.full(rewards.shape[0], -1, dtype=np.int64)
    for s, n in zip(starts, lengths, strict=True):
        hits = np.flatnonzero(rewards[s : s + n] > 0)
        if hits.size:
            first = int(hits[0])
            t = np.arange(first + 1)
            out[s : s + first + 1] = first - t
            out[s + first + 1 : s + n] = 0
    return out


def critic_of(algo: torch.nn.Module, path: Path) -> torch.nn.Module:
    nets = algo.nets  # type: ignore[attr-defined]
    if "critic" in nets:
        return nets["critic"]
    if "bcq" in nets:
        return nets["bcq"].critic
    bad_input(
        f"{path}: no critic in this checkpoint's networks ({', '.join(nets)}) (fix: pass a BCQ, CQL, IQL or TD3-BC run)"
    )


@torch.no_grad()
def reach(run: Path, dataset: str | None, filter_key: str) -> None:
    d = load_run_demos(run, dataset, filter_key)
    ckpts, cfg, path, arrays, gamma, g, obs, acts = d.ckpts, d.cfg, d.path, d.arrays, d.gamma, d.returns, d.obs, d.acts
    tau = float(cfg["algo_config"].get("target_tau", 0.005))
    steps_per_epoch = int(cfg["train"]["steps_per_epoch"])
    k = steps_to_reward(arrays.rewards, arrays.starts, arrays.lengths)
    n_success = int(
        sum(1 for s, n in zip(arrays.starts, arrays.lengths, strict=True) if (arrays.rewards[s : s + n] > 0).any())
    )
    print(
        f"# {run}  ({cfg['algo']}, {Path(path).name}:{filter_key}, {arrays.num_samples} steps, "
        f"{len(arrays.demo_names)} demos, {n_success} reach a reward; gamma {gamma}, tau {tau})"
    )
    for epoch, p in ckpts:
        algo = algo_from_checkpoint(load_checkpoint(p))
        algo.nets.eval()
        q = critic_of(algo, p)(obs, acts).min(0).values.double().numpy()
        steps = epoch * steps_per_epoch
        print(f"epoch {epoch} ({steps} gradient steps, N * tau = {steps * tau:.0f} transitions)")
        print(f"  {'k (steps to reward)':>20} {'steps':>7} {'mean Q':>8} {'mean G':>8} {'Q / G':>6}")
        arrived = -1
        for lo, hi in itertools.pairwise(BINS):
            m = (k >= lo) & (k < hi)
            if not m.any():
                continue
            qm, gm = float(q[m].mean()), float(g[m].mean())
            ratio = qm / gm if gm > 0 else float("nan")
            if ratio >= 0.5:
                arrived = hi - 1 if hi < 10**9 else lo
            label = f"{lo}-{hi - 1}" if hi < 10**9 else f">= {lo}"
            print(f"  {label:>20} {int(m.sum()):>7} {qm:>8.3f} {gm:>8.3f} {ratio:>6.2f}")
        m = k < 0
        if m.any():
            print(f"  {'no reward':>20} {int(m.sum()):>7} {float(q[m].mean()):>8.3f} {0.0:>8.3f} {'-':>6}")
        print(f"reach: run={run.name} epoch={epoch} steps={steps} tau={tau} reach={arrived} n_tau={steps * tau:.0f}")


def main(argv: list[str] | None = None) -> None:
    main_over_runs(__doc__.splitlines()[0], reach, "train", argv=argv)


if __name__ == "__main__":
    main()
