"""The `demolearn` command."""

from __future__ import annotations

import argparse
import errno
import json
import logging
import os
import re
import sys
from pathlib import Path

from demolearn.configs import Parser, int_at_least, natural_int, positive_int, values_of
from demolearn.errors import DemolearnError


def _add_generate(sub: argparse._SubParsersAction) -> None:
    from demolearn.envs.tasks import TASKS

    p = sub.add_parser("generate", help="make a dataset with scripted demonstrators")
    p.add_argument("--task", required=True, help=", ".join(TASKS))
    p.add_argument("--recipe", default="ph", help="ph, mh, mg or paired (default ph)")
    p.add_argument("--num-demos", type=positive_int, default=None, help="default: the recipe's paper size")
    p.add_argument("--out", required=True, type=Path, help="output .hdf5 (a new file, unless --force)")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.add_argument("--seed", type=natural_int, default=0)
    p.add_argument("--workers", type=positive_int, default=1, help="parallel worker processes")
    p.add_argument("--cameras", default="", help="comma-separated cameras to record images from (default none)")
    p.add_argument("--image-size", type=int_at_least(8), default=None, help="image side (default: the task's)")
    p.set_defaults(func=cmd_generate)


def cmd_generate(args: argparse.Namespace) -> int:
    from demolearn.demos.cli import build_dataset

    path, stats = build_dataset(
        task=args.task,
        recipe=args.recipe,
        num_demos=args.num_demos,
        out=args.out,
        seed=args.seed,
        workers=args.workers,
        force=args.force,
        cameras=tuple(c for c in args.cameras.split(",") if c),
        image_size=args.image_size,
    )
    print(f"wrote {path}: {stats['kept']} demos ({stats['attempts']} attempts, {stats['wall_s']:.0f} s)")
    return 0


def _add_train(sub: argparse._SubParsersAction) -> None:
    from demolearn.algos.presets import ObsSpace, Profile
    from demolearn.algos.titles import ALGO_TITLES
    from demolearn.envs.tasks import DatasetType
    from demolearn.train.observations import ObsVariant

    p = sub.add_parser("train", help="train a policy")
    p.add_argument("--algo", default="bc_rnn", help=", ".join(ALGO_TITLES))
    p.add_argument("--dataset", type=Path, help="robomimic-layout .hdf5")
    p.add_argument("--seed", type=natural_int, default=0)
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="run folder (default runs/<algo>_<dataset>_s<seed>; a new one, unless --force)",
    )
    p.add_argument("--force", action="store_true", help="replace the run --out holds")
    p.add_argument(
        "--preset",
        default=None,
        choices=values_of(DatasetType),
        help="ph, mh or mg hyperparameters (default: the dataset's type)",
    )
    p.add_argument("--obs", default="low_dim", choices=values_of(ObsSpace), help="low_dim or image")
    p.add_argument(
        "--obs-variant",
        default="default",
        choices=values_of(ObsVariant),
        help="observation study: default, eef_vel, joint, no_rand, no_wrist",
    )
    p.add_argument(
        "--profile",
        default="quick",
        choices=values_of(Profile),
        help="quick (minutes on a CPU), paper (the paper's schedule), converge (that, stopped when done)",
    )
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config value")
    p.add_argument("--config", type=Path, default=None, help="rerun from RUN_DIR/config.json")
    p.add_argument("--resume", type=Path, default=None, metavar="RUN_DIR", help="continue a run")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_train)


def cmd_train(args: argparse.Namespace) -> int:
    from demolearn.train.loop import train
    from demolearn.train.setup import config_from_args

    config, resume = config_from_args(args)
    result = train(config, resume=resume, force=args.force, show_progress=not args.quiet)
    s = result.summary
    print(
        json.dumps(
            {
                k: s[k]
                for k in (
                    "best_success_rate",
                    "best_epoch",
                    "last_success_rate",
                    "lowest_valid_loss_success_rate",
                    "lowest_valid_loss_epoch",
                )
            }
        )
    )
    print(f"run folder: {result.run_dir}")
    print(f"best checkpoint: {result.best_checkpoint}")
    return 0


def _add_eval(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="evaluate a checkpoint (or a run folder's best) with rollouts")
    p.add_argument("checkpoint", type=Path)
    p.add_argument("--episodes", type=positive_int, default=50)
    p.add_argument("--horizon", type=positive_int, default=None, help="default: the run's eval.horizon")
    p.add_argument("--workers", type=positive_int, default=1)
    p.add_argument("--seed", type=natural_int, default=1000)
    p.add_argument("--video", type=Path, default=None, help="write the first episodes to this mp4 (a new file)")
    p.add_argument("--video-episodes", type=natural_int, default=2)
    p.add_argument(
        "--video-skip",
        type=positive_int,
        default=None,
        help="a frame every N steps (default: the run's eval.video_skip, 5; 1: every step)",
    )
    p.add_argument("--force", action="store_true", help="overwrite --video if it exists")
    p.set_defaults(func=cmd_eval)


def cmd_eval(args: argparse.Namespace) -> int:
    if args.video is not None:
        from demolearn.fileio import check_output

        check_output(args.video, force=args.force, what="--video")
    from demolearn.train.evaluate_checkpoint import evaluate_checkpoint

    result = evaluate_checkpoint(
        args.checkpoint,
        episodes=args.episodes,
        horizon=args.horizon,
        workers=args.workers,
        seed=args.seed,
        video=args.video,
        video_episodes=args.video_episodes if args.video else 0,
        video_skip=args.video_skip,
    )
    pace = result.success_length
    print(
        json.dumps(
            {
                "success_rate": result.success_rate,
                "episodes": result.episodes,
                "success_length": None if pace is None else round(pace, 1),
                "lengths": result.lengths,
                "crashes": result.crashes,
                "wall_s": round(result.wall_s, 1),
                "videos": result.videos,
            }
        )
    )
    return 0


def _add_demo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="generate Lift demos, train BC-RNN, evaluate 50 rollouts")
    p.add_argument("--workdir", type=Path, default=Path("runs/demo"))
    p.add_argument("--num-demos", type=positive_int, default=200)
    p.add_argument("--workers", type=positive_int, default=2)
    p.add_argument("--seed", type=natural_int, default=0)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.set_defaults(func=cmd_demo)


def cmd_demo(args: argparse.Namespace) -> int:
    from demolearn.demo import run_demo

    return run_demo(args)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="demolearn", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_generate(sub)
    _add_train(sub)
    _add_eval(sub)
    _add_demo(sub)
    from demolearn.data.cli import add_dataset_commands
    from demolearn.demos.collect import add_collect_command
    from demolearn.demos.multiply.cli import add_multiply_command

    add_dataset_commands(sub)
    add_collect_command(sub)
    add_multiply_command(sub)
    from demolearn.study.cli import add_report_command, add_study_command

    add_study_command(sub)
    add_report_command(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run a command. Whatever goes wrong is one line on stderr: bad input (`DemolearnError`) exits
    with its code (2), a file-system error (`OSError`) names its path, and anything else is an
    internal error whose traceback goes to a file the line names (exit 1)."""
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        logging.basicConfig(
            level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
        )
        return int(args.func(args) or 0)
    except DemolearnError as exc:
        return _fail(str(exc), exc.exit_code)
    except KeyboardInterrupt:
        print("demolearn: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:
        return _fail(*_os_error(exc))
    except MemoryError:
        return _fail("out of memory (fix: free memory, or use smaller batches, images or datasets)", 1)
    except Exception as exc:  # noqa: BLE001 - the last resort: one line, the traceback in a file
        saved = _save_traceback(sys.argv[1:] if argv is None else argv)
        return _fail(f"internal error: {type(exc).__name__}: {str(exc)[:500]} ({saved})", 1)


def _fail(message: str, code: int) -> int:
    line = " ".join(message.splitlines())
    print(f"demolearn: error: {line}", file=sys.stderr)
    return code


_OS_FIXES = {
    errno.ENOSPC: ("no space left on the device", "free disk space, or write elsewhere", 1),
    errno.EDQUOT: ("disk quota exceeded", "free disk space, or write elsewhere", 1),
    errno.EACCES: ("permission denied", "check the path's permissions, or use another path", 2),
    errno.EPERM: ("operation not permitted", "check the path's permissions, or use another path", 2),
    errno.EROFS: ("read-only file system", "write to a writable folder", 2),
    errno.ENOENT: ("no such file or folder", "check the path", 2),
    errno.ENOTDIR: ("a part of the path is not a folder", "check the path", 2),
    errno.EISDIR: ("is a folder", "pass a file path", 2),
    errno.EMFILE: ("too many open files", "raise the limit (`ulimit -n`)", 1),
}


def _os_error(exc: OSError) -> tuple[str, int]:
    """(one line naming the path and the fix, exit status) for a file-system error."""
    number = exc.errno
    if number is None:  # h5py and others put it in the text: "... errno = 28, error message = ..."
        found = re.search(r"errno = (\d+)", str(exc))
        number = int(found.group(1)) if found else None
    what, fix, code = _OS_FIXES.get(number or 0, (exc.strerror or str(exc), "check the path and the disk", 1))
    where = ": ".join(str(p) for p in (exc.filename, exc.filename2) if p is not None)
    return f"{where + ': ' if where else ''}{what} [{type(exc).__name__} {number}] (fix: {fix})", code


def _save_traceback(argv: list[str]) -> str:
    """Write the command and the current exception's traceback to a new file in the temp folder; say where."""
    import shlex
    import tempfile
    import traceback

    text = f"demolearn {shlex.join(argv)}\n\n{traceback.format_exc()}"
    try:
        fd, path = tempfile.mkstemp(prefix="demolearn-traceback-", suffix=".txt")
        with os.fdopen(fd, "w") as f:
            f.write(text)
    except OSError as exc:
        return f"traceback not saved: {exc}"
    return f"traceback in {path}; please report it"


if __name__ == "__main__":
    sys.exit(main())
