"""`demolearn generate`: recipe -> jobs -> demos -> filter keys -> one atomically written file."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from demolearn.demos.generate import generate
from demolearn.demos.recipes import Recipe, make_jobs, make_masks
from demolearn.envs.tasks import get_task
from demolearn.errors import DemolearnError


def build_dataset(
    *,
    task: str,
    recipe: str = "ph",
    num_demos: int | None = None,
    out: Path,
    seed: int = 0,
    workers: int = 1,
    cameras: tuple[str, ...] = (),
    image_size: int | None = None,
    show_progress: bool = True,
    force: bool = False,
) -> tuple[Path, dict[str, Any]]:
    """Generate the recipe's demos into `out` (refused up front if it exists, unless `force`)."""
    from demolearn.envs.robosuite_env import make_env_args
    from demolearn.fileio import check_output

    check_output(out, force=force, what="--out")

    spec = get_task(task)
    try:
        rec = Recipe(recipe)
    except ValueError:
        raise DemolearnError(f"unknown recipe '{recipe}'", f"use one of {[r.value for r in Recipe]}") from None
    if workers < 1:
        raise DemolearnError(f"--workers {workers}", "use at least 1 worker")
    jobs = make_jobs(spec.name, rec, num_demos, seed)
    env_args = make_env_args(spec, cameras=cameras or None, image_size=image_size)
    dataset_type = {"paired": "ph"}.get(rec.value, rec.value)
    max_steps = spec.horizon(dataset_type) * 2
    t0 = time.time()
    writer, written, stats = generate(
        task=spec.name,
        jobs=jobs,
        out=Path(out),
        env_args=env_args,
        seed=seed,
        max_steps=max_steps,
        workers=workers,
        show_progress=show_progress,
        attrs={
            "task": spec.name,
            "dataset_type": rec.value,
            "seed": seed,
            "generator": "demolearn scripted demonstrators",
        },
    )
    try:
        # the demonstrators' success per operator: attempts that did not reach the goal are dropped
        writer.data.attrs["generation_stats"] = json.dumps(stats["by_operator"])
        for key, names in make_masks(written, rec, seed).items():
            writer.set_mask(key, names)
        path = writer.commit()
    except BaseException:
        writer.abort()
        raise
    stats["wall_s"] = time.time() - t0
    return path, stats
