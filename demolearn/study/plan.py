"""Expanding a study into runs, each named by the hash of what determines its result.

A run's id is the sha256 of canonical JSON of

    {"config": RunConfig.to_json() without out_dir and dataset, "dataset": <dataset fingerprint>}

where the dataset is the one the run trains on: its entry's file or recipe, or the file a
`dataset` override (`[overrides]`, a variant, `--set dataset=...`) names instead.

(first 16 hex digits, 64 bits: a collision among a study's thousands of runs has odds ~1e-12).
Every config value enters it, including ones that do not change the numbers in principle
(`train.num_threads`, `eval.workers`): leaving them out would need a list kept in step with
the config by hand, and a rerun with other values is cheap next to a wrong skip. The run folder
and the dataset's path do not enter it, so moving a database (and its cached datasets) keeps
every result, and the same run asked for by two studies is trained once.
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from demolearn.algos.presets import ObsSpace
from demolearn.errors import DemolearnError
from demolearn.study.datasets import DatasetRef, dataset_ref, file_fingerprint, sha256_json
from demolearn.study.spec import StudySpec, Variant
from demolearn.train.config import RunConfig, resolve_config

STUDY_DEFAULTS: tuple[tuple[str, str], ...] = (("train.num_threads", "1"),)
"""Settings of every study run unless the spec or `--set` says otherwise: one torch thread per
run, so the executor packs one run per core. Networks of this size scale poorly across threads,
and a two-thread run on a busy machine loses far more than two one-thread runs do: a thread
descheduled by any other process stalls its partner at every barrier (measured on BC, Lift PH:
see benchmarks/RESULTS.md, "What a study costs on Ray (issue 12)")."""


@dataclass(frozen=True)
class RunLabels:
    """Where a run sits in its study's tables."""

    algo: str
    task: str
    dataset: str
    """Dataset type (`ph`, `mh`, `mg`, `paired`)."""
    subset: str
    """Filter key trained on ("" for the whole file)."""
    obs_space: str
    variant: str
    grid: str
    """The grid point as `key=value,key=value` ("" without a grid)."""
    seed: int

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def describe(self) -> str:
        parts = [self.algo, self.task, self.dataset + (f"/{self.subset}" if self.subset else ""), self.obs_space]
        if self.variant != "default":
            parts.append(self.variant)
        if self.grid:
            parts.append(self.grid)
        return " ".join(parts) + f" seed {self.seed}"


@dataclass(frozen=True)
class PlannedRun:
    """One run of a study: its id, labels, full config and dataset."""

    run_id: str
    labels: RunLabels
    config: RunConfig
    dataset: DatasetRef


def config_hash(config_json: dict[str, Any], dataset_fingerprint: str) -> str:
    """The run id of a config's JSON: stable across processes and machines (canonical JSON + sha256)."""
    data = {k: v for k, v in config_json.items() if k not in ("out_dir", "dataset")}
    return sha256_json({"config": data, "dataset": dataset_fingerprint})[:16]


def run_hash(config: RunConfig, dataset_fingerprint: str) -> str:
    """The run id of a config on a dataset."""
    return config_hash(config.to_json(), dataset_fingerprint)


def subset_overrides(subset: str) -> list[tuple[str, str]]:
    """Train on a filter key's own train split and validate on its valid split (robomimic's names)."""
    if not subset:
        return []
    return [("train.filter_key", f"{subset}_train"), ("train.valid_filter_key", f"{subset}_valid")]


def _excluded(labels: RunLabels, rules: tuple[dict[str, str], ...]) -> bool:
    values = {k: str(v) for k, v in labels.as_dict().items()}
    return any(all(values.get(k) == v for k, v in rule.items()) for rule in rules)


def _overridden(ref: DatasetRef, dataset: str, labels: RunLabels) -> DatasetRef:
    """The run's dataset: `ref`, or the file a `dataset` override names instead (fingerprinted by
    its bytes, so the override enters the run hash as any dataset does)."""
    if Path(dataset) == ref.path:
        return ref
    path = Path(dataset)
    if not path.is_file():
        raise DemolearnError(
            f"run {labels.describe()}: the dataset override names no file",
            "fix the override's path, or drop it",
            path=path,
            key="dataset",
        )
    return DatasetRef(path, file_fingerprint(path), ref.task, ref.type)


def _applies(variant: Variant, obs_space: ObsSpace) -> bool:
    if variant.obs_spaces and obs_space not in variant.obs_spaces:
        return False
    return not (obs_space is ObsSpace.LOW_DIM and variant.obs_variant.image_only)


def expand(spec: StudySpec, *, cache_dir: Path, runs_dir: Path) -> list[PlannedRun]:
    """Every run of a study, in a fixed order (datasets, subsets, obs, variants, algos, grid, seeds)."""
    grid_keys = list(spec.grid)
    points = list(itertools.product(*(spec.grid[k] for k in grid_keys)))
    runs: list[PlannedRun] = []
    seen: dict[str, RunLabels] = {}
    for entry in spec.datasets:
        for obs_space in spec.obs_spaces:
            ref = dataset_ref(entry, obs_space, cache_dir)
            for subset, variant, algo, point, seed in itertools.product(
                entry.subsets, spec.variants, spec.algos, points, spec.seeds
            ):
                if not _applies(variant, obs_space):
                    continue
                grid_label = ",".join(f"{k}={v}" for k, v in zip(grid_keys, point, strict=True))
                labels = RunLabels(
                    algo=algo,
                    task=ref.task,
                    dataset=ref.type.value,
                    subset=subset,
                    obs_space=obs_space.value,
                    variant=variant.name,
                    grid=grid_label,
                    seed=seed,
                )
                if _excluded(labels, spec.exclude):
                    continue
                overrides = (
                    list(STUDY_DEFAULTS)
                    + subset_overrides(subset)
                    + list(variant.set.items())
                    + list(zip(grid_keys, point, strict=True))
                    + list(spec.overrides.items())
                )
                try:
                    cfg = resolve_config(
                        algo=algo,
                        dataset=str(ref.path),
                        seed=seed,
                        preset=ref.type,
                        obs_space=obs_space,
                        profile=spec.profile,
                        task=ref.task,
                        obs_variant=variant.obs_variant,
                        overrides=overrides,
                    )
                except DemolearnError as exc:
                    raise DemolearnError(
                        f"run {labels.describe()}: {exc}", "fix the study's overrides or exclude the combination"
                    ) from exc
                run_ref = _overridden(ref, cfg.dataset, labels)
                run_id = run_hash(cfg, run_ref.fingerprint)
                if run_id in seen:
                    raise DemolearnError(
                        f"runs '{seen[run_id].describe()}' and '{labels.describe()}' have the same config",
                        "remove the duplicate variant or grid value",
                    )
                seen[run_id] = labels
                cfg = dataclasses.replace(cfg, out_dir=str(Path(runs_dir) / run_id))
                runs.append(PlannedRun(run_id, labels, cfg, run_ref))
    if not runs:
        raise DemolearnError(f"study '{spec.name}' expands to no runs", "check its exclude rules and variants")
    return runs
