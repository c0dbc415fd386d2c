"""Paper presets as one table: (observation space, dataset type, profile) -> algorithm and train values.

Each algorithm declares `presets = preset_table(...)` next to its config dataclass. A row names
one observation space, dataset type and profile, or leaves any of them out for "every one"; the
rows are merged in the order written, so a later row adds to (and wins over) an earlier one
wherever both apply. `train.config.resolve_config` then reads one entry, `find_preset`:

    algo_config = the config dataclass's defaults + preset.algo
    train       = TrainConfig defaults + the profile's schedule (`profile_values`) + preset.train

before `--set` overrides. A key the table lacks (HBC's image runs) means "the defaults as they
are". Paired datasets use the PH presets.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

from demolearn.configs import merge_dict
from demolearn.envs.tasks import DatasetType


class ObsSpace(str, Enum):
    """The paper's two observation spaces."""

    LOW_DIM = "low_dim"
    IMAGE = "image"


class Profile(str, Enum):
    """Training length profiles."""

    PAPER = "paper"
    QUICK = "quick"
    CONVERGE = "converge"
    """The paper's hyperparameters, evaluated every 1000 steps (low-dim), stopped once the best
    success rate has not improved for 5 evaluations or reached 100% (`TrainConfig.patience`),
    never before 10 evaluations nor past the paper's length."""


PRESET_DATASETS = (DatasetType.PH, DatasetType.MH, DatasetType.MG)
"""The dataset types presets are written for (paired datasets take the PH ones)."""


@dataclass(frozen=True)
class PresetKey:
    """Where a preset applies."""

    obs: ObsSpace
    dataset: DatasetType
    profile: Profile


@dataclass(frozen=True)
class Preset:
    """Partial nested dicts merged over the defaults."""

    algo: dict[str, Any] = field(default_factory=dict)
    """`algo_config` values (e.g. BC's MG learning rate, BC-Transformer's smaller quick network)."""
    train: dict[str, Any] = field(default_factory=dict)
    """`train` values, over the profile's schedule (e.g. CQL's batch size 1024)."""

    def then(self, other: Preset) -> Preset:
        """This preset with `other` merged on top."""
        return Preset(merge_dict(self.algo, other.algo), merge_dict(self.train, other.train))


PresetTable = dict[PresetKey, Preset]


@dataclass(frozen=True)
class PresetRow:
    """One row of a preset table: None means every observation space / dataset type / profile."""

    obs: ObsSpace | None = None
    dataset: DatasetType | None = None
    profile: Profile | None = None
    algo: dict[str, Any] = field(default_factory=dict)
    train: dict[str, Any] = field(default_factory=dict)

    def applies_to(self) -> list[PresetKey]:
        spaces = list(ObsSpace) if self.obs is None else [self.obs]
        datasets = list(PRESET_DATASETS) if self.dataset is None else [self.dataset]
        profiles = list(Profile) if self.profile is None else [self.profile]
        return [PresetKey(o, d, p) for o, d, p in itertools.product(spaces, datasets, profiles)]


def preset_table(*rows: PresetRow) -> PresetTable:
    """The table of `rows`, each merged over the earlier ones wherever it applies."""
    table: PresetTable = {}
    for row in rows:
        for key in row.applies_to():
            table[key] = table.get(key, Preset()).then(Preset(row.algo, row.train))
    return table


def find_preset(table: PresetTable, obs: ObsSpace, dataset: DatasetType, profile: Profile) -> Preset:
    """The preset of a run (paired datasets: PH's; none in the table: no changes)."""
    dataset = DatasetType.PH if dataset is DatasetType.PAIRED else dataset
    return table.get(PresetKey(obs, dataset, profile), Preset())
