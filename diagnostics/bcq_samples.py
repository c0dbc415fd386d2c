"""What BCQ's critic adds at test time: roll a BCQ checkpoint out choosing the highest-Q of N sampled actions.

    python -m diagnostics.bcq_samples CHECKPOINT [--n 1,100] [--episodes 20] [--seed 5000] [--workers 1]

BCQ acts by sampling N actions from its generative action model (cVAE or GMM), perturbing them
with the actor if it has one, and executing the one its first critic scores highest (N = 100 in
the paper's presets). With N = 1 the critic plays no part: the policy is the sampler (+ actor)
alone. Comparing the two on the same episodes shows whether the critic's ranking helps, hurts or
does nothing. `N:noactor` (e.g. `--n 100,1,1:noactor`) also drops the perturbation actor: with
N = 1 the policy is then the action sampler's draw alone. Prints one line per setting:
`bcq_samples: N=... actor=yes|no success=... episodes=... seed=...`.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from demolearn.train.build import algo_from_checkpoint
from demolearn.train.checkpoint import load_checkpoint
from demolearn.train.evaluate_checkpoint import evaluate_checkpoint


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("--n", default="1,100", help="comma list of action-sample counts")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=5000)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--horizon", type=int, default=None, help="default: the run's eval horizon")
    args = ap.parse_args(argv)
    ckpt = load_checkpoint(args.checkpoint)
    cfg = ckpt.metadata["config"]
    if cfg["algo"] != "bcq":
        raise SystemExit(f"{args.checkpoint}: a {cfg['algo']} checkpoint (fix: pass a BCQ run's checkpoint)")
    for item in args.n.split(","):
        n_text, _, flag = item.partition(":")
        if not n_text.isdigit() or flag not in ("", "noactor"):
            raise SystemExit(f"--n {args.n}: {item!r} is not N or N:noactor (fix: e.g. --n 100,1,1:noactor)")
        n = int(n_text)
        algo = algo_from_checkpoint(ckpt)
        algo.config = dataclasses.replace(algo.config, num_action_samples_rollout=n)
        if flag == "noactor":
            algo.nets["bcq"].actor = None
        actor = "yes" if algo.nets["bcq"].actor is not None else "no"
        res = evaluate_checkpoint(
            args.checkpoint,
            episodes=args.episodes,
            horizon=args.horizon,
            workers=args.workers,
            seed=args.seed,
            show_progress=False,
            policy=algo,
        )
        print(
            f"bcq_samples: N={n} actor={actor} success={res.success_rate:.2f} episodes={args.episodes} "
            f"seed={args.seed}",
            flush=True,
        )


if __name__ == "__main__":
    main()
