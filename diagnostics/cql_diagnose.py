"""What a CQL run has learned, checkpoint by checkpoint, on held-out demos.

    python -m diagnostics.cql_diagnose RUN_DIR [RUN_DIR ...] [--dataset FILE] [--filter-key valid]

For every `checkpoints/epoch_*.pt` of each run, on the demos of `--filter-key`:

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

from pathlib import Path

import numpy as np
import torch

from demolearn.train.build import algo_from_checkpoint
from demolearn.train.checkpoint import load_checkpoint
from diagnostics.run_demos import epoch_log, load_run_demos, main_over_runs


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


def main(argv: list[str] | None = None) -> None:
    main_over_runs(__doc__.splitlines()[0], diagnose, "valid", argv=argv)


if __name__ == "__main__":
    main()
