"""`demolearn study list | show | run | status | table` and `demolearn report`."""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from enum import Enum
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from demolearn.configs import parse_overrides, positive_int
from demolearn.envs.tasks import DatasetType
from demolearn.errors import DemolearnError
from demolearn.study.executor import ExecutorKind, make_executor
from demolearn.study.spec import Criterion, ScaleOptions, StudySpec, load_spec, scale_spec
from demolearn.train.config import ObsSpace, Profile

if TYPE_CHECKING:
    from demolearn.study.cost import RunCost


@contextmanager
def db_errors(path: Path) -> Iterator[None]:
    """`study.store.db_errors`, imported when a command runs: the store's imports reach the
    simulator (study plans, recipes), which `demolearn`'s start-up and `train` do not need."""
    from demolearn.study.schema import db_errors as store_errors

    with store_errors(path):
        yield


def _csv(text: str | None) -> tuple[str, ...]:
    return tuple(v.strip() for v in (text or "").split(",") if v.strip())


E = TypeVar("E", bound=Enum)


def _enums(text: str | None, enum: type[E], flag: str) -> tuple[E, ...]:
    try:
        return tuple(enum(v) for v in _csv(text))
    except ValueError:
        raise DemolearnError(f"{flag} {text}", f"use values among {[e.value for e in enum]}") from None


def resolve_spec(args: argparse.Namespace) -> StudySpec:
    """A built-in name or a TOML path, scaled by the command-line flags."""
    from demolearn.study.builtin import BUILTINS, builtin_spec

    name = args.spec
    looks_like_file = name.endswith(".toml") or Path(name).exists()
    spec = load_spec(Path(name)) if looks_like_file or name not in BUILTINS and "/" in name else builtin_spec(name)
    opts = ScaleOptions(
        tasks=_csv(args.tasks),
        datasets=_enums(args.datasets, DatasetType, "--datasets"),
        algos=_csv(args.algos),
        obs_spaces=_enums(args.obs, ObsSpace, "--obs"),
        seeds=args.seeds,
        profile=Profile(args.profile) if args.profile else None,
        num_demos=args.num_demos,
        overrides=tuple(parse_overrides(args.set)),
    )
    return scale_spec(spec, opts)


def _add_scale_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", help="built-in study name (demolearn study list) or a study .toml")
    p.add_argument("--tasks", help="keep these tasks, e.g. lift,can")
    p.add_argument("--datasets", help="keep these dataset types, e.g. ph,mh,mg")
    p.add_argument("--algos", help="use these algorithms, e.g. bc,bc_rnn")
    p.add_argument("--obs", help="use these observation spaces: low_dim,image")
    p.add_argument("--seeds", type=positive_int, default=None, help="seeds 0..N-1")
    p.add_argument(
        "--profile",
        choices=[p.value for p in Profile],
        default=None,
        help="quick, paper or converge (the paper's schedule, each run stopped when done)",
    )
    p.add_argument("--num-demos", type=positive_int, default=None, help="size of every generated dataset")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config value")


def cmd_list(args: argparse.Namespace) -> int:
    from demolearn.study.builtin import BUILTINS

    for name, make in BUILTINS.items():
        print(f"{name:15s} {make().description}")
    return 0


def _estimate(
    runs: list[Any], args: argparse.Namespace, workers: int | None, *, retry_failed: bool = False
) -> tuple[list[RunCost], list[str]]:
    """(each run's cost, the summary lines) from the rates of --db and every --rates DB."""
    from demolearn.study.cost import measure_rates, plan_costs, summary_lines

    rates = measure_rates([Path(p) for p in args.rates], own=Path(args.db))
    costs = plan_costs(runs, rates, Path(args.db), retry_failed=retry_failed)
    return costs, summary_lines(costs, rates, workers)


def cmd_show(args: argparse.Namespace) -> int:
    from demolearn.study.cost import cost_cell, default_workers
    from demolearn.study.runner import plan_for_db

    spec = resolve_spec(args)
    runs = plan_for_db(spec, Path(args.db))
    with db_errors(Path(args.db)):
        costs, summary = _estimate(runs, args, args.max_parallel or default_workers(runs))
    print(f"study {spec.name}: {len(runs)} runs, profile {spec.profile.value}, seeds {list(spec.seeds)}")
    for ref in {r.dataset.path: r.dataset for r in runs}.values():
        state = "cached" if ref.exists else "to generate"
        source = "file"
        if ref.recipe:
            r = ref.recipe
            source = f"recipe {r.recipe.value} x{r.num_demos} seed {r.seed}" + (
                f", cameras {','.join(r.cameras)}" if r.cameras else ""
            )
        print(f"  dataset {ref.task} {ref.type.value}: {ref.path} ({source}, {state})")
    print(f"  {'run':16s}  {'labels':60s} {'expected':>20s}  schedule")
    for run, cost in zip(runs, costs, strict=True):
        t = run.config.train
        length = (
            f"{t.min_epochs}-{t.num_epochs} x {t.steps_per_epoch} steps (stops when done)"
            if t.patience
            else f"{t.num_epochs} x {t.steps_per_epoch} steps"
        )
        print(f"  {run.run_id}  {run.labels.describe():60s} {cost_cell(cost):>20s}  {length}")
    print("\n".join(summary))
    _warn_images_without_gpu(runs)
    return 0


def _warn_images_without_gpu(runs: list[Any]) -> None:
    """Say plainly when image runs are planned on a machine with no GPU (hours each on a CPU)."""
    image = [r for r in runs if r.config.obs.rgb and r.config.train.device == "cpu"]
    if not image:
        return
    import torch

    if not torch.cuda.is_available():
        print(
            f"note: {len(image)} of these runs train on images, on this machine's CPU (no GPU here): "
            "each takes hours; `--obs low_dim` plans the low-dim runs only",
            file=sys.stderr,
        )


def parse_only(items: list[str]) -> dict[str, frozenset[str]]:
    """`--only algo=bc,bc_rnn --only seed=0` -> {"algo": {"bc", "bc_rnn"}, "seed": {"0"}}."""
    from demolearn.study.spec import LABEL_KEYS

    only: dict[str, frozenset[str]] = {}
    for item in items:
        key, sep, values = item.partition("=")
        key = key.strip()
        if not sep or not values.strip():
            raise DemolearnError(f"--only {item!r} is not LABEL=V1,V2", "e.g. --only algo=bc,bc_rnn --only seed=0")
        if key not in LABEL_KEYS:
            raise DemolearnError(f"--only names '{key}'", f"use one of the labels {list(LABEL_KEYS)}")
        only[key] = only.get(key, frozenset()) | {v.strip() for v in values.split(",") if v.strip()}
    return only


def cmd_run(args: argparse.Namespace) -> int:
    from demolearn.study.runner import plan_for_db, run_study

    spec = resolve_spec(args)
    kind = ExecutorKind(args.executor)
    if args.address is not None and kind is not ExecutorKind.RAY:
        raise DemolearnError(f"--address {args.address} with --executor {kind}", "--address needs --executor ray")
    # Ray schedules by each run's declared CPUs / GPUs, so it needs no cap; the local pools do.
    cap = (
        args.max_parallel
        if args.max_parallel is not None or kind is ExecutorKind.RAY
        else (1 if kind is ExecutorKind.INLINE else os.cpu_count() or 1)
    )
    with db_errors(Path(args.db)):
        runs = plan_for_db(spec, Path(args.db))
        _print_estimate(runs, args, cap)
    _warn_images_without_gpu(runs)
    with db_errors(Path(args.db)):
        report = run_study(
            spec,
            Path(args.db),
            max_parallel=cap,
            retry_failed=args.retry_failed,
            show_progress=not args.quiet,
            only=parse_only(args.only),
            executor=lambda: make_executor(cap or 1, kind, address=args.address),
        )
    return 1 if report.failed or report.skipped_failed else 0


RUN_LINES = 30
"""Runs `study run` lists with their expected times before it starts (`study show` lists all)."""


def _print_estimate(runs: list[Any], args: argparse.Namespace, cap: int | None) -> None:
    """The expected time of the runs `study run` trains now, printed once before it starts."""
    from demolearn.study.cost import TO_TRAIN, cost_cell, default_workers
    from demolearn.study.runner import selected

    only = parse_only(args.only)
    runs = [r for r in runs if selected(r, only)]
    workers = cap if cap is not None else (None if args.address else default_workers(runs))
    costs, summary = _estimate(runs, args, workers, retry_failed=args.retry_failed)
    todo = [(r, c) for r, c in zip(runs, costs, strict=True) if c.state in TO_TRAIN or c.state == "no rate"]
    for run, cost in todo[:RUN_LINES]:
        print(f"  {run.run_id}  {run.labels.describe():60s} {cost_cell(cost):>20s}")
    if len(todo) > RUN_LINES:
        print(f"  ... and {len(todo) - RUN_LINES} more (`demolearn study show` lists every run)")
    if workers is None:
        summary[0] += " (the wall time depends on the Ray cluster's size)"
    print("\n".join(summary), flush=True)


def cmd_lessons(args: argparse.Namespace) -> int:
    from demolearn.study.lessons import lessons, render_markdown
    from demolearn.study.store import ResultStore

    with db_errors(Path(args.db)), ResultStore(Path(args.db), readonly=True) as store:
        print(render_markdown(lessons(store)), end="")
    return 0


def cmd_dump(args: argparse.Namespace) -> int:
    from demolearn.study.dump import dump_sql

    n = dump_sql(Path(args.db), Path(args.out), force=args.force)
    print(f"dumped {args.db} -> {args.out} ({n} statements)")
    return 0


def cmd_restore(args: argparse.Namespace) -> int:
    from demolearn.study.dump import restore_sql

    restore_sql(Path(args.sql), Path(args.db))
    print(f"restored {args.sql} -> {args.db}")
    return 0


def _fmt_s(seconds: float | None) -> str:
    return "-" if seconds is None else f"{seconds:.0f}s"


def _other_code(version: str | None, commit: str | None) -> str:
    """'' for a run trained by this code (or by code unknown), else what trained it."""
    from demolearn.study.worker import code_identity

    if version is None and commit is None:
        return ""
    here = code_identity()
    if (version, commit) == here:
        return ""
    return f"trained by demolearn {version} at {commit or '?'}, this is {here[0]} at {here[1] or '?'}"


def cmd_status(args: argparse.Namespace) -> int:
    from demolearn.study.status import RunStatus
    from demolearn.study.store import ResultStore

    with db_errors(Path(args.db)), ResultStore(Path(args.db), readonly=True) as store:
        name = store.resolve_study(args.study)
        rows = store.runs(name)
    counts: dict[RunStatus, int] = {}
    other = 0
    width = max([22, *(len(r.node or "") for r in rows)])  # a Ray node id must show whole: it names the node
    print(f"{'run':16s}  {'status':7s} {'node':{width}s} {'tries':>5s} {'wall':>7s} {'best':>6s}  run")
    for r in rows:
        counts[r.status] = counts.get(r.status, 0) + 1
        best = "-" if r.best_success_rate is None else f"{100 * r.best_success_rate:.1f}"
        line = (
            f"{r.run_id:16s}  {r.status:7s} {(r.node or '-'):{width}s} {r.attempts:5d} {_fmt_s(r.wall_s):>7s} "
            f"{best:>6s}  {r.labels.describe()}"
        )
        code = _other_code(r.version, r.commit)
        other += bool(code)
        print(line + (f"  ({r.error})" if r.error else "") + (f"  [{code}]" if code else ""))
    print(
        f"study {name}: "
        + ", ".join(f"{counts.get(s, 0)} {s}" for s in RunStatus)
        + (f"; {other} trained by another demolearn version or commit (marked [...])" if other else "")
    )
    return 0


def cmd_compute(args: argparse.Namespace) -> int:
    from demolearn.study.compute import render_compute, spent_compute

    groups, running = spent_compute(Path(args.db), args.study)
    what = f"study {args.study} in {args.db}" if args.study else f"every study of {args.db}"
    print(render_compute(groups, running, what), end="")
    return 0


def cmd_table(args: argparse.Namespace) -> int:
    from demolearn.study.paper import paper_for_table
    from demolearn.study.store import ResultStore
    from demolearn.study.table import build_table, render

    with db_errors(Path(args.db)), ResultStore(Path(args.db), readonly=True) as store:
        name = store.resolve_study(args.study)
        if args.criterion:
            criteria = _enums(args.criterion, Criterion, "--criterion")
        else:
            criteria = _enums(
                ",".join(map(str, store.study_spec(name).get("criteria", ["best"]))), Criterion, "the study's criteria"
            )
        labels = [r.labels for r in store.runs(name)]
        values = {c: store.criterion_values(name, c) for c in criteria}
    table = build_table(labels, values)
    print(render(table, args.format, paper=paper_for_table if args.with_paper else None), end="")
    return 0


def _add_run_parser(ssub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    run = ssub.add_parser("run", help="train a study's runs not yet done (resumable)")
    _add_scale_flags(run)
    run.add_argument("--db", required=True, help="results database (SQLite); datasets/ and runs/ go next to it")
    run.add_argument(
        "--executor",
        choices=[k.value for k in ExecutorKind],
        default=ExecutorKind.RAY.value,
        help="ray (default: a local Ray, or the cluster at --address), process (spawned "
        "processes) or inline (this process, one run at a time: for debugging)",
    )
    run.add_argument(
        "--address",
        default=None,
        metavar="auto|HOST:PORT",
        help="join this Ray cluster instead of starting a local Ray",
    )
    run.add_argument(
        "--max-parallel",
        type=positive_int,
        default=None,
        help="at most K runs handed out at once (default: Ray packs runs by their CPUs/GPUs; "
        "process: one per CPU; inline: 1)",
    )
    run.add_argument("--retry-failed", action="store_true", help="rerun runs recorded as failed")
    run.add_argument(
        "--only",
        action="append",
        default=[],
        metavar="LABEL=V1,V2",
        help="train only the runs with these labels now (repeatable, e.g. --only algo=bc "
        "--only seed=0); the study stays registered whole and a later call trains the rest",
    )
    run.add_argument("--quiet", action="store_true", help="no progress bars")
    run.set_defaults(func=cmd_run)
    return run


def add_study_command(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("study", help="the paper's studies: expand, run, resume, tabulate")
    ssub = p.add_subparsers(dest="study_command", required=True)
    ssub.add_parser("list", help="the built-in studies").set_defaults(func=cmd_list)

    show = ssub.add_parser("show", help="print a study's expanded runs without running anything")
    _add_scale_flags(show)
    show.add_argument("--db", default="study.sqlite", help="where datasets / runs would go (default ./study.sqlite)")
    show.add_argument(
        "--max-parallel",
        type=positive_int,
        default=None,
        help="runs at once, for the wall-time estimate (default: this machine's CPUs / train.num_threads)",
    )
    show.set_defaults(func=cmd_show)

    run = _add_run_parser(ssub)
    for planner in (show, run):
        planner.add_argument(
            "--rates",
            action="append",
            default=[],
            metavar="DB",
            help="time the runs with the rates measured in this study database's done runs too "
            "(repeatable; --db's own done runs always count)",
        )

    status = ssub.add_parser("status", help="per-run state, node, wall time, best success")
    status.add_argument("db")
    status.add_argument("--study", default=None, help="study name (default: the database's only one)")
    status.set_defaults(func=cmd_status)

    compute = ssub.add_parser("compute", help="run-hours per algorithm and task, train vs rollouts (a markdown table)")
    compute.add_argument("--db", required=True, help="results database of `demolearn study run`")
    compute.add_argument("study", nargs="?", default=None, help="one study (default: every run of the database)")
    compute.set_defaults(func=cmd_compute)

    dump = ssub.add_parser("dump", help="write a study database as SQL text (to keep or commit; `restore` reads it)")
    dump.add_argument("db")
    dump.add_argument("out", help="SQL file to write (a new file, unless --force; never the database itself)")
    dump.add_argument("--force", action="store_true", help="replace OUT if it exists")
    dump.set_defaults(func=cmd_dump)

    restore = ssub.add_parser("restore", help="rebuild a study database from `dump`'s SQL text (a new file)")
    restore.add_argument("sql")
    restore.add_argument("db", help="database to create; `study run --db` then resumes it")
    restore.set_defaults(func=cmd_restore)

    les = ssub.add_parser("lessons", help="the paper's lessons on this database: ours beside the paper's, verdicts")
    les.add_argument("db")
    les.set_defaults(func=cmd_lessons)

    table = ssub.add_parser("table", help="the paper's table layout: mean ± std over seeds")
    table.add_argument("db")
    table.add_argument("--study", default=None, help="study name (default: the database's only one)")
    table.add_argument(
        "--criterion", default=None, help="best, lowest_valid_loss, last, or a comma list (default: the study's)"
    )
    table.add_argument("--format", choices=["md", "csv", "latex"], default="md")
    table.add_argument("--with-paper", action="store_true", help="show the paper's number beside each cell")
    table.set_defaults(func=cmd_table)


def cmd_report(args: argparse.Namespace) -> int:
    from demolearn.fileio import check_output
    from demolearn.study.report import write_report

    if not math.isfinite(args.embed_videos_mb) or not 0 <= args.embed_videos_mb <= 1e6:
        raise DemolearnError(
            f"--embed-videos-mb {args.embed_videos_mb:g} is not a size",
            "give a size in MB (0 to 1e6), or 0 to link every video by path",
            key="--embed-videos-mb",
        )
    check_output(args.out, force=args.force, what="--out")
    with db_errors(Path(args.db)):
        path = write_report(
            Path(args.db), Path(args.out), args.study, video_budget=int(args.embed_videos_mb * 1024 * 1024)
        )
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB): open it in a browser, offline")
    return 0


def add_report_command(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="one self-contained HTML page: tables beside the paper's, curves, videos")
    p.add_argument("db", help="results database of `demolearn study run`")
    p.add_argument(
        "--out", default="report.html", help="HTML file to write (default ./report.html; a new file, unless --force)"
    )
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.add_argument("--study", default=None, help="study name (default: the database's only one)")
    p.add_argument(
        "--embed-videos-mb",
        type=float,
        default=32.0,
        help="embed rollout videos up to this many MB in all, link the rest by path (default 32; "
        "0: link every video, for a small page to commit or mail)",
    )
    p.set_defaults(func=cmd_report)
