"""A study as data: what to train, on what, how many times (the TOML schema and its scaling).

A study is the cartesian product datasets x subsets x observation spaces x variants x algorithms
x grid points x seeds, minus `exclude` rules. It is declared in a small TOML file (read with
`tomllib`) or built by one of the paper's built-in specs (`study.builtin`), and scaled from the
command line (`ScaleOptions`) the same way in both cases:

```toml
name = "lift-lr"
algos = ["bc", "bc_rnn"]
obs_spaces = ["low_dim"]
seeds = 3                      # or a list: [0, 1, 2]
profile = "quick"              # quick | paper | converge
criteria = ["best"]            # best | lowest_valid_loss | last

[[datasets]]                   # a recipe, generated once and cached ...
task = "lift"
type = "ph"                    # ph | mh | mg | paired
num_demos = 50
subsets = ["", "20_percent"]   # filter keys; "" is the whole file

[[datasets]]                   # ... or a file the user has
path = "data/can_mh.hdf5"
type = "mh"

[overrides]                    # --set values for every run
"train.num_epochs" = "100"

[grid]                         # one axis per key
"train.lr" = ["1e-3", "1e-4"]

[[variants]]                   # named override sets (the ablations)
name = "no_gmm"
set = { "algo_config.head.kind" = "deterministic" }

[[exclude]]                    # drop combinations by label
algo = "hbc"
obs_space = "image"
```
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

from demolearn.algos.presets import ObsSpace, Profile
from demolearn.configs import from_dict, to_dict
from demolearn.envs.tasks import DatasetType
from demolearn.errors import DemolearnError
from demolearn.train.observations import ObsVariant


class Criterion(str, Enum):
    """Policy selection criteria (paper section 4.4); each is a column of `summary.json`."""

    BEST = "best"
    LOWEST_VALID_LOSS = "lowest_valid_loss"
    LAST = "last"


LABEL_KEYS = ("algo", "task", "dataset", "subset", "obs_space", "variant", "grid", "seed")
"""What names a run inside a study (and what `exclude` rules and tables read)."""


@dataclass(frozen=True)
class DatasetEntry:
    """One dataset of a study: a user's file (`path`) or a recipe to generate and cache."""

    task: str = ""
    """Task name (`lift`, `can`, ...); read from the file when a path is given and this is empty."""
    type: DatasetType = DatasetType.PH
    """Dataset type: the paper preset and rollout horizon, and the recipe when no path is given."""
    path: str | None = None
    """An existing robomimic-layout file (relative paths: to the spec file)."""
    num_demos: int | None = None
    """Recipe size (default: the paper's, 200 / 300)."""
    seed: int = 0
    """Recipe seed."""
    subsets: tuple[str, ...] = ("",)
    """Filter keys to train on, each its own column ("" is the whole file: `train` / `valid`)."""


@dataclass(frozen=True)
class Variant:
    """A named set of overrides (an ablation column), optionally for some observation spaces only."""

    name: str = "default"
    """Label in tables; the paper's names (`eef_vel`, `no_gmm`, ...) let `study.paper` find its numbers."""
    obs_variant: ObsVariant = ObsVariant.DEFAULT
    """Observation keys of the paper's observation study (`train.observations.default_obs`)."""
    set: dict[str, str] = field(default_factory=dict)
    """`--set` overrides of this variant."""
    obs_spaces: tuple[ObsSpace, ...] = ()
    """Observation spaces the variant applies to (empty: all)."""


@dataclass(frozen=True)
class StudySpec:
    """A whole study. Expanding it (`study.plan.expand`) gives the runs."""

    name: str = "study"
    """Study name in the database."""
    description: str = ""
    """One line for `demolearn study list`."""
    datasets: tuple[DatasetEntry, ...] = ()
    """Datasets (each with its subsets)."""
    algos: tuple[str, ...] = ("bc_rnn",)
    """Registered algorithm names."""
    obs_spaces: tuple[ObsSpace, ...] = (ObsSpace.LOW_DIM,)
    """Observation spaces."""
    variants: tuple[Variant, ...] = (Variant(),)
    """Named override sets; a run per variant."""
    grid: dict[str, tuple[str, ...]] = field(default_factory=dict)
    """Override axes: `--set` key -> values, a run per point of the product."""
    overrides: dict[str, str] = field(default_factory=dict)
    """`--set` overrides applied to every run (after the variant's and the grid's)."""
    seeds: tuple[int, ...] = (0, 1, 2)
    """Training seeds (the paper: 3)."""
    profile: Profile = Profile.QUICK
    """Training length profile (`quick` for a CPU, `paper` for the paper's schedule)."""
    criteria: tuple[Criterion, ...] = (Criterion.BEST,)
    """Selection criteria the study's table shows by default."""
    exclude: tuple[dict[str, str], ...] = ()
    """Rules dropping combinations: a run is dropped when all of a rule's labels match."""

    def __post_init__(self) -> None:
        if not self.datasets:
            raise DemolearnError(f"study '{self.name}' has no datasets", "add a [[datasets]] table", key="datasets")
        for axis in ("algos", "obs_spaces", "variants", "seeds", "criteria"):
            if not getattr(self, axis):
                raise DemolearnError(f"study '{self.name}' has an empty '{axis}'", "give at least one value", key=axis)
        names = [(v.name, s) for v in self.variants for s in (v.obs_spaces or self.obs_spaces)]
        if len(names) != len(set(names)):
            raise DemolearnError(
                f"study '{self.name}' repeats a variant name for one observation space",
                "give each variant its own name",
                key="variants",
            )
        for rule in self.exclude:
            unknown = sorted(set(rule) - set(LABEL_KEYS))
            if unknown:
                raise DemolearnError(
                    f"exclude rule names '{unknown[0]}'", f"use labels {list(LABEL_KEYS)}", key="exclude"
                )

    def to_json(self) -> dict[str, Any]:
        data: dict[str, Any] = to_dict(self)
        return data


def _as_str(value: Any) -> str:
    """TOML numbers and booleans as the strings `--set` takes (`true`, not Python's `True`)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list):
        return "[" + ",".join(_as_str(v) for v in value) + "]"
    return str(value)


MAX_SEEDS = 1000
"""Most seeds a study may ask for (a typo such as `seeds = 1000000000` is refused, not expanded)."""
MAX_SEED = 2**31 - 1
"""Largest seed (numpy's and torch's generators take seeds below 2**32)."""


def _bad(source: str | Path, key: str, what: str, fix: str) -> DemolearnError:
    return DemolearnError(what, fix, path=source, key=key)


def _table(value: Any, source: str | Path, key: str, example: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise _bad(source, key, f"must be a table, not {type(value).__name__} {value!r}", f"write e.g. {example}")
    return dict(value)


def _tables(value: Any, source: str | Path, key: str, example: str) -> list[dict[str, Any]]:
    if not isinstance(value, list):
        raise _bad(
            source, key, f"must be an array of tables, not {type(value).__name__} {value!r}", f"write e.g. {example}"
        )
    return [_table(v, source, f"{key}[{i}]", example) for i, v in enumerate(value)]


def _whole(value: Any, source: str | Path, key: str, lo: int, hi: int) -> int:
    """An integer in [lo, hi] (TOML floats, inf and nan and booleans refused)."""
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise _bad(source, key, f"{value!r} is not an integer from {lo} to {hi}", f"give an integer from {lo} to {hi}")
    return value


def _seeds(value: Any, source: str | Path) -> list[int]:
    if isinstance(value, list):
        if not 1 <= len(value) <= MAX_SEEDS:
            raise _bad(source, "seeds", f"{len(value)} seeds", f"give 1 to {MAX_SEEDS} seeds")
        return [_whole(v, source, "seeds", 0, MAX_SEED) for v in value]
    return list(range(_whole(value, source, "seeds", 1, MAX_SEEDS)))


def _str_table(value: Any, source: str | Path, key: str, example: str) -> dict[str, str]:
    return {str(k): _as_str(v) for k, v in _table(value, source, key, example).items()}


def _checked(data: dict[str, Any], source: str | Path, base_dir: Path | None) -> dict[str, Any]:
    """`data` with every table typed as the schema says, each error naming the file, the key and the fix."""
    if "seeds" in data:
        data["seeds"] = _seeds(data["seeds"], source)
    if "grid" in data:
        grid = _table(data["grid"], source, "grid", '[grid] "train.lr" = ["1e-3", "1e-4"]')
        if not all(isinstance(v, list) and v for v in grid.values()):
            raise _bad(
                source, "grid", "grid values must be non-empty lists", 'write e.g. "train.lr" = ["1e-3", "1e-4"]'
            )
        data["grid"] = {k: tuple(_as_str(x) for x in v) for k, v in grid.items()}
    if "overrides" in data:
        data["overrides"] = _str_table(data["overrides"], source, "overrides", '[overrides] "train.num_epochs" = 2')
    if "variants" in data:
        variants = _tables(data["variants"], source, "variants", '[[variants]] name = "no_gmm"')
        for i, v in enumerate(variants):
            v["set"] = _str_table(v.get("set", {}), source, f"variants[{i}].set", 'set = { "train.lr" = "1e-4" }')
        data["variants"] = variants
    data["exclude"] = [
        {k: _as_str(x) for k, x in rule.items()}
        for rule in _tables(data.get("exclude", []), source, "exclude", '[[exclude]] algo = "hbc"')
    ]
    datasets = _tables(data.get("datasets", []), source, "datasets", '[[datasets]] task = "lift"')
    for i, d in enumerate(datasets):
        for key, lo, hi in (("num_demos", 1, 1_000_000), ("seed", 0, MAX_SEED)):
            if key in d:
                _whole(d[key], source, f"datasets[{i}].{key}", lo, hi)
        if d.get("path") and base_dir is not None and not Path(str(d["path"])).is_absolute():
            d["path"] = str((base_dir / str(d["path"])).resolve())
    data["datasets"] = datasets
    return data


def spec_from_dict(data: dict[str, Any], source: str | Path = "spec", base_dir: Path | None = None) -> StudySpec:
    """A StudySpec from parsed TOML (or JSON): every key checked, values typed."""
    data = _checked(dict(data), source, base_dir)
    try:
        return from_dict(StudySpec, data)
    except DemolearnError as exc:
        raise DemolearnError(str(exc), path=source) from exc


def load_spec(path: Path) -> StudySpec:
    """Read a study TOML file."""
    p = Path(path)
    if not p.is_file():
        raise DemolearnError(
            "study spec not found", "give a .toml file or a built-in name (demolearn study list)", path=p
        )
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise DemolearnError(f"not valid TOML ({exc})", "fix the file", path=p) from exc
    data.setdefault("name", p.stem)
    return spec_from_dict(data, source=p, base_dir=p.parent)


@dataclass(frozen=True)
class ScaleOptions:
    """Command-line scaling of any spec: keep some tasks / dataset types, set algorithms, seeds, ..."""

    tasks: tuple[str, ...] = ()
    """Keep datasets of these tasks (empty: all)."""
    datasets: tuple[DatasetType, ...] = ()
    """Keep datasets of these types (empty: all)."""
    algos: tuple[str, ...] = ()
    """Replace the algorithms (empty: keep)."""
    obs_spaces: tuple[ObsSpace, ...] = ()
    """Replace the observation spaces (empty: keep)."""
    seeds: int | None = None
    """Seeds 0..N-1 instead of the spec's."""
    profile: Profile | None = None
    """Replace the profile."""
    num_demos: int | None = None
    """Size of every generated dataset."""
    overrides: tuple[tuple[str, str], ...] = ()
    """Extra `--set` overrides for every run (win over the spec's)."""


def scale_spec(spec: StudySpec, opts: ScaleOptions) -> StudySpec:
    """The spec cut down (or up) by command-line options."""
    datasets = [
        d
        for d in spec.datasets
        if (not opts.tasks or d.task in opts.tasks) and (not opts.datasets or d.type in opts.datasets)
    ]
    if not datasets:
        have = sorted({f"{d.task or '?'}/{d.type.value}" for d in spec.datasets})
        raise DemolearnError(f"--tasks / --datasets leave study '{spec.name}' with no dataset", f"pick among {have}")
    if opts.num_demos is not None:
        if opts.num_demos < 1:
            raise DemolearnError(f"--num-demos {opts.num_demos}", "ask for at least 1 demo")
        datasets = [d if d.path else dataclasses.replace(d, num_demos=opts.num_demos) for d in datasets]
    if opts.seeds is not None and not 1 <= opts.seeds <= MAX_SEEDS:
        raise DemolearnError(f"--seeds {opts.seeds}", f"use 1 to {MAX_SEEDS} seeds")
    return dataclasses.replace(
        spec,
        datasets=tuple(datasets),
        algos=opts.algos or spec.algos,
        obs_spaces=opts.obs_spaces or spec.obs_spaces,
        seeds=tuple(range(opts.seeds)) if opts.seeds is not None else spec.seeds,
        profile=opts.profile or spec.profile,
        overrides={**spec.overrides, **dict(opts.overrides)},
    )
