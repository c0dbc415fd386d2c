"""Generate a dataset: jobs from a recipe, run by worker processes, written in index order.

Each demo `i` is made from its own seed (derived from the run seed and `i`), so a dataset is
reproducible from its seed whatever the number of workers. Failed attempts are retried with the
next attempt seed; only demos that show what was asked (usually: success) are kept. An attempt
whose simulation becomes unstable (`SimulationError`) is a failed attempt, logged as a warning.
The file is written to a temp sibling and renamed at the end, so an interrupted run leaves
nothing half-written; a worker that dies or hangs stops the run with a `WorkerError`.
"""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from demolearn.data.hdf5_io import DatasetWriter, compute_dones
from demolearn.demos.mg import MG_TASKS
from demolearn.demos.profiles import profile_for
from demolearn.demos.rollout import Episode
from demolearn.envs.robosuite_env import SimulationError, stored_obs_keys
from demolearn.envs.workers import ordered_map
from demolearn.errors import DemolearnError
from demolearn.progress import progress

log = logging.getLogger(__name__)

MAX_ATTEMPTS = 20
"""Attempts per demo before generation gives up on it."""

DEMO_TIMEOUT_S = 1800.0
"""Seconds a worker may take over one demo (all its attempts) before it counts as hung."""


@dataclass(frozen=True)
class DemoJob:
    """One demo to make."""

    index: int
    operator_id: str
    variant: str = "success"
    partner_id: str | None = None
    """Second operator (two-arm tasks)."""
    init_seed: int | None = None
    """Seed of the initial state (paired demos share one); default: the demo's own seed."""
    fixed_length: int | None = None
    """Record exactly this many steps (MG rollouts)."""
    skill: float = 1.0
    """Skill of the MG checkpoint that makes this rollout (`demos.mg`); 1.0 otherwise."""
    checkpoint: int | None = None
    """Index of the MG checkpoint in its task's saving order (`demos.mg.MG_TASKS`); None: not MG."""


def demo_seed(seed: int, index: int, attempt: int) -> int:
    return int(np.random.SeedSequence([seed, index, attempt]).generate_state(1)[0])


_ENV: Any = None


def _init_worker(env_args: dict[str, Any], torch_in_process: bool = False) -> None:
    """Build this process's env. A worker process never imports torch (generation runs no
    network); run in the caller's process (`workers=1`), torch may come later."""
    global _ENV
    from demolearn.envs.robosuite_env import RobosuiteEnv

    _ENV = RobosuiteEnv(env_args, torch_in_process=torch_in_process)


def renders(env_args: dict[str, Any]) -> bool:
    """Whether an env built from `env_args` creates an offscreen GL context (cameras)."""
    kwargs = env_args.get("env_kwargs", {})
    return bool(kwargs.get("has_offscreen_renderer") or kwargs.get("use_camera_obs"))


def start_method(env_args: dict[str, Any]) -> str:
    """`fork` where it is safe, else `spawn`.

    A spawned worker starts a fresh interpreter and imports robosuite and the demonstrators
    again before its first demo (~2 s of CPU on this machine, per worker). A forked one has
    them already. Forking is safe here only when the parent holds neither a GL context (each
    renderer needs its own: cameras keep `spawn`) nor torch, whose intra-op thread pool may hold
    locks that a forked child would wait on forever; `demolearn generate` imports neither.
    (A Python thread such as tqdm's monitor is harmless: the child runs only the pool's worker
    loop and leaves through `os._exit`.)
    """
    if renders(env_args) or "torch" in sys.modules:
        return "spawn"
    return "fork"


@dataclass(frozen=True)
class JobResult:
    job: DemoJob
    episode: Episode | None
    """The kept demo; None when no attempt showed what was asked."""
    attempts: int
    unstable: tuple[str, ...] = ()
    """One line per attempt whose simulation became unstable."""


def _run_job(args: tuple[DemoJob, str, int, int]) -> JobResult:
    job, task, seed, max_steps = args
    from demolearn.demos.rollout import record_episode
    from demolearn.demos.scripted.base import get_demonstrator

    cls = get_demonstrator(task)
    policy = MG_TASKS[task].checkpoint(job.checkpoint) if job.checkpoint is not None else None
    profile = policy.profile if policy is not None else profile_for(job.operator_id, task)
    unstable: list[str] = []
    for attempt in range(MAX_ATTEMPTS):
        s = demo_seed(seed, job.index, attempt)
        _ENV.seed(job.init_seed if job.init_seed is not None else s)
        rng = np.random.default_rng(s)
        kwargs = {}
        if job.partner_id is not None:
            kwargs["partner"] = profile_for(job.partner_id, task)
        try:
            ep = record_episode(
                _ENV,
                cls,
                profile,
                rng,
                max_steps=max_steps,
                variant=job.variant,
                fixed_length=job.fixed_length,
                demo_kwargs=kwargs,
                checkpoint=policy,
            )
        except SimulationError as exc:
            unstable.append(f"attempt {attempt + 1}: {exc}")
            continue
        if job.fixed_length is not None or ep.achieved:
            return JobResult(job, ep, attempt + 1, tuple(unstable))
    return JobResult(job, None, MAX_ATTEMPTS, tuple(unstable))


def run_jobs(
    jobs: list[DemoJob],
    *,
    task: str,
    env_args: dict[str, Any],
    seed: int,
    max_steps: int,
    workers: int,
    timeout_s: float = DEMO_TIMEOUT_S,
) -> Iterator[JobResult]:
    """Yield each job's result in job order; a worker that dies or hangs (`timeout_s` for one
    demo) raises `WorkerError`."""
    payload = [(j, task, seed, max_steps) for j in jobs]
    if workers <= 1:
        _init_worker(env_args, torch_in_process=True)
        for item in payload:
            yield _run_job(item)
        return
    yield from ordered_map(
        _run_job,
        payload,
        workers=workers,
        start_method=start_method(env_args),
        initializer=_init_worker,
        initargs=(env_args,),
        timeout_s=timeout_s,
        name="generation",
        label=lambda item: f"making demo {item[0].index}",
    )


def write_episode(writer: DatasetWriter, ep: Episode, job: DemoJob, keys: tuple[str, ...]) -> str:
    rewards = ep.success_flags.astype(np.float64)
    attrs: dict[str, Any] = {
        "operator_id": ep.operator_id,
        "tier": ep.tier,
        "variant": ep.variant,
        "success": bool(ep.success),
    }
    if job.partner_id is not None:
        attrs["partner_id"] = job.partner_id
    if job.checkpoint is not None:
        attrs["skill"] = job.skill
        attrs["checkpoint"] = job.checkpoint
    return writer.add(
        actions=ep.actions,
        states=ep.states,
        obs={k: ep.obs[k] for k in keys},
        next_obs={k: ep.next_obs[k] for k in keys},
        rewards=rewards,
        dones=compute_dones(ep.success_flags, 2),
        model_xml=ep.model_xml,
        attrs=attrs,
        extra=ep.extra,
    )


def generate(
    *,
    task: str,
    jobs: list[DemoJob],
    out: Path,
    env_args: dict[str, Any],
    seed: int,
    max_steps: int,
    workers: int,
    attrs: dict[str, Any],
    show_progress: bool = True,
    timeout_s: float = DEMO_TIMEOUT_S,
) -> tuple[DatasetWriter, list[tuple[DemoJob, str]], dict[str, Any]]:
    """Run all jobs and write the demos; returns the open writer (masks still to set) and stats."""
    writer = DatasetWriter(out, env_args, attrs=attrs)
    written: list[tuple[DemoJob, str]] = []
    attempts = unstable = 0
    by_operator: dict[str, dict[str, int]] = {}
    keys: tuple[str, ...] | None = None
    t0 = time.perf_counter()
    first_demo_s: float | None = None
    bar = progress(total=len(jobs), desc=f"generate {task}", enabled=show_progress)
    try:
        for res in run_jobs(
            jobs, task=task, env_args=env_args, seed=seed, max_steps=max_steps, workers=workers, timeout_s=timeout_s
        ):
            job, ep, n = res.job, res.episode, res.attempts
            for line in res.unstable:
                log.warning(
                    "demo %d (%s): unstable simulation, retried with the next seed: %s",
                    job.index,
                    job.operator_id,
                    line,
                )
            unstable += len(res.unstable)
            attempts += n
            op = by_operator.setdefault(job.operator_id, {"attempts": 0, "kept": 0})
            op["attempts"] += n
            op["kept"] += ep is not None
            if ep is None:
                why = f", {len(res.unstable)} of them unstable" if res.unstable else ""
                raise DemolearnError(
                    f"demo {job.index} ({job.operator_id}, {job.variant}) failed {MAX_ATTEMPTS} attempts{why}",
                    "check the demonstrator for this task",
                    path=out,
                )
            keys = keys or stored_obs_keys(ep.obs)
            written.append((job, write_episode(writer, ep, job, keys)))
            first_demo_s = first_demo_s if first_demo_s is not None else time.perf_counter() - t0
            bar.update(1)
            bar.set_postfix(kept=f"{len(written)}/{attempts}")
    except BaseException:
        bar.close()
        writer.abort()
        raise
    bar.close()
    return (
        writer,
        written,
        {
            "attempts": attempts,
            "kept": len(written),
            "by_operator": by_operator,
            "unstable_attempts": unstable,
            "first_demo_s": first_demo_s,
        },
    )
