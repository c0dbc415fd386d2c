"""The algorithm contract and registry (robomimic's Algo lifecycle, typed).

An algorithm is one file holding its config dataclass, its paper presets (data, not code paths)
and its class, registered by name with `@register_algo`. The training loop only calls:
`train_step(batch)`, `validation_losses(batch)`, `reset(num_envs)`, `act(obs)`, and
`state_dict()` / `load_state_dict()`; sampling needs are declared by `seq_length`,
`seq_history`, `goal_offset` and `needs_next_obs`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterable, Mapping, Sequence
from typing import Any, ClassVar, TypeVar

import torch
from torch import nn

from demolearn.algos.optim import Adam
from demolearn.algos.presets import PresetTable
from demolearn.algos.titles import ALGO_TITLES
from demolearn.data.arrays import ObsKeySpec
from demolearn.data.sampler import Batch
from demolearn.errors import DemolearnError
from demolearn.models.encoders import ImageEncoderFactory, ObsEncoder

Stats = Mapping[str, tuple[Sequence[float], Sequence[float]]]


class Algo(ABC):
    """Base class: owns its networks (`self.nets`) and optimizers (`self.optimizers`)."""

    name: ClassVar[str]
    config_cls: ClassVar[type]
    presets: ClassVar[PresetTable] = {}
    """`algo_config` and `train` values per (obs space, dataset type, profile) (`algos.presets`):
    the paper's (e.g. CQL's batch size 1024), and the quick profile's where the paper's do not fit
    a CPU (e.g. a smaller network, fewer sampling steps)."""
    needs_next_obs: ClassVar[bool] = False
    """Batches carry `next_obs` (value-based algorithms)."""

    def __init__(
        self,
        config: Any,
        obs_specs: Sequence[ObsKeySpec],
        action_dim: int,
        obs_stats: Stats,
        device: torch.device | str = "cpu",
        image_encoder_factory: ImageEncoderFactory | None = None,
        bf16: bool = False,
    ) -> None:
        self.config = config
        self.bf16 = bf16
        self.obs_specs = list(obs_specs)
        self.action_dim = action_dim
        self.obs_stats = dict(obs_stats)
        self.device = torch.device(device)
        self.image_encoder_factory = image_encoder_factory
        self.nets = nn.ModuleDict()
        self.optimizers: dict[str, torch.optim.Optimizer] = {}
        self.build()
        self.nets.to(self.device)

    # ----------------------------------------------------------------- what the sampler must give
    @property
    def seq_length(self) -> int:
        return 1

    @property
    def seq_history(self) -> int:
        """Steps before each sequence start that batches also carry (frame stacking; the
        episode's first step repeats where it begins). Batches are (B, seq_history + seq_length)."""
        return 0

    @property
    def goal_offset(self) -> int | None:
        return None

    # ----------------------------------------------------------------- lifecycle
    @abstractmethod
    def build(self) -> None:
        """Create networks in `self.nets` and optimizers in `self.optimizers`."""

    @abstractmethod
    def compute_losses(self, batch: Batch) -> dict[str, torch.Tensor]:
        """Losses of one batch; the key `loss` is the one reported as train / validation loss."""

    def train_step(self, batch: Batch) -> dict[str, float]:
        """One gradient step (single-optimizer default; multi-network algos override)."""
        self.train_mode()
        losses = self.compute_losses(batch)
        opt = next(iter(self.optimizers.values()))
        opt.zero_grad(set_to_none=True)
        losses["loss"].backward()
        opt.step()
        return {k: float(v.detach()) for k, v in losses.items()}

    def train_mode(self) -> None:
        """The networks in train mode, walking the modules only when `eval_mode` or a validation
        pass left eval mode on (the counterpart of `eval_mode`)."""
        if not self.nets.training:
            self.nets.train()

    def eval_mode(self) -> None:
        """The networks in eval mode, for acting: `nets.eval()` walks every module, a tenth of
        a rollout step's policy time, so it runs only when a train step left train mode on (only
        `nets.train()` turns it on, and it does so for every module)."""
        if self.nets.training:
            self.nets.eval()

    @torch.no_grad()
    def validation_losses(self, batch: Batch) -> dict[str, float]:
        self.nets.eval()
        return {k: float(v) for k, v in self.compute_losses(batch).items()}

    @abstractmethod
    def reset(self, num_envs: int) -> None:
        """Start new episodes in `num_envs` parallel envs (clears recurrent state)."""

    def reset_env(self, index: int) -> None:
        """Env `index` starts a new episode while the others go on (clear only its state)."""

    @abstractmethod
    def act(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Actions (N, A) for a batch of current observations (N, ...), one per env."""

    # ----------------------------------------------------------------- helpers and persistence
    def make_encoder(self) -> ObsEncoder:
        return ObsEncoder(self.obs_specs, self.obs_stats, self.image_encoder_factory)

    def to_device(self, obs: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return {k: v.to(self.device) for k, v in obs.items()}

    def state_dict(self) -> dict[str, Any]:
        return {"nets": self.nets.state_dict(), "optimizers": {k: o.state_dict() for k, o in self.optimizers.items()}}

    def load_state_dict(self, state: Mapping[str, Any], *, with_optimizers: bool = True) -> None:
        self.nets.load_state_dict(state["nets"])
        if with_optimizers and "optimizers" in state:
            for k, o in self.optimizers.items():
                o.load_state_dict(state["optimizers"][k])


A = TypeVar("A", bound=type[Algo])
ALGOS: dict[str, type[Algo]] = {}
ALGO_MODULES = tuple(ALGO_TITLES)
"""The algorithm modules, `demolearn.algos.<name>`, one per `algos.titles.ALGO_TITLES` entry."""


def register_algo(cls: A) -> A:
    """Class decorator: make an algorithm selectable with `--algo NAME`."""
    ALGOS[cls.name] = cls
    return cls


def algo_names() -> list[str]:
    """Every registered algorithm (imports the algorithm modules first)."""
    import importlib

    for mod in ALGO_MODULES:
        try:
            importlib.import_module(f"demolearn.algos.{mod}")
        except ModuleNotFoundError as exc:
            if exc.name != f"demolearn.algos.{mod}":
                raise
    return sorted(ALGOS)


def get_algo(name: str) -> type[Algo]:
    if name not in algo_names():
        raise DemolearnError(f"unknown algorithm '{name}'", f"use one of {', '.join(sorted(ALGOS))}", key="algo")
    return ALGOS[name]


def adam(params: Iterable[nn.Parameter], lr: float, weight_decay: float = 0.0) -> torch.optim.Adam:
    """Adam with the fused update (one kernel over all tensors instead of ~10 passes per tensor),
    through `algos.optim.Adam`, whose `step` skips torch's per-step Python (the same update).

    Same update rule as `torch.optim.Adam`'s default; the per-tensor loop was a large share of a
    BC-RNN step (see benchmarks/RESULTS.md, "Training throughput against robomimic 0.3.0").
    """
    return Adam(params, lr=lr, weight_decay=weight_decay)


def optimizer_step(opt: torch.optim.Optimizer, loss: torch.Tensor) -> None:
    """One update of `opt`'s parameters on `loss` (for algorithms with several optimizers)."""
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()


class StepCounter(nn.Module):
    """Gradient steps taken, as a buffer: schedules on it (CQL's BC start steps, TD3-BC's delayed actor
    updates) survive checkpoints and resumes."""

    def __init__(self) -> None:
        super().__init__()
        self.count: torch.Tensor
        self.register_buffer("count", torch.zeros((), dtype=torch.long))

    def increment(self) -> int:
        """Count one more step and return the new total."""
        self.count += 1
        return int(self.count)


def squeeze_time(obs: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """(B, 1, ...) -> (B, ...) for algorithms that train on single steps."""
    return {k: v[:, 0] for k, v in obs.items()}
