"""Per-task calibration of operator profiles, and the MG exploration that degrades a policy."""

from __future__ import annotations

import numpy as np
import pytest

from demolearn.demos.profiles import PROFILES, TASK_TIER_SCALE, Tier, profile_for
from demolearn.demos.rollout import Exploration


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


def test_exploration_bursts_move_the_arm_but_never_the_gripper() -> None:
    explore = Exploration(0.0, np.random.default_rng(0), action_dim=14, gripper=(6, 13))
    command = np.zeros(14)
    command[[6, 13]] = [1.0, -1.0]
    out = np.stack([explore(command) for _ in range(300)])
    assert np.all(out[:, 6] == 1.0) and np.all(out[:, 13] == -1.0)
    assert np.abs(out[:, :6]).mean() > 0.1  # the arm did wander
    assert Exploration(1.0, np.random.default_rng(0), 14, (6, 13))(command) is command
