"""The preset table: rows merged in order, "every" rows, the lookup, and each algorithm's table."""

from __future__ import annotations

import pytest

from demolearn.algos.base import get_algo
from demolearn.algos.presets import (
    PRESET_DATASETS,
    ObsSpace,
    Preset,
    PresetKey,
    PresetRow,
    Profile,
    find_preset,
    preset_table,
)
from demolearn.envs.tasks import DatasetType
from demolearn.train.config import resolve_config

LOW, IMAGE = ObsSpace.LOW_DIM, ObsSpace.IMAGE
PH, MH, MG, PAIRED = DatasetType.PH, DatasetType.MH, DatasetType.MG, DatasetType.PAIRED
ALGOS = ("bc", "bc_rnn", "bc_transformer", "hbc", "bcq", "cql", "iris", "iql", "td3_bc", "diffusion_policy")


def test_rows_apply_to_every_value_they_leave_out_and_merge_in_order() -> None:
    table = preset_table(
        PresetRow(LOW, algo={"lr": 1.0, "head": {"kind": "gmm", "modes": 5}}),
        PresetRow(LOW, MG, algo={"head": {"kind": "deterministic"}}, train={"batch_size": 8}),
        PresetRow(profile=Profile.QUICK, algo={"lr": 2.0}, train={"batch_size": 4}),
    )
    assert len(table) == 3 * 3 + 3  # low-dim: 3 dataset types x 3 profiles; the QUICK row adds image's 3
    assert table[PresetKey(LOW, PH, Profile.PAPER)] == Preset({"lr": 1.0, "head": {"kind": "gmm", "modes": 5}})
    assert table[PresetKey(LOW, MG, Profile.PAPER)] == Preset(
        {"lr": 1.0, "head": {"kind": "deterministic", "modes": 5}}, {"batch_size": 8}
    )
    assert table[PresetKey(LOW, MG, Profile.QUICK)] == Preset(
        {"lr": 2.0, "head": {"kind": "deterministic", "modes": 5}}, {"batch_size": 4}
    )
    assert table[PresetKey(IMAGE, MH, Profile.QUICK)] == Preset({"lr": 2.0}, {"batch_size": 4})
    assert PresetKey(IMAGE, MH, Profile.PAPER) not in table


def test_lookup_reads_ph_for_paired_and_nothing_where_the_table_is_silent() -> None:
    table = preset_table(PresetRow(LOW, PH, algo={"lr": 1.0}))
    assert find_preset(table, LOW, PAIRED, Profile.PAPER) == Preset({"lr": 1.0})
    assert find_preset(table, IMAGE, PH, Profile.PAPER) == Preset()


@pytest.mark.parametrize("name", ALGOS)
def test_every_table_is_keyed_by_the_preset_dataset_types(name: str) -> None:
    table = get_algo(name).presets
    assert table, f"{name} declares no presets"
    assert {key.dataset for key in table} <= set(PRESET_DATASETS)
    # every profile of a declared (obs space, dataset type) is declared: a profile never drops a preset
    pairs = {(key.obs, key.dataset) for key in table}
    assert set(table) == {PresetKey(o, d, p) for o, d in pairs for p in Profile}


def test_quick_values_follow_the_paper_values() -> None:
    def train(algo: str, obs: ObsSpace, profile: Profile) -> tuple[int, int]:
        t = resolve_config(algo=algo, dataset="x.hdf5", obs_space=obs, profile=profile).train
        return t.batch_size, t.num_epochs

    assert train("cql", LOW, Profile.PAPER) == (1024, 2000) and train("cql", LOW, Profile.QUICK) == (256, 30)
    assert train("cql", IMAGE, Profile.CONVERGE) == (8, 3000) and train("cql", IMAGE, Profile.QUICK) == (8, 10)
    assert train("td3_bc", LOW, Profile.QUICK) == (256, 30) and train("td3_bc", IMAGE, Profile.QUICK) == (16, 20)
    paper = resolve_config(algo="bc_transformer", dataset="x.hdf5", profile=Profile.PAPER).algo_config
    quick = resolve_config(algo="bc_transformer", dataset="x.hdf5", profile=Profile.QUICK).algo_config
    assert (quick.lr, quick.transformer.embed_dim) == (5e-4, 64) and paper.transformer.embed_dim != 64
    mg = resolve_config(algo="bc_rnn", dataset="x.hdf5", preset=MG, obs_space=IMAGE).algo_config
    assert (mg.rnn_hidden, mg.head.kind.value) == (1000, "deterministic")
