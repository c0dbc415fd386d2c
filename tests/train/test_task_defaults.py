"""`resolve_config(task=...)` fills the task's rollout horizon and the paper's observation keys."""

from __future__ import annotations

import pytest

from demolearn.errors import DemolearnError
from demolearn.train.config import resolve_config
from demolearn.train.observations import ObsConfig, ObsVariant, default_obs


def test_the_task_gives_the_horizon_and_the_keys() -> None:
    can = resolve_config(algo="bc", dataset="x.hdf5", preset="mh", task="can")
    assert can.eval.horizon == 500
    assert can.obs == default_obs("can", "low_dim")
    image = resolve_config(
        algo="bc_rnn",
        dataset="x.hdf5",
        preset="paired",
        obs_space="image",
        task="transport",
        obs_variant="no_wrist",
        profile="paper",
    )
    assert image.eval.horizon == 700  # paired datasets roll out for PH's horizon
    assert image.obs.rgb == ("shouldercamera0_image", "shouldercamera1_image")
    assert image.obs.low_dim == default_obs("transport", "image").low_dim


def test_an_unknown_task_rolls_out_for_400_steps_on_lifts_keys() -> None:
    cfg = resolve_config(algo="bc", dataset="x.hdf5", preset="mh", obs_variant=ObsVariant.EEF_VEL)
    assert cfg.eval.horizon == 400
    assert cfg.obs == default_obs("lift", "low_dim", "eef_vel")
    assert resolve_config(algo="bc", dataset="x.hdf5").obs == ObsConfig()  # Lift's low-dim keys are the defaults


def test_given_keys_replace_the_tasks() -> None:
    obs = ObsConfig(low_dim=("object",))
    cfg = resolve_config(algo="bc", dataset="x.hdf5", task="square", obs=obs)
    assert cfg.obs == obs and cfg.eval.horizon == 400


def test_image_only_variants_are_refused_on_low_dim() -> None:
    assert {v for v in ObsVariant if v.image_only} == {ObsVariant.NO_RAND, ObsVariant.NO_WRIST}
    with pytest.raises(DemolearnError, match="applies to image runs only"):
        resolve_config(algo="bc", dataset="x.hdf5", task="lift", obs_variant="no_rand")
    with pytest.raises(DemolearnError, match="has no MH dataset"):
        resolve_config(algo="bc", dataset="x.hdf5", task="tool_hang", preset="mh")
