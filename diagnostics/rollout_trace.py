"""Print what a checkpoint's policy commands along a rollout: actions, gripper opening, object height.

    python -m diagnostics.rollout_trace CHECKPOINT [--episodes 1] [--every 8] [--steps 200] [--seed 100]

One line every `--every` steps (and at success): step, the 7-D action, the gripper finger qpos and
the object's height (the first three entries of `object` are its position). Shows where a policy
stalls, e.g. an arm at rest above the cube with the gripper command held open.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from demolearn.envs.robosuite_env import RobosuiteEnv
from demolearn.train.build import algo_from_checkpoint
from demolearn.train.checkpoint import load_checkpoint


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint")
    ap.add_argument("--episodes", type=int, default=1)
    ap.add_argument("--every", type=int, default=8)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--seed", type=int, default=100)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    ckpt = load_checkpoint(args.checkpoint)
    algo = algo_from_checkpoint(ckpt)
    env = RobosuiteEnv(ckpt.env_args or {}, source=str(ckpt.path))
    keys = [s["key"] for s in ckpt.metadata["obs_specs"]]
    np.set_printoptions(precision=2, suppress=True)
    for ep in range(args.episodes):
        env.seed(args.seed + ep)
        obs = env.reset()
        algo.reset(1)
        for t in range(args.steps):
            action = algo.act({k: torch.as_tensor(obs[k][None], dtype=torch.float32) for k in keys})[0].numpy()
            obs, _, _, _ = env.step(action)
            done = env.is_success()
            if t % args.every == 0 or done:
                print(
                    f"episode {ep} step {t:3d} action {action} gripper_qpos {obs['robot0_gripper_qpos']} "
                    f"object_z {float(obs['object'][2]):.3f}"
                )
            if done:
                print(f"episode {ep}: success at step {t}")
                break
        else:
            print(f"episode {ep}: no success in {args.steps} steps")
    env.close()


if __name__ == "__main__":
    main()
