"""`demolearn multiply`: the command's arguments and handler (the work is `run.multiply`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from demolearn.configs import natural_int, positive_float, positive_int


def cmd_multiply(args: argparse.Namespace) -> int:
    """Run `demolearn multiply`; bad input raises `DemolearnError` (one line, exit 2 in the CLI)."""
    from demolearn.demos.multiply.run import MultiplyOptions, multiply

    opts = MultiplyOptions(
        source=args.source,
        out=args.out,
        num_demos=args.num_demos,
        filter_key=args.filter_key,
        workers=args.workers,
        seed=args.seed,
        keep_failed=args.keep_failed,
        force=args.force,
        init_scale=args.init_scale,
        boundaries=args.boundaries,
        select_per_subtask=args.select_per_subtask,
        max_attempts=args.max_attempts,
        settle_steps=args.settle_steps,
        show_progress=not args.quiet,
    )
    stats = multiply(opts)
    short = "" if stats["complete"] else f" - stopped at --max-attempts {opts.attempt_limit}, short of {opts.num_demos}"
    print(
        f"wrote {opts.out}: {stats['successes']} demos from {len(stats['source_demos'])} sources "
        f"({stats['attempts']} attempts, success rate {stats['success_rate']:.1%}, {stats['wall_s']:.0f} s){short}; "
        f"stats: {opts.stats_path}"
    )
    return 0


def add_multiply_command(sub: argparse._SubParsersAction) -> None:
    """Register `demolearn multiply` (MimicGen-style generation from a few source demos)."""
    p = sub.add_parser(
        "multiply",
        help="generate many demos from a few by re-targeting their object-centric segments",
        description="Cut each source demo into object-centric subtasks, move the segments onto new "
        "scenes and replay them in the simulator; keep the attempts that succeed "
        "(MimicGen, Mandlekar et al. 2023). See docs/multiply.md.",
    )
    p.add_argument("source", type=Path, help="source .hdf5 (robomimic layout, with states and actions)")
    p.add_argument("--num-demos", type=positive_int, required=True, help="successful demos to generate")
    p.add_argument(
        "--out",
        type=Path,
        required=True,
        help="output .hdf5 (a new file, unless --force); OUT.stats.json is written beside it",
    )
    p.add_argument("--filter-key", default=None, help="use only the source demos of this filter key")
    p.add_argument("--workers", type=positive_int, default=1, help="parallel worker processes")
    p.add_argument("--seed", type=natural_int, default=0)
    p.add_argument(
        "--keep-failed", type=Path, default=None, metavar="FAILED.hdf5", help="also write the failed attempts here"
    )
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    p.add_argument(
        "--init-scale",
        type=positive_float,
        default=1.0,
        metavar="K",
        help="widen the scene's placement ranges K times (default 1: the task's own)",
    )
    p.add_argument(
        "--boundaries",
        type=Path,
        default=None,
        metavar="JSON",
        help='subtask ends per source demo, {"demo_0": [40], ...}, instead of the signals',
    )
    p.add_argument(
        "--select-per-subtask",
        action="store_true",
        help="choose a source demo for every subtask (default: one per attempt)",
    )
    p.add_argument(
        "--settle-steps",
        type=natural_int,
        default=20,
        help="hold the last target up to this many steps short of success (default 20; 0: MimicGen's)",
    )
    p.add_argument("--max-attempts", type=positive_int, default=None, help="default: 20 per demo asked")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_multiply)
