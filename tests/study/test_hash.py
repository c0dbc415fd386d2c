"""Run ids: stable across processes, sensitive to every config value, blind to where files live."""

from __future__ import annotations

import copy
import dataclasses
import subprocess
import sys
from pathlib import Path
from typing import Any

from demolearn.study.datasets import dataset_ref, ensure_dataset, file_fingerprint
from demolearn.study.plan import config_hash, run_hash
from demolearn.study.spec import DatasetEntry
from demolearn.train.config import ObsSpace, RunConfig, resolve_config

FINGERPRINT = "sha256:" + "0" * 64


def _config() -> RunConfig:
    return resolve_config(
        algo="bc_rnn", dataset="/data/a.hdf5", seed=1, out_dir="/runs/x", preset="mh", overrides=[("train.lr", "3e-4")]
    )


def _leaves(data: Any, path: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    if isinstance(data, dict):
        return [p for k, v in data.items() for p in _leaves(v, (*path, k))]
    if isinstance(data, list) and data:
        return [p for i, v in enumerate(data) for p in _leaves(v, (*path, i))]
    return [path]


def _changed(value: Any) -> Any:
    if isinstance(value, bool):
        return not value
    if isinstance(value, (int, float)):
        return value * 2 + 1
    if isinstance(value, str):
        return value + "x"
    if isinstance(value, list):
        return [1]
    return 0 if value is None else None


def test_hash_is_the_same_in_another_process() -> None:
    code = (
        "from demolearn.train.config import resolve_config; from demolearn.study.plan import run_hash; "
        "print(run_hash(resolve_config(algo='bc_rnn', dataset='/elsewhere.hdf5', seed=1, out_dir='/o', "
        f"preset='mh', overrides=[('train.lr', '3e-4')]), '{FINGERPRINT}'))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        env={"PYTHONHASHSEED": "123", "PATH": "/usr/bin:/bin"},
    ).stdout.strip()
    assert out == run_hash(_config(), FINGERPRINT)
    assert len(out) == 16


def test_every_config_value_changes_the_hash() -> None:
    base = _config().to_json()
    reference = config_hash(base, FINGERPRINT)
    leaves = [p for p in _leaves(base) if p[0] not in ("out_dir", "dataset")]
    assert len(leaves) > 40
    for path in leaves:
        data = copy.deepcopy(base)
        node = data
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = _changed(node[path[-1]])
        assert config_hash(data, FINGERPRINT) != reference, f"{'.'.join(map(str, path))} is not in the hash"
    assert config_hash(base, "recipe:" + "1" * 64) != reference


def test_run_folder_and_dataset_path_do_not_change_the_hash() -> None:
    cfg = _config()
    moved = dataclasses.replace(cfg, out_dir="/somewhere/else", dataset="/other/place.hdf5")
    assert run_hash(moved, FINGERPRINT) == run_hash(cfg, FINGERPRINT)
    assert run_hash(dataclasses.replace(cfg, seed=2), FINGERPRINT) != run_hash(cfg, FINGERPRINT)


def test_file_fingerprint_follows_content_not_name(lift_dataset: Path, tmp_path: Path) -> None:
    copy_path = tmp_path / "renamed.hdf5"
    copy_path.write_bytes(lift_dataset.read_bytes())
    assert file_fingerprint(copy_path) == file_fingerprint(lift_dataset)
    with copy_path.open("ab") as f:
        f.write(b"\0")
    assert file_fingerprint(copy_path) != file_fingerprint(lift_dataset)


def test_recipe_datasets_are_generated_once_and_cached(tmp_path: Path) -> None:
    entry = DatasetEntry(task="lift", num_demos=3, seed=4)
    ref = dataset_ref(entry, ObsSpace.LOW_DIM, tmp_path)
    assert ref.path.parent == tmp_path / "datasets" and not ref.exists
    assert ref.fingerprint.startswith("recipe:")
    path = ensure_dataset(ref, show_progress=False)
    stamp = path.stat().st_mtime_ns
    again = dataset_ref(entry, ObsSpace.LOW_DIM, tmp_path)
    assert again == ref and ensure_dataset(again, show_progress=False) == path
    assert path.stat().st_mtime_ns == stamp, "a cached dataset was generated again"
    # the recipe, not the file, names it: other size, seed or cameras -> another cached file
    others = [
        dataset_ref(DatasetEntry(task="lift", num_demos=4, seed=4), ObsSpace.LOW_DIM, tmp_path),
        dataset_ref(DatasetEntry(task="lift", num_demos=3, seed=5), ObsSpace.LOW_DIM, tmp_path),
        dataset_ref(entry, ObsSpace.IMAGE, tmp_path),
    ]
    assert len({ref.path, *(o.path for o in others)}) == 4
    assert others[2].recipe is not None and others[2].recipe.cameras == ("agentview", "robot0_eye_in_hand")
