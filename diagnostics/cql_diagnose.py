"""What a CQL run has learned, checkpoint by checkpoint, on held-out demos.

    python diagnostics/cql_diagnose.py RUN_DIR [RUN_DIR ...] [--dataset FILE] [--filter-key valid]

For every `checkpoints/epoch_*.pt` (and `last.pt`) of each run, on the demos of `--filter-key`:

- `act_mse`: mean squared error of the test-time action tanh(mu(s)) against the demonstrator's action
  (all dims), and `grip_agree`: the fraction of steps whose gripper command has the demo's sign;
- `q_data`: mean min_j Q_j(s, a_demo), next to `mc`: the mean discounted Monte-Carlo return of the
  same steps, G_t = sum_k gamma^k r_{t+k} up to the episode's first done (the value a correct
  critic would give them), and `corr`: Pearson correlation of Q(s, a_demo) with G_t over all steps;
- `q_pi - q_data`: how much the critic prefers the policy's test-time action over the demo's,
  and `q_rand - q_data`: the same for a uniform random action (CQL pushes this below 0);
- `success`: the run's rollout success at that epoch (from `log.jsonl`), and the logged
  entropy temperature alpha and Lagrange multiplier alpha' of that epoch.

Everything is computed in fp32 with the checkpoint's own observation normalization. The last line
of each run: `diagnose: run=R epochs=... success=...`.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
import torch

from demolearn.data.arrays import DemoArrays, load_demo_arrays
from demolearn.train.build import algo_from_checkpoint
from demolearn.train.checkpoint import load_checkpoint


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
    rows: dict[int, dict[str, Any]] = {}
    log = run / "log.jsonl"
    if log.is_file():
        for line in log.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                rows[int(r["epoch"])] = r
    return rows


def checkpoints(run: Path) -> list[tuple[int, Path]]:
    found = []
    for p in (run / "checkpoints").glob("epoch_*.pt"):
        m = re.fullmatch(r"epoch_(\d+)\.pt", p.name)
        if m:
            found.append((int(m.group(1)), p))
    return sorted(found)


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
    description: str, per_run: Callable[..., None], filter_key: str, int_options: Mapping[str, int] | None = None
) -> None:
    """`SCRIPT RUN_DIR [RUN_DIR ...] [--dataset FILE] [--filter-key KEY] [--NAME N ...]`: `per_run` on
    each run, one thread; each of `int_options` (name: default) is a `--name` flag passed on as a keyword."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--dataset", default=None, help="default: the dataset the run was trained on")
    ap.add_argument("--filter-key", default=filter_key)
    for name, default in (int_options or {}).items():
        ap.add_argument(f"--{name}", type=int, default=default)
    args = ap.parse_args()
    torch.set_num_threads(1)
    for run in args.runs:
        per_run(run, args.dataset, args.filter_key, **{name: getattr(args, name) for name in int_options or {}})


@torch.no_grad()
def diagnose(run: Path, dataset: str | None, filter_key: str) -> None:
    d = load_run_demos(
        run,
        dataset,
        filter_key,
        algo="cql",
        fix="; for the critic of BCQ, IQL or TD3-BC use diagnostics/critic_reach.py",
    )
    ckpts, cfg, path, arrays, gamma, g, obs, acts = d.ckpts, d.cfg, d.path, d.arrays, d.gamma, d.returns, d.obs, d.acts
    rand = torch.rand(acts.shape, generator=torch.Generator().manual_seed(0)) * 2 - 1
    log = epoch_log(run)
    print(
        f"# {run}  ({cfg['algo']}, {Path(path).name}:{filter_key}, {arrays.num_samples} steps, "
        f"{len(arrays.demo_names)} demos, gamma {gamma})"
    )
    print(
        f"{'epoch':>5} {'success':>7} {'alpha':>6} {'alpha_p':>7} {'act_mse':>7} {'grip_agree':>10} "
        f"{'q_data':>8} {'mc':>6} {'corr':>6} {'q_pi-q_data':>11} {'q_rand-q_data':>13}"
    )
    succ = []
    for epoch, p in ckpts:
        algo = algo_from_checkpoint(load_checkpoint(p))
        algo.nets.eval()
        actor, critic = algo.nets["actor"], algo.nets["critic"]
        mean, _ = actor(obs)
        pi = torch.tanh(mean.float())
        q_data = critic(obs, acts).min(0).values.double().numpy()
        q_pi = critic(obs, pi).min(0).values.double().numpy()
        q_rand = critic(obs, rand).min(0).values.double().numpy()
        act_mse = float(((pi - acts) ** 2).mean())
        grip_agree = float(((pi[:, -1] > 0) == (acts[:, -1] > 0)).float().mean())
        corr = float(np.corrcoef(q_data, g)[0, 1]) if q_data.std() > 0 else float("nan")
        row = log.get(epoch, {})
        s = row.get("eval/success_rate")
        succ.append("-" if s is None else f"{s:.2f}")
        alpha = row.get("train/actor/alpha", float("nan"))
        alpha_p = row.get("train/critic/alpha_prime", float("nan"))
        print(
            f"{epoch:>5} {succ[-1]:>7} {alpha:>6.3f} {alpha_p:>7.3f} {act_mse:>7.4f} {grip_agree:>10.3f} "
            f"{q_data.mean():>8.3f} {g.mean():>6.3f} {corr:>6.3f} {(q_pi - q_data).mean():>11.3f} "
            f"{(q_rand - q_data).mean():>13.3f}"
        )
    print(f"diagnose: run={run.name} epochs={','.join(str(e) for e, _ in ckpts)} success={','.join(succ)}")


def main() -> None:
    main_over_runs(__doc__.splitlines()[0], diagnose, "valid")


if __name__ == "__main__":
    main()
