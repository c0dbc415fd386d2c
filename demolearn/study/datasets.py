"""Datasets of a study: where each file is, and the fingerprint that enters the run hashes.

Two kinds of fingerprint, chosen so that a run's identity is known before any work is done:

- a **recipe** dataset (task, recipe, size, seed, cameras) is fingerprinted by the sha256 of that
  recipe. It is known before the file exists, so `study show` prints the run hashes of a study
  whose datasets take hours to generate, and the generated file is cached under
  `<cache dir>/datasets/<recipe hash>.hdf5`: a second study asking for the same recipe reuses it.
  (The bytes of a generated file are not a good identity anyway: HDF5 files carry timestamps.)
- a **user file** is fingerprinted by the sha256 of its bytes: moving or renaming it keeps its
  runs, editing it (e.g. `dataset filter`) gives new ones. Hashing streams at disk speed and is
  memoized per (path, size, mtime) within a process.

Image runs get a recipe with the task's cameras, low-dim runs one without, so a low-dim run's hash
does not depend on whether its study also has image runs.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from demolearn.algos.presets import ObsSpace
from demolearn.demos.mg import MG_MODEL_VERSION
from demolearn.demos.recipes import Recipe, default_num_demos
from demolearn.envs.tasks import DatasetType, get_task
from demolearn.errors import DemolearnError
from demolearn.fileio import atomic_write_text, sha256_file
from demolearn.study.locks import hold
from demolearn.study.spec import DatasetEntry
from demolearn.train.observations import dataset_facts

RECIPE_VERSION = 2
"""Bump when the generators change what a recipe produces (invalidates cached files and run hashes).
2: the PH operator and the MG checkpoints close the gripper as soon as the grasp point is reached
(`OperatorProfile.settle_before_grasp`), no longer after a history-dependent rest."""


@dataclass(frozen=True)
class DatasetRecipe:
    """Everything `build_dataset` needs to make a dataset again."""

    task: str
    recipe: Recipe
    num_demos: int
    seed: int
    cameras: tuple[str, ...]
    image_size: int | None

    def to_json(self) -> dict[str, object]:
        data: dict[str, object] = {
            "version": RECIPE_VERSION,
            "task": self.task,
            "recipe": self.recipe.value,
            "num_demos": self.num_demos,
            "seed": self.seed,
            "cameras": list(self.cameras),
            "image_size": self.image_size,
        }
        if self.recipe is Recipe.MG:  # MG alone changed since version 1: PH / MH hashes stay valid
            data["mg_model"] = MG_MODEL_VERSION
        return data


@dataclass(frozen=True)
class DatasetRef:
    """A resolved dataset: its path (existing or to be generated) and its fingerprint."""

    path: Path
    fingerprint: str
    task: str
    type: DatasetType
    recipe: DatasetRecipe | None = None
    """Set for generated datasets (None: a user's file)."""

    @property
    def exists(self) -> bool:
        return self.path.is_file()


def sha256_json(data: object) -> str:
    """sha256 of canonical JSON (sorted keys, no spaces): the same in every process."""
    return hashlib.sha256(json.dumps(data, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def file_fingerprint(path: Path) -> str:
    """`sha256:<hex>` of a file's bytes."""
    return "sha256:" + sha256_file(path)


def dataset_ref(entry: DatasetEntry, obs_space: ObsSpace, cache_dir: Path) -> DatasetRef:
    """Where `entry`'s file is (or will be) for runs in `obs_space`, and its fingerprint."""
    if entry.path:
        path = Path(entry.path)
        if not path.is_file():
            raise DemolearnError(
                "dataset file not found", "fix the path or use a recipe (task + type)", path=path, key="datasets.path"
            )
        task = entry.task
        if not task:
            task = dataset_facts(path)[0] or ""
            if not task:
                raise DemolearnError(
                    "the file does not record its task", 'add task = "..." to the entry', path=path, key="datasets.task"
                )
        return _checked(DatasetRef(path, file_fingerprint(path), get_task(task).name, entry.type))
    if not entry.task:
        raise DemolearnError(
            "a dataset entry needs a path or a task", 'add task = "lift" (or path = ...)', key="datasets"
        )
    spec = get_task(entry.task)
    recipe = Recipe(entry.type.value)
    image = obs_space is ObsSpace.IMAGE
    r = DatasetRecipe(
        task=spec.name,
        recipe=recipe,
        num_demos=entry.num_demos or default_num_demos(spec.name, recipe),
        seed=entry.seed,
        cameras=spec.cameras if image else (),
        image_size=spec.image_size if image else None,
    )
    digest = sha256_json(r.to_json())
    return _checked(
        DatasetRef(
            Path(cache_dir) / "datasets" / f"{digest[:16]}.hdf5", f"recipe:{digest}", spec.name, entry.type, recipe=r
        )
    )


def _checked(ref: DatasetRef) -> DatasetRef:
    """`ref`, refused where the paper has no such dataset of its task (it gives it no rollout horizon)."""
    get_task(ref.task).horizon(ref.type)
    return ref


def ensure_dataset(
    ref: DatasetRef, *, workers: int = 1, show_progress: bool = True, on_wait: Callable[[str], None] | None = None
) -> Path:
    """The dataset's path, generating a recipe dataset first if it is not cached yet.

    `build_dataset` writes a temp file and renames it, so a driver killed mid-generation leaves
    no half file behind and the next run generates it again. Generation holds `<file>.lock`, and
    the file is looked for again once the lock is held: two drivers sharing the cache (two
    databases in one folder) generate it once, and a cached file is never replaced under the
    runs that train on it. `on_wait(holder)` is told when another process is generating it.
    """
    if ref.exists:
        return ref.path
    if ref.recipe is None:
        raise DemolearnError("dataset file not found", "restore it or change the spec", path=ref.path)
    from demolearn.demos.cli import build_dataset

    r = ref.recipe
    with hold(ref.path.with_name(ref.path.name + ".lock"), on_wait=on_wait):
        if ref.exists:  # made by the process that held the lock before us
            return ref.path
        build_dataset(
            task=r.task,
            recipe=r.recipe.value,
            num_demos=r.num_demos,
            out=ref.path,
            seed=r.seed,
            workers=workers,
            cameras=r.cameras,
            image_size=r.image_size,
            show_progress=show_progress,
        )
        atomic_write_text(ref.path.with_suffix(".json"), json.dumps(r.to_json(), indent=2))
    return ref.path
