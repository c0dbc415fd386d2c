"""Tiny real studies: a few Lift demos, a few gradient steps, one short rollout per epoch."""

from __future__ import annotations

from pathlib import Path

import pytest

TINY_OVERRIDES = {
    "train.num_epochs": "2",
    "train.steps_per_epoch": "3",
    "train.batch_size": "8",
    "train.num_threads": "1",
    "train.deterministic": "true",
    "eval.every_epochs": "1",
    "eval.episodes": "1",
    "eval.horizon": "5",
    "eval.video_episodes": "0",
}
"""Schedule of the test studies: seconds per run, rollouts on (so criteria have values)."""


def tiny_toml(
    dataset: Path,
    *,
    name: str = "tiny",
    algos: tuple[str, ...] = ("bc",),
    seeds: int = 2,
    extra: dict[str, str] | None = None,
) -> str:
    """A study TOML over an existing dataset file with the tiny schedule."""
    lines = [
        f'name = "{name}"',
        f"algos = {list(algos)!r}".replace("'", '"'),
        f"seeds = {seeds}",
        "[[datasets]]",
        f'path = "{dataset}"',
        'type = "ph"',
        "[overrides]",
    ]
    lines += [f'"{k}" = "{v}"' for k, v in {**TINY_OVERRIDES, **(extra or {})}.items()]
    return "\n".join(lines) + "\n"


@pytest.fixture
def tiny_spec(lift_dataset: Path, tmp_path: Path) -> Path:
    path = tmp_path / "tiny.toml"
    path.write_text(tiny_toml(lift_dataset))
    return path


@pytest.fixture(autouse=True)
def _restore_torch_determinism() -> object:
    """In-process runs with `train.deterministic=true` switch torch's global flag on; switch it back."""
    import torch

    before = torch.are_deterministic_algorithms_enabled()
    yield None
    torch.use_deterministic_algorithms(before)
