"""`demolearn dataset ...`: argument parsing and thin handlers.

The work is done in `data.validate`, `data.info`, `data.edit`, `data.extract`, `data.playback`,
`data.lerobot_export` and `data.lerobot_import`;
every bad input there is a `DemolearnError` (one line, exit code 2).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from demolearn.configs import (
    int_at_least,
    natural_int,
    positive_int,
)
from demolearn.errors import DemolearnError


def _progress(args: argparse.Namespace) -> bool:
    return not getattr(args, "quiet", False)


def _json_default(value: Any) -> Any:
    if isinstance(value, Path):
        return str(value)
    raise TypeError(type(value).__name__)


# ------------------------------------------------------------------------------------- info
def cmd_info(args: argparse.Namespace) -> int:
    from demolearn.data.info import dataset_info, format_info

    info = dataset_info(args.file, full=not args.quick, show_progress=_progress(args))
    print(json.dumps(info, default=_json_default) if args.json else format_info(info))
    return 0


def cmd_validate(args: argparse.Namespace) -> int:
    from demolearn.data.validate import validate

    problems = validate(args.file, show_progress=_progress(args))
    for p in problems:
        print(f"demolearn: error: {p}", file=sys.stderr)
    if problems:
        print(f"{args.file}: {len(problems)} problem(s)")
        return DemolearnError.exit_code
    print(f"{args.file}: ok")
    return 0


# ------------------------------------------------------------------------------------- edit
def cmd_split(args: argparse.Namespace) -> int:
    from demolearn.data.edit import split

    masks = split(args.file, filter_key=args.filter_key, ratio=args.ratio, seed=args.seed, force=args.force)
    print(", ".join(f"{k}: {len(v)} demos" for k, v in masks.items()) + f"  (written to {args.file})")
    return 0


def cmd_subset(args: argparse.Namespace) -> int:
    from demolearn.data.edit import subset

    exclude = [n.strip() for n in args.exclude.split(",") if n.strip()] if args.exclude is not None else None
    key, names = subset(
        args.file,
        fraction=args.fraction,
        tier=args.tier,
        exclude=exclude,
        name=args.name,
        filter_key=args.filter_key,
        seed=args.seed,
        force=args.force,
    )
    print(f"filter key '{key}': {len(names)} demos  (written to {args.file})")
    return 0


def cmd_merge(args: argparse.Namespace) -> int:
    from demolearn.data.edit import merge

    result = merge(args.out, args.inputs, force=args.force, show_progress=_progress(args))
    print(
        f"wrote {result['path']}: {result['num_demos']} demos from {len(args.inputs)} files; filter keys: "
        + (", ".join(f"{k} ({n})" for k, n in result["filter_keys"].items()) or "none")
    )
    if result["partial_filter_keys"]:
        print(
            "note: filter keys present in only some inputs (they hold only those inputs' demos): "
            + ", ".join(result["partial_filter_keys"]),
            file=sys.stderr,
        )
    return 0


# ------------------------------------------------------------------------------------- extract
def cmd_extract(args: argparse.Namespace) -> int:
    from demolearn.data.extract import ExtractOptions, extract_obs, parse_image_size
    from demolearn.envs.object_layout import parse_layout

    options = ExtractOptions(
        cameras=tuple(c.strip() for c in args.cameras.split(",") if c.strip()),
        image_hw=parse_image_size(args.image_size),
        done_mode=args.done_mode,
        workers=args.workers,
        low_dim_extra=args.low_dim_extra,
        filter_key=args.filter_key,
        num_demos=args.demos,
        reflections=args.reflections,
        layout=parse_layout(args.layout, key="--layout") if args.layout else None,
    )
    result = extract_obs(args.input, args.output, options, force=args.force, show_progress=_progress(args))
    print(
        f"wrote {result['path']}: {result['num_demos']} demos, obs keys: "
        + ", ".join(f"{k} {tuple(s)}" for k, s in result["obs"].items())
    )
    return 0


def cmd_convert_layout(args: argparse.Namespace) -> int:
    from demolearn.data.layout import convert_layout
    from demolearn.envs.object_layout import parse_layout

    to = parse_layout(args.to, key="--to")
    source = parse_layout(args.source, key="--from") if args.source else None
    result = convert_layout(args.input, args.output, to, source=source, force=args.force, show_progress=_progress(args))
    how = "rewrote obs/object and next_obs/object" if result["rewritten"] else "object unchanged"
    print(
        f"wrote {result['path']}: {result['num_demos']} demos, layout {result['from']} -> {result['to']} ({how}; "
        f"the input was stamped {result['stamped']})"
    )
    return 0


def cmd_playback(args: argparse.Namespace) -> int:
    from demolearn.data.playback import format_playback, playback
    from demolearn.fileio import check_output

    if args.video is not None:
        check_output(args.video, force=args.force, what="--video")

    summary = playback(
        args.file,
        use_actions=args.use_actions,
        num_demos=args.demos,
        filter_key=args.filter_key,
        video=args.video,
        camera=args.camera,
        video_size=args.video_size,
        show_progress=_progress(args),
    )
    print(json.dumps(summary) if args.json else format_playback(summary))
    return 0


# ------------------------------------------------------------------------------------- LeRobot
def cmd_export_lerobot(args: argparse.Namespace) -> int:
    from demolearn.data.lerobot_export import ExportOptions, export_lerobot
    from demolearn.data.lerobot_format import ImageStorage

    options = ExportOptions(
        images=ImageStorage.IMAGE if args.images else ImageStorage.VIDEO,
        fps=args.fps,
        task=args.task,
        float64=args.float64,
    )
    r = export_lerobot(args.input, args.out_dir, options, force=args.force, show_progress=_progress(args))
    print(
        f"wrote {r['path']}: LeRobot v3.0, {r['episodes']} episodes, {r['frames']} frames at {r['fps']} fps, "
        f"task '{r['task']}'; splits: {', '.join(f'{k} {v}' for k, v in r['splits'].items())}"
        + (f"; filter keys in the side file only: {', '.join(r['side_filter_keys'])}" if r["side_filter_keys"] else "")
    )
    return 0


def cmd_import_lerobot(args: argparse.Namespace) -> int:
    from demolearn.data.lerobot_import import import_lerobot

    r = import_lerobot(args.dir, args.output, force=args.force, show_progress=_progress(args))
    how = (
        "restored from demolearn's side file"
        if r["side_file"]
        else "a plain LeRobot dataset: no env metadata, train with rollouts off (--set eval.every_epochs=0)"
    )
    print(
        f"wrote {r['path']}: {r['num_demos']} demos, {r['frames']} samples ({how}); obs keys: "
        + ", ".join(f"{k} {tuple(s)}" for k, s in r["obs"].items())
        + f"; filter keys: {', '.join(r['filter_keys']) or 'none'}"
    )
    if r["ignored"]:
        print(f"note: features not imported: {', '.join(r['ignored'])}", file=sys.stderr)
    return 0


# ------------------------------------------------------------------------------------- parser
def _file(p: argparse.ArgumentParser, name: str = "file", help: str = "dataset .hdf5") -> None:
    p.add_argument(name, type=Path, help=help)


def add_dataset_commands(sub: argparse._SubParsersAction) -> None:
    """Register `demolearn dataset {info,validate,split,subset,merge,extract-obs,convert-layout,playback,
    export-lerobot,import-lerobot}`."""
    top = sub.add_parser(
        "dataset",
        help="inspect, split, merge, convert and replay datasets",
        description="Dataset tools. Files are never modified in place: edits go to a copy "
        "that is renamed over the original when complete.",
    )
    ds = top.add_subparsers(dest="dataset_command", required=True, metavar="COMMAND")
    _add_inspect_commands(ds)
    _add_mask_commands(ds)
    _add_replay_commands(ds)
    _add_lerobot_commands(ds)


def _add_inspect_commands(ds: argparse._SubParsersAction) -> None:
    """`demolearn dataset info, validate`."""
    p = ds.add_parser(
        "info",
        help="demos, samples, obs keys, action ranges, filter keys, lengths",
        description="Summarize a dataset after a full validation scan (stops at the first problem; "
        "`validate` lists them all).",
    )
    _file(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quick", action="store_true", help="check images by shape and dtype only (no decompression)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_info)

    p = ds.add_parser("validate", help="full scan: list every problem (exit 2 if any)")
    _file(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_validate)


def _add_mask_commands(ds: argparse._SubParsersAction) -> None:
    """`demolearn dataset split, subset, merge`."""
    p = ds.add_parser(
        "split",
        help="write train/valid filter keys (per operator)",
        description="Write K_train / K_valid (or train / valid): a random --ratio of each operator's "
        "demos goes to validation.",
    )
    _file(p)
    p.add_argument("--filter-key", default=None, help="split this filter key instead of all demos")
    p.add_argument("--ratio", type=float, default=0.1, help="validation fraction (default 0.1)")
    p.add_argument("--seed", type=natural_int, default=0)
    p.add_argument("--force", action="store_true", help="replace the filter keys if the file has them")
    p.set_defaults(func=cmd_split)

    p = ds.add_parser("subset", help="write a filter key: a fraction of the demos, one tier, or all but some")
    _file(p)
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--fraction", type=float, help="random fraction of each operator's demos (e.g. 0.2)")
    g.add_argument("--tier", help="operator tier: worse, okay or better")
    g.add_argument("--exclude", help="all demos but these (comma-separated names; needs --name)")
    p.add_argument("--name", default=None, help="filter key name (default: N_percent or the tier)")
    p.add_argument("--filter-key", default=None, help="take the subset of this filter key")
    p.add_argument("--seed", type=natural_int, default=0)
    p.add_argument("--force", action="store_true", help="replace the filter key if the file has it")
    p.set_defaults(func=cmd_subset)

    p = ds.add_parser(
        "merge",
        help="concatenate datasets of one env into a new file",
        description="Demos are renumbered demo_0.. in input order; filter keys are carried over "
        "with the new demo names; env_args and obs keys must match.",
    )
    _file(p, "out", "output .hdf5 (a new file, unless --force)")
    p.add_argument("inputs", nargs="+", type=Path, help="input datasets")
    p.add_argument("--force", action="store_true", help="overwrite OUT if it exists")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_merge)


def _add_replay_commands(ds: argparse._SubParsersAction) -> None:
    """`demolearn dataset extract-obs, convert-layout, playback`."""
    _add_extract_obs_command(ds)
    _add_convert_layout_command(ds)
    _add_playback_command(ds)


def _add_extract_obs_command(ds: argparse._SubParsersAction) -> None:
    """`demolearn dataset extract-obs`."""
    p = ds.add_parser(
        "extract-obs",
        help="regenerate obs / rewards / dones by replaying states",
        description="Replay each demo's states (xml protocol) to regenerate obs and next_obs "
        "(proprio, object, camera images), rewards (task success in the next state) "
        "and dones. Also converts raw robosuite demonstration files and robomimic "
        "convert_robosuite.py output. The output is written atomically.",
    )
    _file(p, "input", "input .hdf5 (robomimic layout, or raw robosuite demonstrations)")
    _file(p, "output", "output .hdf5 (a new file, unless --force)")
    p.add_argument("--force", action="store_true", help="overwrite OUTPUT if it exists")
    p.add_argument(
        "--cameras",
        default="",
        help="comma-separated cameras, e.g. agentview,robot0_eye_in_hand (default none: low-dim only)",
    )
    p.add_argument("--image-size", default="84", help="image side, or HxW (default 84)")
    p.add_argument(
        "--done-mode",
        type=int,
        default=2,
        choices=(0, 1, 2),
        help="0: done on success, 1: at the end of each demo, 2: either (default)",
    )
    p.add_argument("--workers", type=positive_int, default=1, help="parallel worker processes (default 1)")
    p.add_argument(
        "--reflections",
        action="store_true",
        help="render table reflections (robosuite's default look; 2.4x slower on a CPU renderer)",
    )
    p.add_argument(
        "--low-dim-extra",
        action="store_true",
        help="also store robosuite's per-object keys (e.g. cube_pos, gripper_to_cube_pos)",
    )
    p.add_argument("--filter-key", default=None, help="only the demos of this filter key")
    p.add_argument("--demos", type=positive_int, default=None, metavar="N", help="only the first N demos")
    p.add_argument(
        "--layout",
        default=None,
        help="object layout of the output: legacy (robosuite <= 1.4) or robosuite_1_5 (default: the input's)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_extract)


def _add_convert_layout_command(ds: argparse._SubParsersAction) -> None:
    """`demolearn dataset convert-layout`."""
    p = ds.add_parser(
        "convert-layout",
        help="rewrite obs/object in another layout (robosuite <= 1.4 or 1.5)",
        description="robosuite 1.5 reordered the object observation (and negated Lift's "
        "gripper_to_cube_pos). Rewrite obs/object and next_obs/object of every demo "
        "from the input's layout (its env_args: object_layout, else env_version < 1.5 "
        "is legacy) to --to, and record it. The input is not modified.",
    )
    _file(p, "input", "input .hdf5")
    _file(p, "output", "output .hdf5 (a new file, unless --force)")
    p.add_argument("--force", action="store_true", help="overwrite OUTPUT if it exists")
    p.add_argument("--to", required=True, help="legacy or robosuite_1_5")
    p.add_argument(
        "--from",
        dest="source",
        default=None,
        help="the input's real layout, where its stamp is wrong (legacy or robosuite_1_5)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_convert_layout)


def _add_playback_command(ds: argparse._SubParsersAction) -> None:
    """`demolearn dataset playback`."""
    p = ds.add_parser("playback", help="replay demos by states (or actions) and report drift and success")
    _file(p)
    p.add_argument(
        "--use-actions",
        action="store_true",
        help="restore the first state and step the recorded actions; report state drift",
    )
    p.add_argument("--demos", type=positive_int, default=None, metavar="N", help="only the first N demos")
    p.add_argument("--filter-key", default=None, help="only the demos of this filter key")
    p.add_argument("--video", type=Path, default=None, help="write the replay to this .mp4 (a new file)")
    p.add_argument("--force", action="store_true", help="overwrite --video if it exists")
    p.add_argument("--camera", default="agentview", help="video camera (default agentview)")
    p.add_argument("--video-size", type=int_at_least(16), default=256, help="video frame side (default 256)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_playback)


def _add_lerobot_commands(ds: argparse._SubParsersAction) -> None:
    """`demolearn dataset export-lerobot, import-lerobot`."""
    p = ds.add_parser(
        "export-lerobot",
        help="write a LeRobot v3.0 dataset folder (and demolearn's side file)",
        description="Write the dataset as a LeRobot v3.0 dataset: low-dim obs -> observation.state, "
        "cameras -> observation.images.<camera>, actions -> action, rewards / dones -> "
        "next.reward / next.done, filter keys that are episode ranges -> splits. env_args, "
        "states, model files, attributes and all filter keys go to meta/demolearn.hdf5, "
        "so that import-lerobot restores the file. The folder is written beside OUT_DIR "
        "and renamed into place.",
    )
    _file(p, "input", "input .hdf5 (robomimic layout, with observations)")
    p.add_argument("out_dir", type=Path, help="output folder (a new one, unless --force)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--video", action="store_true", help="cameras as H.264 mp4 (default; lossy, small)")
    g.add_argument("--images", action="store_true", help="cameras as PNG image columns (lossless)")
    p.add_argument(
        "--fps", type=positive_int, default=None, help="frames per second (default: the env's control_freq, else 20)"
    )
    p.add_argument("--task", default=None, help="task text (default: the task's instruction)")
    p.add_argument(
        "--float64",
        action="store_true",
        help="keep float64 state / action / reward (bit-exact round trip; LeRobot policies read float32)",
    )
    p.add_argument("--force", action="store_true", help="replace OUT_DIR if it holds a LeRobot dataset (or is empty)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_export_lerobot)

    p = ds.add_parser(
        "import-lerobot",
        help="read a LeRobot v3.0 dataset folder into a robomimic-layout file",
        description="Convert a LeRobot v3.0 dataset to robomimic's layout. A folder export-lerobot "
        "wrote comes back whole (env_args, states, filter keys, attributes); any other "
        "becomes an env-less dataset (obs/state, obs/<camera>_image, splits as filter "
        "keys) that trains with rollouts off. The output is written atomically and "
        "validated.",
    )
    p.add_argument("dir", type=Path, help="LeRobot dataset root folder (holding meta/ and data/)")
    _file(p, "output", "output .hdf5 (a new file, unless --force)")
    p.add_argument("--force", action="store_true", help="overwrite OUTPUT if it exists")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_import_lerobot)
