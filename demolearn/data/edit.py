"""Filter keys and merging: `dataset split`, `dataset subset`, `dataset merge`.

Filter keys are added through `hdf5_io.write_masks` (a copy, renamed over the file), merged
files through `DatasetWriter` (a temp file, renamed into place): an input is never left
half-modified. Random picks are made per operator (demo attrs `operator_id`, `partner_id`)
when demos carry them, as robomimic's MH subsets are, so each operator keeps its share.
"""

from __future__ import annotations

import json
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from demolearn.data.hdf5_io import (
    DatasetWriter,
    as_text,
    compute_dones,
    demo_sort_key,
    list_demos,
    list_filter_keys,
    open_dataset,
    write_masks,
)
from demolearn.data.validate import OBS_GROUPS, STANDARD_DATASETS, Scan, require_valid
from demolearn.errors import DemolearnError
from demolearn.fileio import check_output
from demolearn.progress import progress


def operator_groups(f: h5py.File, names: Sequence[str]) -> dict[str, list[str]]:
    """Demo names by operator (or operator pair); one group when demos carry no operator attrs."""
    groups: dict[str, list[str]] = defaultdict(list)
    for name in names:
        attrs = f["data"][name].attrs
        key = "+".join(as_text(attrs[a]) for a in ("operator_id", "partner_id") if a in attrs) or "all"
        groups[key].append(name)
    return {k: sorted(v, key=demo_sort_key) for k, v in groups.items()}


def sample_per_group(
    groups: dict[str, list[str]], fraction: float, rng: np.random.Generator, *, keep_rest: bool = False
) -> list[str]:
    """`fraction` of each group, at random (at least one per non-empty group).

    With `keep_rest`, a group of one demo gives none, and no group gives all its demos, so the
    complement (e.g. the train split) keeps every operator.
    """
    picked: list[str] = []
    for key in sorted(groups):
        names = groups[key]
        k = round(fraction * len(names))
        k = max(k, 1) if names else 0
        if keep_rest:
            k = min(k, len(names) - 1)
        picked += [names[i] for i in rng.choice(len(names), size=k, replace=False)] if k > 0 else []
    if keep_rest and not picked and sum(len(v) for v in groups.values()) >= 2:
        largest = max(sorted(groups), key=lambda g: len(groups[g]))
        picked = [groups[largest][int(rng.integers(len(groups[largest])))]]
    return sorted(picked, key=demo_sort_key)


def _check_fraction(value: float, flag: str) -> None:
    if not 0.0 < value < 1.0:
        raise DemolearnError(f"{flag} {value} is not between 0 and 1", f"pass e.g. {flag} 0.1")


def _refuse_existing_keys(f: h5py.File, keys: Sequence[str], path: str | Path, force: bool) -> None:
    if force:
        return
    for key in keys:
        if key in list_filter_keys(f):
            raise DemolearnError(
                f"filter key '{key}' exists",
                "pass --force to replace it, or choose another name",
                path=path,
                key=f"mask/{key}",
            )


def split(
    path: str | Path, *, filter_key: str | None = None, ratio: float = 0.1, seed: int = 0, force: bool = False
) -> dict[str, list[str]]:
    """Write `<K>_train` / `<K>_valid` (or `train` / `valid`): `ratio` of each operator's demos validate.

    Existing keys of those names are an error unless `force`.
    """
    _check_fraction(ratio, "--ratio")
    prefix = f"{filter_key}_" if filter_key else ""
    with open_dataset(path) as f:
        names = list_demos(f, filter_key)
        _refuse_existing_keys(f, (f"{prefix}train", f"{prefix}valid"), path, force)
        if len(names) < 2:
            raise DemolearnError(
                f"has {len(names)} demo(s) under {filter_key or 'data/'}: cannot split",
                "split a filter key with at least 2 demos",
                path=path,
                key=f"mask/{filter_key}" if filter_key else "data",
            )
        groups = operator_groups(f, names)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 1717]))
    valid = set(sample_per_group(groups, ratio, rng, keep_rest=True))
    masks = {f"{prefix}train": [n for n in names if n not in valid], f"{prefix}valid": sorted(valid, key=demo_sort_key)}
    write_masks(path, masks)
    return masks


def subset(
    path: str | Path,
    *,
    fraction: float | None = None,
    tier: str | None = None,
    exclude: Sequence[str] | None = None,
    name: str | None = None,
    filter_key: str | None = None,
    seed: int = 0,
    force: bool = False,
) -> tuple[str, list[str]]:
    """Write a filter key: `fraction` of the demos (per operator), one operator tier, or all but `exclude`.

    An existing key of that name is an error unless `force`.
    """
    if sum(x is not None for x in (fraction, tier, exclude)) != 1:
        raise DemolearnError(
            "give exactly one of --fraction, --tier and --exclude",
            "e.g. --fraction 0.2, --tier better or --exclude demo_3,demo_7",
        )
    with open_dataset(path) as f:
        names = list_demos(f, filter_key)
        if exclude is not None:
            unknown = [n for n in exclude if n not in f["data"]]
            if unknown:
                raise DemolearnError(
                    f"--exclude names missing demo '{unknown[0]}'",
                    "name demos under data/",
                    path=path,
                    key=f"data/{unknown[0]}",
                )
            if not name:
                raise DemolearnError("--exclude needs --name", "e.g. --exclude demo_3 --name clean")
            picked = [n for n in names if n not in set(exclude)]
            if not picked:
                raise DemolearnError("--exclude leaves no demos", "exclude fewer demos", path=path, key="data")
            key = name
        elif tier is not None:
            tiers = {n: as_text(f["data"][n].attrs["tier"]) for n in names if "tier" in f["data"][n].attrs}
            if not tiers:
                raise DemolearnError(
                    "demos carry no 'tier' attribute",
                    "use --fraction, or a multi-human dataset",
                    path=path,
                    key=f"data/{names[0]}/tier",
                )
            picked = [n for n in names if tiers.get(n) == tier]
            if not picked:
                raise DemolearnError(
                    f"no demo has tier '{tier}'",
                    f"use one of {sorted(set(tiers.values()))}",
                    path=path,
                    key="data/*/tier",
                )
            key = name or tier
        else:
            assert fraction is not None
            _check_fraction(fraction, "--fraction")
            rng = np.random.default_rng(np.random.SeedSequence([seed, 2323]))
            picked = sample_per_group(operator_groups(f, names), fraction, rng)
            key = name or (f"{filter_key}_" if filter_key else "") + f"{round(fraction * 100)}_percent"
        if not key or "/" in key:
            raise DemolearnError(f"filter key name '{key}' is not usable", "pass --name without '/'")
        _refuse_existing_keys(f, (key,), path, force)
    write_masks(path, {key: picked})
    return key, picked


def _env_diff(a: Any, b: Any, where: str = "env_args") -> str | None:
    """Where two env_args differ first (None: equal)."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                return f"{where}/{k}"
            d = _env_diff(a[k], b[k], f"{where}/{k}")
            if d:
                return d
        return None
    return None if a == b else where


def merge(
    out: str | Path, inputs: Sequence[str | Path], *, force: bool = False, show_progress: bool = True
) -> dict[str, Any]:
    """Concatenate datasets of one env: demos renumbered, filter keys carried over (renamed demos).

    `out` must be new unless `force`; it is never one of the inputs.
    """
    out = Path(out)
    if len(inputs) < 2:
        raise DemolearnError("merge needs at least two input files", "pass OUT IN1 IN2 [IN3 ...]")
    paths = [Path(p) for p in inputs]
    for p in paths:
        if p.resolve() == out.resolve():
            raise DemolearnError("the output is also an input", "write the merge to a new file", path=p)
    check_output(out, force=force)
    scans = _validated_inputs(paths)
    _check_compatible(paths, scans)
    with open_dataset(paths[0]) as f:
        data_attrs = {k: v for k, v in f["data"].attrs.items() if k not in ("env_args", "total")}
    data_attrs["merged_from"] = json.dumps([str(p) for p in paths])
    total_demos = sum(len(sc.demos) for sc in scans)
    masks, key_files = _write_merged(out, paths, scans, data_attrs, total_demos, show_progress)
    partial = sorted(k for k, c in key_files.items() if c < len(paths))
    return {
        "path": out,
        "num_demos": total_demos,
        "filter_keys": {k: len(v) for k, v in sorted(masks.items())},
        "partial_filter_keys": partial,
    }


def _validated_inputs(paths: list[Path]) -> list[Scan]:
    """Every input fully validated (and holding observations) before anything is written."""
    scans = []
    for p in paths:
        sc = require_valid(p)
        if sc.raw:
            raise DemolearnError(
                "has no observations",
                "run `demolearn dataset extract-obs` on it first, then merge",
                path=p,
                key=f"data/{sc.demos[0].name}/obs",
            )
        scans.append(sc)
    return scans


def _check_compatible(paths: list[Path], scans: list[Scan]) -> None:
    """Each later input has the first one's env metadata and observation keys (and shapes)."""
    first = scans[0]
    for p, sc in zip(paths[1:], scans[1:]):
        if (first.env_args is None) != (sc.env_args is None):
            raise DemolearnError(
                f"has {'no ' if sc.env_args is None else ''}env metadata, {paths[0].name} "
                f"{'has' if sc.env_args is None else 'has none'}",
                "merge datasets of one env",
                path=p,
                key="data/env_args",
            )
        diff = _env_diff(first.env_args, sc.env_args)
        if diff:
            raise DemolearnError(
                f"env_args differ from {paths[0]} at '{diff}'",
                "merge only datasets recorded on the same env and settings (re-extract one of "
                "them with `demolearn dataset extract-obs` to match)",
                path=p,
                key=diff,
            )
        differ = sorted(set(sc.obs) ^ set(first.obs)) or sorted(
            k for k in sc.obs if sc.obs[k][0] != first.obs[k][0]
        )  # shapes; dtypes may differ
        if differ or sc.has_next_obs != first.has_next_obs:
            what = f"'{differ[0]}'" if differ else "next_obs present in only one file"
            raise DemolearnError(
                f"observation keys differ from {paths[0]} (first: {what})",
                "re-extract both with the same `demolearn dataset extract-obs` options",
                path=p,
                key=f"data/{sc.demos[0].name}/obs",
            )


def _write_merged(
    out: Path,
    paths: list[Path],
    scans: list[Scan],
    data_attrs: dict[str, Any],
    total_demos: int,
    show_progress: bool,
) -> tuple[dict[str, list[str]], dict[str, int]]:
    """Copy every input's demos into `out`, with the filter keys renamed; (masks, files per key)."""
    first = scans[0]
    masks: dict[str, list[str]] = defaultdict(list)
    key_files: dict[str, int] = defaultdict(int)
    with DatasetWriter(out, first.env_args or {}, attrs=data_attrs) as writer:  # aborts on any exception
        if first.env_args is None:
            del writer.data.attrs["env_args"]
        with progress(total=total_demos, desc="merge", enabled=show_progress) as bar:
            for p, sc in zip(paths, scans):
                renamed: dict[str, str] = {}
                with open_dataset(p) as f:
                    for rec in sc.demos:
                        renamed[rec.name] = _copy_demo(writer, f["data"][rec.name], p)
                        bar.update(1)
                    for key in list_filter_keys(f):
                        key_files[key] += 1
                        masks[key] += [renamed[n] for n in sc.masks[key]]
            for key, names in masks.items():
                writer.set_mask(key, names)
            writer.commit()
    return masks, key_files


def _copy_demo(writer: DatasetWriter, demo: h5py.Group, src: Path) -> str:
    n = int(demo["actions"].shape[0])
    arrays = {k: demo[k][()] for k in STANDARD_DATASETS if k in demo}
    obs = {g: {k: demo[g][k][()] for k in demo[g]} for g in OBS_GROUPS if g in demo}
    extra = {
        k: demo[k][()]
        for k in demo
        if k not in STANDARD_DATASETS and k not in OBS_GROUPS and isinstance(demo[k], h5py.Dataset)
    }
    attrs = {k: v for k, v in demo.attrs.items() if k not in ("num_samples", "model_file")}
    attrs["source_file"], attrs["source_demo"] = src.name, demo.name.rsplit("/", 1)[-1]
    rewards = arrays.get("rewards", np.zeros(n))
    name = writer.add(
        actions=arrays["actions"],
        states=arrays.get("states", np.zeros((n, 0))),
        obs=obs.get("obs", {}),
        next_obs=obs.get("next_obs", {}),
        rewards=rewards,
        dones=arrays.get("dones", compute_dones(np.asarray(rewards) > 0, 2)),
        model_xml=as_text(demo.attrs.get("model_file", "")),
        attrs=attrs,
        extra=extra,
    )
    grp = writer.data[name]
    if "model_file" not in demo.attrs:
        del grp.attrs["model_file"]
    if "states" not in demo:
        del grp["states"]
    if "next_obs" not in demo:
        del grp["next_obs"]
    return name
