"""Success rate of MG checkpoint policies by skill: the measurement behind `demos.mg.MG_TASKS`.

    python -m diagnostics.mg_calibration --task can --skills 0.5,0.7,0.9 [--rollouts 8] [--seed 0]
    python -m diagnostics.mg_calibration --task lift --table        # the task's own checkpoints

Each rollout is a 150-step MG rollout exactly as `demolearn generate --recipe mg` makes it (same
model, same seeding scheme, one process). Prints one line per skill:
`mg: task=<t> skill=<s> success=<k>/<n> rate=<r> noise_std=<sigma> speed=<v>` and, with `--table`,
the dataset's overall mix next to the target (`MGTask.target_mix`).
"""

from __future__ import annotations

import argparse

import numpy as np

from demolearn.demos.generate import demo_seed
from demolearn.demos.mg import MG_LENGTH, MG_TASKS
from demolearn.demos.rollout import record_episode
from demolearn.demos.scripted.base import get_demonstrator
from demolearn.envs.robosuite_env import RobosuiteEnv


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="can")
    ap.add_argument("--skills", default="", help="comma-separated skills (default: --table)")
    ap.add_argument("--table", action="store_true", help="measure the task's calibrated checkpoints")
    ap.add_argument("--rollouts", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    mg = MG_TASKS[args.task]
    skills = list(mg.skills) if args.table or not args.skills else [float(x) for x in args.skills.split(",")]
    env = RobosuiteEnv.for_task(args.task)
    cls = get_demonstrator(args.task)
    rates = []
    for c, skill in enumerate(skills):
        policy = mg.model.policy(skill, c)
        wins = 0
        for i in range(args.rollouts):
            s = demo_seed(args.seed, 1000 * c + i, 0)
            env.seed(s)
            ep = record_episode(
                env,
                cls,
                policy.profile,
                np.random.default_rng(s),
                max_steps=MG_LENGTH,
                fixed_length=MG_LENGTH,
                checkpoint=policy,
            )
            wins += ep.success
        rates.append(wins / args.rollouts)
        print(
            f"mg: task={args.task} skill={skill:g} success={wins}/{args.rollouts} rate={rates[-1]:.2f} "
            f"noise_std={policy.noise_std:.3f} speed={policy.profile.speed:.2f}",
            flush=True,
        )
    if args.table or not args.skills:
        print(f"mg: task={args.task} mix={np.mean(rates):.3f} target={mg.target_mix:.3f}")
    env.close()


if __name__ == "__main__":
    main()
