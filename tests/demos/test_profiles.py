"""Per-task calibration of operator profiles."""

from __future__ import annotations

from dataclasses import replace

import pytest

from demolearn.demos.profiles import (
    MACHINE,
    PROFILES,
    TASK_TIER_SCALE,
    OperatorProfile,
    Tier,
    profile_for,
)


def test_moderated_scales_every_deficit_toward_a_flawless_operator() -> None:
    worse = PROFILES["worse_2"]
    assert worse.moderated(1.0) == worse
    flawless = worse.moderated(0.0)
    assert flawless.speed == 1.0 and flawless.precision == 1.0 and flawless.lag_steps == 0
    for name in ("action_noise", "persistence", "pause_prob", "hesitation_prob", "miss_grasp_prob"):
        assert getattr(flawless, name) == 0.0
        assert 0.0 < getattr(worse.moderated(0.5), name) < getattr(worse, name)
    assert flawless.strategy_spread == worse.strategy_spread  # multimodality is kept
    with pytest.raises(ValueError, match="moderated"):
        worse.moderated(1.5)


def test_profile_for_applies_the_task_and_tier_factor_only_where_calibrated() -> None:
    assert profile_for("worse_1", "lift") is PROFILES["worse_1"]
    assert profile_for("better_1", "square") is PROFILES["better_1"]
    k = TASK_TIER_SCALE["square"][Tier.WORSE]
    assert profile_for("worse_1", "square") == PROFILES["worse_1"].moderated(k)
    slower = [profile_for(op, "transport").speed for op in ("better_1", "okay_1", "worse_1")]
    assert slower == sorted(slower, reverse=True)  # calibration keeps the tiers in order


def test_mg_plan_errors_are_checked_and_moderated_like_the_other_deficits() -> None:
    sloppy = replace(MACHINE, grasp_offset=0.02, release_prob=0.4)
    half = sloppy.moderated(0.5)
    assert half.grasp_offset == 0.01 and half.release_prob == 0.2
    with pytest.raises(ValueError, match="release_prob"):
        OperatorProfile("x", Tier.OKAY, release_prob=1.5)
    with pytest.raises(ValueError, match="grasp_offset"):
        OperatorProfile("x", Tier.OKAY, grasp_offset=-0.01)
