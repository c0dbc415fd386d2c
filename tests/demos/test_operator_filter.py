"""OperatorFilter: lag, sticky input, pauses and noise act on the command stream as specified."""

from __future__ import annotations

import numpy as np

from demolearn.demos.profiles import OperatorFilter, OperatorProfile, Tier

GRIP = (6,)


def command(t: int) -> np.ndarray:
    a = np.full(7, 0.01 * t)
    a[6] = 1.0 if t % 2 else -1.0
    return a


def test_lag_delays_the_arm_and_holds_still_meanwhile() -> None:
    f = OperatorFilter(OperatorProfile("lagged", Tier.OKAY, lag_steps=2), np.random.default_rng(0), GRIP)
    out = [f(command(t)) for t in range(6)]
    assert np.allclose(out[0][:6], 0) and np.allclose(out[1][:6], 0)
    for t in range(2, 6):
        assert np.allclose(out[t], command(t - 2))


def test_sticky_input_repeats_the_intended_command_without_compounding_noise() -> None:
    noise = 0.05
    profile = OperatorProfile("stuck", Tier.WORSE, action_noise=noise, persistence=1.0)
    f = OperatorFilter(profile, np.random.default_rng(1), GRIP)
    first = command(1)
    out = np.array([f(first if t == 0 else command(50)) for t in range(400)])
    # fully sticky input repeats the first command forever; each repeat is the clean command plus
    # fresh noise, so the spread stays at `noise` instead of growing like a random walk
    err = out[:, :6] - first[:6]
    assert abs(float(np.std(err)) - noise) < 0.2 * noise
    assert float(np.abs(err[-100:].mean())) < 0.02
    assert np.all(out[:, 6] == first[6])


def test_a_pause_stops_the_arm_and_holds_the_gripper() -> None:
    profile = OperatorProfile("pauser", Tier.WORSE, pause_prob=1.0, pause_steps=(3, 3))
    f = OperatorFilter(profile, np.random.default_rng(2), GRIP)
    close = np.r_[np.full(6, 0.3), 1.0]
    out = [f(close) for _ in range(4)]
    opened = f(np.r_[np.full(6, 0.3), -1.0])
    assert all(np.allclose(a[:6], 0) for a in out)
    assert all(a[6] == 1.0 for a in out)
    assert opened[6] == 1.0, "a paused operator does not press the gripper button"
