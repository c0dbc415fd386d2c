"""What BCQ's action model gives its critic to choose from, checkpoint by checkpoint, on a run's demos.

    python -m diagnostics.bcq_spread RUN_DIR [RUN_DIR ...] [--dataset FILE] [--filter-key train] [--states 2000]

BCQ's policy is "sample N actions from the cVAE p_w(a | s), perturb them with the actor, take the
highest-Q one". The critic can only improve on the sampler if the N draws differ. On up to
`--states` states of the demos (every k-th step) this prints, per checkpoint:

- `draw_std`: std across the N = 100 raw draws of one state (RMS over states and dims): the
  choice the critic has;
- `resid_std`: RMS of a_demo minus the draws' mean: how widely the data's actions scatter around
  what the sampler means (a model of the data's distribution has draw_std near resid_std);
- `gen_std`: for generated MG files, RMS of the generating checkpoints' action-noise std sigma(s)
  over the same steps (`demolearn.demos.mg`; '-' for other files);
- `actor_shift`: RMS of the perturbation actor's change to a draw (0 without an actor);
- `pick_vs_mean`: RMS distance of the chosen action from the draws' mean (what choice + actor
  change, against the mean action a deterministic regressor would give);
- `q_gain`: mean over states of max_i Q_1(s, a_i) - mean_i Q_1(s, a_i), the value the argmax buys;
- `kl`: the cVAE's logged KL term at that epoch (a collapsed posterior sits near 0).

The last line per checkpoint: `spread: run=R epoch=E draw_std=... resid_std=... ...`.
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import torch

from demolearn.train.build import algo_from_checkpoint
from demolearn.train.checkpoint import load_checkpoint
from diagnostics.run_demos import epoch_log, load_run_demos, main_over_runs

N_DRAWS = 100


def generating_std(path: str, demo_names: list[str], lengths: np.ndarray) -> np.ndarray | None:
    """sigma(skill) of each step's generating MG checkpoint, or None when the file is not generated MG."""
    from demolearn.demos.mg import MG_TASKS

    with h5py.File(path, "r") as f:
        task = f["data"].attrs.get("task")
        task = task.decode() if isinstance(task, bytes) else task
        if task not in MG_TASKS:
            return None
        skills = [f[f"data/{d}"].attrs.get("skill") for d in demo_names]
    if any(s is None for s in skills):
        return None
    model = MG_TASKS[str(task)].model
    return np.repeat([model.noise_std(float(s)) for s in skills], lengths)


def rms(x: torch.Tensor) -> float:
    return float(x.double().pow(2).mean().sqrt())


@torch.no_grad()
def spread(run: Path, dataset: str | None, filter_key: str, *, states: int) -> None:
    d = load_run_demos(run, dataset, filter_key, algo="bcq")
    every = max(1, d.arrays.num_samples // states)
    idx = torch.arange(0, d.arrays.num_samples, every)
    obs = {k: v[idx] for k, v in d.obs.items()}
    acts = d.acts[idx]
    gen = generating_std(d.path, list(d.arrays.demo_names), d.arrays.lengths)
    gen_std = "-" if gen is None else f"{float(np.sqrt(np.mean(gen[idx.numpy()] ** 2))):.3f}"
    log = epoch_log(run)
    print(
        f"# {run}  (bcq, {Path(d.path).name}:{filter_key}, {len(idx)} of {d.arrays.num_samples} steps, "
        f"N = {N_DRAWS}, use_actor={d.cfg['algo_config'].get('use_actor')})"
    )
    print(
        f"{'epoch':>5} {'success':>7} {'kl':>8} {'draw_std':>8} {'resid_std':>9} {'gen_std':>7} "
        f"{'actor_shift':>11} {'pick_vs_mean':>12} {'q_gain':>7}"
    )
    for epoch, p in d.ckpts:
        torch.manual_seed(0)
        algo = algo_from_checkpoint(load_checkpoint(p))
        algo.nets.eval()
        nets = algo.nets["bcq"]
        raw = nets.action_sampler.sample(obs, N_DRAWS)  # (B, N, A)
        cands = nets.actor(obs, raw) if nets.actor is not None else raw
        mean = raw.mean(dim=1)
        q = nets.q1(obs, cands)  # (B, N)
        pick = cands[torch.arange(len(idx)), q.argmax(dim=1)]
        row = log.get(epoch, {})
        s = row.get("eval/success_rate")
        kl = row.get("train/action_sampler/kl", float("nan"))
        vals = {
            "draw_std": rms(raw.std(dim=1)),
            "resid_std": rms(acts - mean),
            "actor_shift": rms(cands - raw),
            "pick_vs_mean": rms(pick - mean),
            "q_gain": float((q.max(dim=1).values - q.mean(dim=1)).mean()),
        }
        succ = "-" if s is None else f"{s:.2f}"
        print(
            f"{epoch:>5} {succ:>7} {kl:>8.5f} {vals['draw_std']:>8.4f} {vals['resid_std']:>9.4f} {gen_std:>7} "
            f"{vals['actor_shift']:>11.4f} {vals['pick_vs_mean']:>12.4f} {vals['q_gain']:>7.4f}"
        )
        print(
            f"spread: run={run.name} epoch={epoch} success={succ} kl={kl:.5f} gen_std={gen_std} "
            + " ".join(f"{k}={v:.4f}" for k, v in vals.items())
        )


def main(argv: list[str] | None = None) -> None:
    main_over_runs(__doc__.splitlines()[0], spread, "train", {"states": 2000}, argv=argv)


if __name__ == "__main__":
    main()
