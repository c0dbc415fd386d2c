"""`demolearn multiply`: a source file -> annotated sources -> attempts in workers -> one file.

Attempt `i` is seeded by the run seed and `i` only, attempts are taken in index order whatever
worker made them, and the run keeps the first `num_demos` successes: the file is the same for
any number of workers. It is written to a temp sibling, checked by the dataset validator and
renamed into place (`--keep-failed` likewise); the stats JSON beside it goes last.
"""

from __future__ import annotations

import copy
import json
import logging
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from demolearn.data.hdf5_io import DatasetWriter, compute_dones
from demolearn.demos.multiply.attempt import Attempt, AttemptRunner, AttemptSpec
from demolearn.demos.multiply.source import SourceDemo
from demolearn.errors import DemolearnError
from demolearn.progress import progress

log = logging.getLogger(__name__)

ATTEMPT_TIMEOUT_S = 600.0
"""Seconds a worker may take over one attempt before it counts as hung."""


@dataclass(frozen=True)
class MultiplyOptions:
    """What `demolearn multiply` is asked to do."""

    source: Path
    """The source robomimic-layout file (states and actions per demo)."""
    out: Path
    """The generated file (a new one, unless `force`)."""
    num_demos: int
    """Successful demos to generate."""
    filter_key: str | None = None
    """Use only the source demos of this filter key."""
    workers: int = 1
    """Worker processes making attempts."""
    seed: int = 0
    """Run seed: attempt `i` is seeded by (seed, i)."""
    keep_failed: Path | None = None
    """Also write the failed attempts to this file."""
    force: bool = False
    """Replace existing outputs."""
    init_scale: float = 1.0
    """Widen the scene's placement ranges this many times (`placement.WidenedPlacement`)."""
    boundaries: Path | None = None
    """JSON of per-demo subtask ends, used instead of the signals (`source.read_boundaries`)."""
    select_per_subtask: bool = False
    """Choose a source demo for every subtask (default: one per attempt, MimicGen's default)."""
    max_attempts: int | None = None
    """Stop after this many attempts (default 20 per demo asked)."""
    settle_steps: int = 20
    """Steps the last target is held, short of success, after the last segment (`AttemptSpec`)."""
    valid_fraction: float = 0.1
    """Share of the demos in the `valid` filter key."""
    show_progress: bool = True

    def __post_init__(self) -> None:
        for name, value, lo in (
            ("--num-demos", self.num_demos, 1),
            ("--workers", self.workers, 1),
            ("--max-attempts", self.max_attempts or 1, 1),
            ("--settle-steps", self.settle_steps, 0),
        ):
            if value < lo:
                raise DemolearnError(f"{name} {value}", f"use at least {lo}", key=name)
        if not self.init_scale > 0:
            raise DemolearnError(
                f"--init-scale {self.init_scale}", "use a positive scale (1: the task's ranges)", key="--init-scale"
            )
        if not 0.0 <= self.valid_fraction < 1.0:
            raise DemolearnError(f"valid fraction {self.valid_fraction}", "use a value in [0, 1)", key="valid_fraction")

    @property
    def attempt_limit(self) -> int:
        return self.max_attempts or 20 * self.num_demos

    @property
    def stats_path(self) -> Path:
        """The stats JSON beside the output: `OUT.stats.json` for `OUT.hdf5`."""
        return self.out.with_suffix(".stats.json")


_RUNNER: AttemptRunner | None = None


def worker_env_args(env_args: dict[str, Any]) -> dict[str, Any]:
    """The source's env, without an on-screen viewer (cameras stay as the source recorded them)."""
    args = copy.deepcopy(env_args)
    kw = args.setdefault("env_kwargs", {})
    kw.update(has_renderer=False, ignore_done=True)
    kw["has_offscreen_renderer"] = bool(kw.get("use_camera_obs"))
    return args


def _init_worker(
    env_args: dict[str, Any], spec: AttemptSpec, init_scale: float, torch_in_process: bool = False
) -> None:
    global _RUNNER
    from demolearn.demos.multiply.placement import WidenedPlacement
    from demolearn.envs.robosuite_env import RobosuiteEnv

    env = RobosuiteEnv(env_args, torch_in_process=torch_in_process)
    if init_scale != 1.0:
        WidenedPlacement(env.env, init_scale)
    _RUNNER = AttemptRunner(env, spec)


def _attempt(index: int) -> Attempt:
    assert _RUNNER is not None, "the worker was not initialized"
    return _RUNNER.run(index)


def run_attempts(
    env_args: dict[str, Any], spec: AttemptSpec, *, init_scale: float, workers: int, limit: int
) -> Iterator[Attempt]:
    """Attempts 0, 1, ... in index order (stop iterating to stop the workers)."""
    from demolearn.demos.generate import start_method
    from demolearn.envs.workers import ordered_map

    args = worker_env_args(env_args)
    if workers <= 1:
        _init_worker(args, spec, init_scale, torch_in_process=True)
        yield from (_attempt(i) for i in range(limit))
        return
    yield from ordered_map(
        _attempt,
        range(limit),
        workers=workers,
        start_method=start_method(args),
        initializer=_init_worker,
        initargs=(args, spec, init_scale),
        timeout_s=ATTEMPT_TIMEOUT_S,
        name="multiply",
        label=lambda i: f"generation attempt {i}",
    )


def write_attempt(writer: DatasetWriter, a: Attempt, sources: tuple[SourceDemo, ...], env_name: str) -> str:
    """Add one attempt's trajectory with its `datagen_info` and source demos (MimicGen's fields)."""
    assert a.actions is not None and a.states is not None and a.success_flags is not None and a.info is not None
    assert a.src_demo_inds is not None and a.src_demo_labels is not None
    attrs: dict[str, Any] = {
        "success": bool(a.success),
        "attempt": a.index,
        "operator_id": "multiply",
        "src_demos": json.dumps([sources[i].name for i in a.src_demo_inds]),
    }
    if a.failed_subtask is not None:
        attrs["failed_subtask"] = a.failed_subtask
    extra = {**a.info.arrays(), "src_demo_inds": a.src_demo_inds, "src_demo_labels": a.src_demo_labels}
    name = writer.add(
        actions=a.actions,
        states=a.states,
        obs=a.obs,
        next_obs=a.next_obs,
        rewards=a.success_flags.astype(np.float64),
        dones=compute_dones(a.success_flags, 2),
        model_xml=a.model_xml,
        attrs=attrs,
        extra=extra,
    )
    info = writer.data[name]["datagen_info"].attrs
    info["env_interface_name"] = f"demolearn_{env_name}"
    info["env_interface_type"] = "robosuite"
    return name


def split_masks(names: list[str], fraction: float, seed: int) -> dict[str, list[str]]:
    """robomimic's `train` / `valid` filter keys (`valid`: `fraction` of the demos, at least one of two or more)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 424242]))
    k = max(1, round(fraction * len(names))) if len(names) > 1 and fraction > 0 else 0
    valid = {names[i] for i in rng.choice(len(names), size=k, replace=False)} if k else set()
    masks = {"train": [n for n in names if n not in valid]}
    if valid:
        masks["valid"] = sorted(valid)
    return masks


@dataclass
class Tally:
    """Counts of a run, for the progress bar and the stats JSON."""

    attempts: int = 0
    successes: int = 0
    failures: Counter[str] | None = None
    unstable: int = 0
    reset_failures: int = 0

    def add(self, a: Attempt, subtask_names: list[str]) -> None:
        self.failures = self.failures if self.failures is not None else Counter()
        self.attempts += 1
        self.successes += a.success
        if not a.success:
            self.failures[subtask_names[a.failed_subtask or 0]] += 1
            self.unstable += a.why.startswith("unstable")
            self.reset_failures += a.why.startswith("reset")

    @property
    def rate(self) -> float:
        return self.successes / self.attempts if self.attempts else 0.0


def generate_demos(
    opts: MultiplyOptions,
    env_args: dict[str, Any],
    spec: AttemptSpec,
    writer: DatasetWriter,
    failed_writer: DatasetWriter | None,
) -> Tally:
    """Run attempts until `num_demos` succeed (or the attempt limit), writing them as they come."""
    tally, labels = Tally(failures=Counter()), subtask_labels(spec.task)
    bar = progress(total=opts.num_demos, desc=f"multiply {env_args['env_name']}", enabled=opts.show_progress)
    try:
        for a in run_attempts(
            env_args, spec, init_scale=opts.init_scale, workers=opts.workers, limit=opts.attempt_limit
        ):
            tally.add(a, labels)
            if a.why.startswith(("unstable", "reset")):
                log.warning("attempt %d: %s", a.index, a.why)
            if a.success:
                write_attempt(writer, a, spec.sources, env_args["env_name"])
                bar.update(1)
            elif failed_writer is not None and a.actions is not None:
                write_attempt(failed_writer, a, spec.sources, env_args["env_name"])
            bar.set_postfix(rate=f"{tally.rate:.0%}", kept=f"{tally.successes}/{tally.attempts}")
            if tally.successes >= opts.num_demos:
                break
    finally:
        bar.close()
    return tally


def _check_outputs(opts: MultiplyOptions) -> None:
    from demolearn.fileio import check_output

    check_output(opts.out, force=opts.force, what="--out")
    check_output(opts.stats_path, force=opts.force, what="stats file (beside --out)")
    if opts.keep_failed is not None:
        check_output(opts.keep_failed, force=opts.force, what="--keep-failed")
    paths = [opts.out.resolve(), opts.stats_path.resolve()] + ([opts.keep_failed.resolve()] if opts.keep_failed else [])
    if opts.source.resolve() in paths or len(set(paths)) < len(paths):
        raise DemolearnError(
            "the source, --out, its stats file and --keep-failed must be different files",
            "name a new --out",
            path=opts.out,
            key="--out",
        )


def _record(opts: MultiplyOptions, sources: Any, tally: Tally, wall_s: float) -> dict[str, Any]:
    """The run's stats (the JSON beside the output, and `data.attrs['multiply']` without `wall_s`)."""
    from demolearn.fileio import sha256_file

    return {
        "source": str(opts.source),
        "source_sha256": sha256_file(opts.source),
        "source_demos": [d.name for d in sources.demos],
        "left_out": sources.left_out,
        "num_demos": opts.num_demos,
        "attempts": tally.attempts,
        "successes": tally.successes,
        "success_rate": round(tally.rate, 4),
        "failures_per_subtask": dict(tally.failures or {}),
        "unstable_attempts": tally.unstable,
        "reset_failures": tally.reset_failures,
        "complete": tally.successes >= opts.num_demos,
        "seed": opts.seed,
        "workers": opts.workers,
        "init_scale": opts.init_scale,
        "select_per_subtask": opts.select_per_subtask,
        "settle_steps": opts.settle_steps,
        "boundaries": str(opts.boundaries) if opts.boundaries else None,
        "subtasks": subtask_labels(sources.task),
        "wall_s": round(wall_s, 1),
    }


def subtask_labels(task: Any) -> list[str]:
    """'1 grasp (square_nut)', '2 (square_peg)', ...: how the stats name each subtask."""
    return [
        f"{k + 1} {s.term_signal + ' ' if s.term_signal else ''}({s.object_ref or 'world'})"
        for k, s in enumerate(task.subtasks)
    ]


def _commit(writer: DatasetWriter, masks: dict[str, list[str]], record: dict[str, Any]) -> Path:
    from demolearn.data.validate import require_valid

    writer.data.attrs["multiply"] = json.dumps({k: v for k, v in record.items() if k != "wall_s"})
    for key, names in masks.items():
        writer.set_mask(key, names)
    return writer.commit(check=lambda tmp: require_valid(tmp, full=False))


def multiply(opts: MultiplyOptions) -> dict[str, Any]:
    """Generate `opts.num_demos` demos from `opts.source`; returns the stats (also written beside `opts.out`)."""
    from demolearn.demos.multiply.load import load_sources
    from demolearn.fileio import atomic_write_text

    _check_outputs(opts)
    t0 = time.perf_counter()
    sources = load_sources(
        opts.source, filter_key=opts.filter_key, boundaries=opts.boundaries, show_progress=opts.show_progress
    )
    spec = AttemptSpec(
        task=sources.task,
        sources=sources.demos,
        seed=opts.seed,
        obs_keys=sources.obs_keys,
        select_per_subtask=opts.select_per_subtask,
        keep_failed=opts.keep_failed is not None,
        settle_steps=opts.settle_steps,
    )
    attrs = {
        "task": sources.attrs.get("task", ""),
        "dataset_type": sources.attrs.get("dataset_type", "ph"),
        "seed": opts.seed,
        "generator": "demolearn multiply",
    }
    writer = DatasetWriter(opts.out, sources.env_args, attrs=attrs)
    failed = DatasetWriter(opts.keep_failed, sources.env_args, attrs=attrs) if opts.keep_failed else None
    try:
        tally = generate_demos(opts, sources.env_args, spec, writer, failed)
        if tally.successes == 0:
            raise DemolearnError(
                f"all {tally.attempts} attempts failed ({dict(tally.failures or {})} per subtask)",
                "check the source's subtask cuts (docs/multiply.md) or raise --max-attempts",
                path=opts.source,
            )
        record = _record(opts, sources, tally, time.perf_counter() - t0)
        _commit(writer, split_masks(writer.names, opts.valid_fraction, opts.seed), record)
        if failed is not None:
            record["kept_failed"] = len(failed.names)
            if failed.names:
                _commit(failed, {}, record)
            else:
                failed.abort()
    except BaseException:
        writer.abort()
        if failed is not None:
            failed.abort()
        raise
    record["wall_s"] = round(time.perf_counter() - t0, 1)
    atomic_write_text(opts.stats_path, json.dumps(record, indent=1) + "\n")
    return record
