from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from demolearn.data.arrays import DemoArrays
from demolearn.data.sampler import SequenceSampler


def _arrays() -> DemoArrays:
    lengths = np.array([4, 2, 3])
    n = int(lengths.sum())
    t = np.arange(n, dtype=np.float32)
    return DemoArrays(
        path=Path("mem"),
        demo_names=["demo_0", "demo_1", "demo_2"],
        starts=np.array([0, 4, 6]),
        lengths=lengths,
        obs={"x": t[:, None].copy()},
        actions=np.stack([t] * 7, axis=1),
        rewards=t.copy(),
        dones=np.zeros(n, np.float32),
        env_args=None,
    )


def test_windows_and_end_padding() -> None:
    s = SequenceSampler(_arrays(), seq_length=3, batch_size=4, seed=0, goal_offset=2)
    assert len(s) == 9  # one sequence per timestep
    b = s.gather(np.array([0, 2, 3, 5]))
    x = b.obs["x"][..., 0]
    # demo_0 = steps 0..3; a window starting at step 2 runs 2, 3 and then repeats 3
    torch.testing.assert_close(x, torch.tensor([[0.0, 1, 2], [2, 3, 3], [3, 3, 3], [5, 5, 5]]))
    torch.testing.assert_close(b.mask, torch.tensor([[1.0, 1, 1], [1, 1, 0], [1, 0, 0], [1, 0, 0]]))
    torch.testing.assert_close(b.actions[:, :, 0], x)
    # goal = observation 2 steps after the start, clipped to the episode end
    torch.testing.assert_close(b.goal_obs["x"][:, 0], torch.tensor([2.0, 3, 3, 5]))


def test_epochs_cover_every_sequence_and_state_resumes() -> None:
    s = SequenceSampler(_arrays(), seq_length=2, batch_size=3, seed=1)
    seen = torch.cat([s.sample().obs["x"][:, 0, 0] for _ in range(3)])
    assert sorted(seen.tolist()) == list(range(9))
    state = s.state_dict()
    a = [s.sample().obs["x"] for _ in range(4)]
    s2 = SequenceSampler(_arrays(), seq_length=2, batch_size=3, seed=99)
    s2.load_state_dict(state)
    for x, y in zip(a, [s2.sample().obs["x"] for _ in range(4)]):
        torch.testing.assert_close(x, y)


def test_history_repeats_the_first_step_and_masks_the_repeats() -> None:
    # frame stacking (Diffusion Policy's observation horizon): 2 steps before each start
    s = SequenceSampler(_arrays(), seq_length=2, batch_size=4, seed=0, history=2)
    b = s.gather(np.array([0, 1, 4, 8]))
    x = b.obs["x"][..., 0]
    # demo_0 = steps 0..3, demo_1 = 4..5, demo_2 = 6..8: windows never cross into another demo
    torch.testing.assert_close(x, torch.tensor([[0.0, 0, 0, 1], [0, 0, 1, 2], [4, 4, 4, 5], [6, 7, 8, 8]]))
    torch.testing.assert_close(b.mask, torch.tensor([[0.0, 0, 1, 1], [0, 1, 1, 1], [0, 0, 1, 1], [1, 1, 1, 0]]))
    torch.testing.assert_close(b.actions[:, :, 0], x)
