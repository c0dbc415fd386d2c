"""`demolearn collect`: the command (arguments and handler) for teleoperated demonstrations.

The recording itself is `demos.teleop.collect_demos`; this is the command's arguments and handler.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from demolearn.configs import natural_float, natural_int, positive_float, positive_int


def cmd_collect(args: argparse.Namespace) -> int:
    import os

    from demolearn.demos.teleop import require_display
    from demolearn.fileio import check_output

    check_output(args.out, force=args.force, what="--out")  # before the display and the env
    require_display()
    if "mujoco" not in sys.modules:  # robosuite's on-screen viewer needs an on-screen GL backend
        os.environ.setdefault("MUJOCO_GL", "glfw")
    from demolearn.demos.teleop import collect_demos, open_device, viewer_env_args
    from demolearn.envs.robosuite_env import RobosuiteEnv, make_env_args
    from demolearn.envs.tasks import get_task

    spec = get_task(args.task)

    env_args = make_env_args(spec)
    env = RobosuiteEnv(viewer_env_args(env_args))
    if args.scene_seed is not None:  # the scenes the attempts start from, reproducibly
        env.seed(args.scene_seed)
    try:
        device = open_device(
            args.device, env, pos_sensitivity=args.pos_sensitivity, rot_sensitivity=args.rot_sensitivity
        )
        result = collect_demos(
            env,
            device,
            out=args.out,
            env_args=env_args,
            task=spec.name,
            num_demos=args.num_demos,
            max_steps=args.max_steps,
            operator_id=args.operator,
            tier=args.tier,
            device_name=args.device,
            render=env.env.render,
            seed=args.seed,
            max_rate_hz=args.max_fr or None,
            force=args.force,
        )
    finally:
        env.close()
    print(
        f"wrote {result['path']}: {result['num_demos']} demos ({result['attempts']} attempts)"
        + (" - interrupted" if result["interrupted"] else "")
    )
    return 130 if result["interrupted"] else 0


def add_collect_command(sub: argparse._SubParsersAction) -> None:
    """Register `demolearn collect` (teleoperation with robosuite's keyboard / SpaceMouse drivers)."""
    p = sub.add_parser(
        "collect",
        help="record demonstrations by teleoperation (needs a display)",
        description="Teleoperate a task with robosuite's Keyboard or SpaceMouse and write the "
        "successful attempts in the dataset layout `generate` writes (low-dim obs; "
        "add images later with `demolearn dataset extract-obs`).",
    )
    p.add_argument("--task", required=True, help="lift, can, square, transport, tool_hang")
    p.add_argument("--device", default="keyboard", choices=("keyboard", "spacemouse"))
    p.add_argument("--out", required=True, type=Path, help="output .hdf5 (a new file, unless --force)")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.add_argument("--num-demos", type=positive_int, default=1)
    p.add_argument("--max-steps", type=positive_int, default=2000, help="steps per attempt before it is abandoned")
    p.add_argument("--operator", default="human", help="operator id stored with each demo")
    p.add_argument("--tier", default=None, help="operator tier stored with each demo (worse, okay, better)")
    p.add_argument("--pos-sensitivity", type=positive_float, default=1.0)
    p.add_argument("--rot-sensitivity", type=positive_float, default=1.0)
    p.add_argument(
        "--max-fr",
        type=natural_float,
        default=20.0,
        help="at most this many steps a second (20 = real time at 20 Hz control; 0: unlimited)",
    )
    p.add_argument("--seed", type=natural_int, default=0, help="seed of the train/valid split")
    p.add_argument(
        "--scene-seed",
        type=natural_int,
        default=None,
        help="seed of the attempts' initial scenes (default: a fresh draw each run)",
    )
    p.set_defaults(func=cmd_collect)
