"""Diffusion Policy with a 1-D temporal U-Net (Chi et al. 2023; robomimic's `DiffusionPolicyUNet`).

The policy is a denoising diffusion model over action chunks. With To observation steps
o = (o_{t-To+1}, .., o_t), encoded and concatenated into the condition c = [f(o_{t-To+1}), .., f(o_t)],
and the Tp actions a^0 = (a_{t-To+1}, .., a_{t-To+Tp}) of the same window, training (DDPM) draws a
diffusion step k ~ U{0, K-1} and noise eps ~ N(0, I) and minimizes

    L = || eps_theta( sqrt(abar_k) a^0 + sqrt(1 - abar_k) eps,  k,  c ) - eps ||^2

(`prediction_type=sample` regresses a^0 instead of eps), with abar_k = prod_{j<=k} (1 - beta_j)
from the squared-cosine schedule of K = 100 steps. Encoder and U-Net train end to end; an EMA
of their weights (`models.ema`) is the policy that acts.

Acting: from a^K ~ N(0, I) the sampler (diffusers' `DDPMScheduler` with 100 steps, or
`DDIMScheduler`, deterministic, with e.g. 10) runs a^{k-1} = step(eps_theta(a^k, k, c), k, a^k),
clipping the predicted a^0 to [-1, 1]. Of the Tp predicted actions the Ta starting at the current
step (index To - 1) are executed one per env step before the next chunk is sampled (receding
horizon); each env keeps its own observation history (the first observation repeated at an
episode's start) and its own queue.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Protocol, cast

import torch
import torch.nn.functional as F
from torch import nn

from demolearn.algos.base import Algo, register_algo
from demolearn.algos.presets import PresetRow, Profile, preset_table
from demolearn.data.sampler import Batch
from demolearn.errors import DemolearnError
from demolearn.models.ema import EMA
from demolearn.models.unet1d import ConditionalUNet1D
from demolearn.models.vision import batch_norm_to_group_norm


class NoiseSchedule(Protocol):
    """What this module uses of a diffusers scheduler (`DDPMScheduler`, `DDIMScheduler`)."""

    timesteps: torch.Tensor
    alphas_cumprod: torch.Tensor
    config: Mapping[str, Any]

    def set_timesteps(self, num_inference_steps: int) -> None: ...

    def add_noise(
        self, original_samples: torch.Tensor, noise: torch.Tensor, timesteps: torch.Tensor
    ) -> torch.Tensor: ...

    def step(self, model_output: torch.Tensor, timestep: torch.Tensor, sample: torch.Tensor) -> Any: ...


class Sampler(str, Enum):
    """Reverse process at test time (both use the training noise schedule)."""

    DDPM = "ddpm"
    DDIM = "ddim"


class BetaSchedule(str, Enum):
    """Noise schedules diffusers builds from arguments."""

    SQUAREDCOS_CAP_V2 = "squaredcos_cap_v2"
    LINEAR = "linear"


class PredictionType(str, Enum):
    """What the network predicts."""

    EPSILON = "epsilon"
    SAMPLE = "sample"


class EncoderNorm(str, Enum):
    """Normalization layers of the image trunk (ResNet-18 ships with BatchNorm)."""

    GROUP = "group"
    BATCH = "batch"


@dataclass
class UNetConfig:
    """The noise-prediction network (defaults: robomimic's / Chi et al.'s)."""

    down_dims: tuple[int, ...] = (256, 512, 1024)
    """Channel widths of the U-Net levels (T halves between levels)."""
    step_embed_dim: int = 256
    """Size of the diffusion-step embedding."""
    kernel_size: int = 5
    """Temporal convolution kernel."""
    n_groups: int = 8
    """GroupNorm groups in every conv block."""


@dataclass
class DiffusionPolicyConfig:
    """Diffusion Policy hyperparameters (defaults: robomimic 0.5's `diffusion_policy_config.py`)."""

    lr: float = 1e-4
    """AdamW peak learning rate."""
    weight_decay: float = 1e-6
    """AdamW weight decay."""
    lr_warmup_steps: int = 500
    """Linear warm-up of the learning rate from 0 over this many steps."""
    lr_decay_steps: int | None = 200_000
    """Cosine decay to 0 at this many steps (warm-up included), 0 after; None: constant after
    warm-up. robomimic decays over the whole run (2000 x 100 steps, the paper profile)."""
    obs_horizon: int = 2
    """To: observation steps the policy is conditioned on."""
    prediction_horizon: int = 16
    """Tp: actions per predicted chunk (the window starts To - 1 steps before the current step)."""
    action_horizon: int = 8
    """Ta: actions executed from each chunk before sampling the next (receding horizon)."""
    unet: UNetConfig = field(default_factory=UNetConfig)
    """The U-Net."""
    num_train_timesteps: int = 100
    """K: diffusion steps of the training noise schedule."""
    beta_schedule: BetaSchedule = BetaSchedule.SQUAREDCOS_CAP_V2
    """Noise schedule beta_k."""
    clip_sample: bool = True
    """Clip the predicted clean actions to [-1, 1] at every sampling step (dataset actions must
    lie in [-1, 1], as robosuite's do)."""
    prediction_type: PredictionType = PredictionType.EPSILON
    """The network predicts the noise (`epsilon`) or the clean actions (`sample`)."""
    sampler: Sampler = Sampler.DDPM
    """Reverse process at test time."""
    num_inference_steps: int = 100
    """Denoising steps at test time (<= num_train_timesteps; DDIM typically 10)."""
    ema_power: float = 0.75
    """EMA warm-up power (decay 1 - (1 + step)^-power)."""
    ema_max_decay: float = 0.9999
    """Largest EMA decay."""
    encoder_norm: EncoderNorm = EncoderNorm.GROUP
    """Image trunk normalization: BatchNorm replaced by GroupNorm (robomimic always does), or kept."""

    def __post_init__(self) -> None:
        self.sampler, self.beta_schedule = Sampler(self.sampler), BetaSchedule(self.beta_schedule)
        self.prediction_type, self.encoder_norm = PredictionType(self.prediction_type), EncoderNorm(self.encoder_norm)
        to, tp, ta = self.obs_horizon, self.prediction_horizon, self.action_horizon
        if to < 1 or tp < to:
            raise ValueError(f"obs_horizon={to}, prediction_horizon={tp}: use 1 <= obs_horizon <= prediction_horizon")
        if not 1 <= ta <= tp - to + 1:
            raise ValueError(f"action_horizon={ta}: use 1 .. prediction_horizon - obs_horizon + 1 = {tp - to + 1}")
        if tp % 2 ** (len(self.unet.down_dims) - 1):
            raise ValueError(
                f"prediction_horizon={tp}: the {len(self.unet.down_dims)}-level U-Net needs a multiple "
                f"of {2 ** (len(self.unet.down_dims) - 1)}"
            )
        if not 1 <= self.num_inference_steps <= self.num_train_timesteps:
            raise ValueError(f"num_inference_steps={self.num_inference_steps}: use 1 .. num_train_timesteps")
        if self.lr_warmup_steps < 0:
            raise ValueError(f"lr_warmup_steps={self.lr_warmup_steps}: use 0 or more")
        if self.lr_decay_steps is not None and self.lr_decay_steps <= self.lr_warmup_steps:
            raise ValueError(f"lr_decay_steps={self.lr_decay_steps}: use more than lr_warmup_steps, or None")


QUICK_CONFIG: dict[str, Any] = {
    "unet": {"down_dims": [64, 128, 256], "step_embed_dim": 64},
    "sampler": Sampler.DDIM.value,
    "num_inference_steps": 10,
    "lr_decay_steps": 3000,
}
"""The quick profile on a 2-core CPU: a U-Net of ~1/16 the parameters, DDIM with 10 steps, and
the cosine decay over the quick low-dim run's 30 x 100 steps."""

DIFFUSION_PRESETS = preset_table(PresetRow(), PresetRow(profile=Profile.QUICK, algo=QUICK_CONFIG))
"""robomimic's diffusion defaults do not vary with the observation space or dataset type."""


def lr_factor(step: int, warmup: int, decay_steps: int | None) -> float:
    """Learning-rate multiplier before update `step` (from 0): linear warm-up, then cosine to 0."""
    if step < warmup:
        return step / warmup
    if decay_steps is None:
        return 1.0
    progress = min(1.0, (step - warmup) / (decay_steps - warmup))
    return 0.5 * (1.0 + math.cos(math.pi * progress))


def noise_schedulers(cfg: DiffusionPolicyConfig) -> tuple[NoiseSchedule, NoiseSchedule]:
    """(training schedule, test-time sampler), built from arguments only (nothing is downloaded).

    diffusers is imported here, not with the module: importing it costs seconds (it loads parts of
    torch's compiler stack), and every command that lists the algorithms imports this module.
    """
    from diffusers import DDIMScheduler, DDPMScheduler

    common = {
        "num_train_timesteps": cfg.num_train_timesteps,
        "beta_schedule": cfg.beta_schedule.value,
        "clip_sample": cfg.clip_sample,
        "prediction_type": cfg.prediction_type.value,
    }
    train = cast(NoiseSchedule, DDPMScheduler(**common))
    if cfg.sampler is Sampler.DDPM:
        sampler = cast(NoiseSchedule, DDPMScheduler(**common))
    else:
        sampler = cast(NoiseSchedule, DDIMScheduler(**common, set_alpha_to_one=True, steps_offset=0))
    sampler.set_timesteps(cfg.num_inference_steps)
    return train, sampler


class NoisePredictor(nn.Module):
    """Observation encoder + conditional U-Net: eps_theta(a^k, k, c(o))."""

    def __init__(
        self, encoder: nn.Module, enc_dim: int, cfg: DiffusionPolicyConfig, action_dim: int, bf16: bool = False
    ) -> None:
        super().__init__()
        self.bf16 = bf16
        self.encoder = encoder
        u = cfg.unet
        self.unet = ConditionalUNet1D(
            action_dim, enc_dim * cfg.obs_horizon, u.down_dims, u.step_embed_dim, u.kernel_size, u.n_groups
        )

    def condition(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """(B, To, ...) observations -> (B, To * F) condition."""
        return self.encoder(obs).flatten(1)

    def forward(self, noisy: torch.Tensor, k: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        with torch.autocast(device_type=noisy.device.type, dtype=torch.bfloat16, enabled=self.bf16):
            return self.unet(noisy, k, cond).float()


class RecedingHorizon:
    """Per-env observation history and queue of actions still to execute, for batched rollouts."""

    def __init__(self, num_envs: int, obs_horizon: int, action_horizon: int, device: torch.device) -> None:
        self.obs_horizon, self.action_horizon = obs_horizon, action_horizon
        self.history: dict[str, torch.Tensor] = {}
        self.fresh = torch.ones(num_envs, dtype=torch.bool, device=device)
        """Envs whose next observation starts an episode (its history is that observation repeated)."""
        self.left = torch.zeros(num_envs, dtype=torch.long, device=device)
        """Actions left in each env's queue."""
        self.queue: torch.Tensor | None = None

    @property
    def num_envs(self) -> int:
        return int(self.left.shape[0])

    def clear(self, index: int) -> None:
        self.fresh[index] = True
        self.left[index] = 0

    def push(self, obs: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Append the current observations (N, ...); the histories (N, To, ...)."""
        for k, v in obs.items():
            repeated = v.unsqueeze(1).expand(-1, self.obs_horizon, *v.shape[1:])
            h = self.history.get(k)
            h = repeated.clone() if h is None else torch.cat([h[:, 1:], v.unsqueeze(1)], dim=1)
            h[self.fresh] = repeated[self.fresh]
            self.history[k] = h
        self.fresh[:] = False
        return self.history

    def due(self) -> torch.Tensor:
        """Envs with an empty queue."""
        return torch.nonzero(self.left == 0).flatten()

    def fill(self, envs: torch.Tensor, actions: torch.Tensor) -> None:
        """New queues (n, Ta, A) for `envs`."""
        if self.queue is None:
            self.queue = actions.new_zeros(self.num_envs, *actions.shape[1:])
        self.queue[envs] = actions
        self.left[envs] = self.action_horizon

    def pop(self) -> torch.Tensor:
        """Every env's next action (N, A)."""
        assert self.queue is not None and bool((self.left > 0).all()), "fill every empty queue first"
        actions = self.queue[torch.arange(self.num_envs, device=self.left.device), self.action_horizon - self.left]
        self.left -= 1
        return actions


@register_algo
class DiffusionPolicy(Algo):
    name = "diffusion_policy"
    config_cls = DiffusionPolicyConfig
    presets = DIFFUSION_PRESETS
    config: DiffusionPolicyConfig

    @property
    def seq_history(self) -> int:
        return self.config.obs_horizon - 1

    @property
    def seq_length(self) -> int:
        return self.config.prediction_horizon - self.config.obs_horizon + 1

    def build(self) -> None:
        cfg = self.config
        enc = self.make_encoder()
        if cfg.encoder_norm is EncoderNorm.GROUP:
            batch_norm_to_group_norm(enc)
        self.nets["policy"] = NoisePredictor(enc, enc.out_dim, cfg, self.action_dim, bf16=self.bf16)
        self.nets["ema"] = EMA(self.nets["policy"], cfg.ema_power, cfg.ema_max_decay)
        self.optimizers["policy"] = torch.optim.AdamW(
            self.nets["policy"].parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay, fused=True
        )
        self.train_schedule, self.inference_schedule = noise_schedulers(cfg)
        self._horizon: RecedingHorizon | None = None

    @property
    def policy(self) -> NoisePredictor:
        return cast(NoisePredictor, self.nets["policy"])

    @property
    def ema(self) -> EMA:
        return cast(EMA, self.nets["ema"])

    # ----------------------------------------------------------------- training
    def compute_losses(self, batch: Batch) -> dict[str, torch.Tensor]:
        cfg = self.config
        actions = batch.actions  # (B, Tp, A): the window starts To - 1 steps before the current step
        obs = {k: v[:, : cfg.obs_horizon] for k, v in batch.obs.items()}
        cond = self.policy.condition(obs)
        noise = torch.randn_like(actions)
        k = torch.randint(0, cfg.num_train_timesteps, (actions.shape[0],), device=actions.device)
        noisy = self.train_schedule.add_noise(actions, noise, k)
        target = noise if cfg.prediction_type is PredictionType.EPSILON else actions
        return {"loss": F.mse_loss(self.policy(noisy, k, cond), target)}

    def train_step(self, batch: Batch) -> dict[str, float]:
        """AdamW step at the scheduled learning rate, then the EMA update."""
        cfg = self.config
        if cfg.clip_sample and bool((batch.actions.abs() > 1.0 + 1e-6).any()):
            raise DemolearnError(
                f"dataset actions leave [-1, 1] (max |a| = {float(batch.actions.abs().max()):.3g}), "
                "and the sampler clips its actions to [-1, 1]",
                "train on actions scaled to [-1, 1], or set algo_config.clip_sample=false",
                key="actions",
            )
        self.nets.train()
        opt = self.optimizers["policy"]
        lr = cfg.lr * lr_factor(int(self.ema.steps), cfg.lr_warmup_steps, cfg.lr_decay_steps)
        for group in opt.param_groups:
            group["lr"] = lr
        losses = self.compute_losses(batch)
        opt.zero_grad(set_to_none=True)
        losses["loss"].backward()
        opt.step()
        decay = self.ema.update(self.policy)
        return {**{k: float(v.detach()) for k, v in losses.items()}, "lr": lr, "ema_decay": decay}

    # ----------------------------------------------------------------- acting
    @torch.no_grad()
    def sample_chunks(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Action chunks (B, Tp, A) for observation histories (B, To, ...), with the EMA weights."""
        net = cast(NoisePredictor, self.ema.averaged)
        net.eval()
        cond = net.condition(self.to_device(obs))
        x = torch.randn(cond.shape[0], self.config.prediction_horizon, self.action_dim, device=self.device)
        for k in self.inference_schedule.timesteps:
            x = self.inference_schedule.step(net(x, k.to(self.device), cond), k, x).prev_sample
        return x

    def reset(self, num_envs: int) -> None:
        self._horizon = RecedingHorizon(num_envs, self.config.obs_horizon, self.config.action_horizon, self.device)

    def reset_env(self, index: int) -> None:
        assert self._horizon is not None, "call reset(num_envs) first"
        self._horizon.clear(index)

    @torch.no_grad()
    def act(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """One action per env; envs whose queue ran out sample a new chunk (batched together)."""
        self.eval_mode()
        n = next(iter(obs.values())).shape[0]
        if self._horizon is None or self._horizon.num_envs != n:
            self.reset(n)
        assert self._horizon is not None
        history = self._horizon.push(self.to_device(obs))
        due = self._horizon.due()
        if due.numel():
            chunks = self.sample_chunks({k: v[due] for k, v in history.items()})
            start = self.config.obs_horizon - 1
            self._horizon.fill(due, chunks[:, start : start + self.config.action_horizon])
        return self._horizon.pop()

    # ----------------------------------------------------------------- persistence
    def state_dict(self) -> dict[str, Any]:
        """Networks (online and EMA, with the EMA's step count), optimizer, and the noise schedule."""
        state = super().state_dict()
        state["noise_schedule"] = {
            "alphas_cumprod": self.train_schedule.alphas_cumprod.detach().cpu().clone(),
            "train_config": _config_json(self.train_schedule.config),
            "sampler_config": _config_json(self.inference_schedule.config),
            "sampler_timesteps": self.inference_schedule.timesteps.detach().cpu().clone(),
        }
        return state

    def load_state_dict(self, state: Mapping[str, Any], *, with_optimizers: bool = True) -> None:
        """Refuses weights trained against another noise schedule than this config builds."""
        saved = state.get("noise_schedule")
        ours = self.train_schedule.alphas_cumprod.detach().cpu()
        if saved is not None and (
            saved["alphas_cumprod"].shape != ours.shape
            or not torch.allclose(saved["alphas_cumprod"].cpu(), ours, rtol=0.0, atol=1e-7)
        ):
            import diffusers

            raise DemolearnError(
                "the checkpoint's noise schedule differs from the one this config builds "
                f"(diffusers {diffusers.__version__})",
                "load it with the diffusers version it was trained with (see pyproject.toml)",
                key="noise_schedule",
            )
        super().load_state_dict(state, with_optimizers=with_optimizers)


def _config_json(config: Mapping[str, Any]) -> str:
    """A scheduler's arguments as JSON, the same bytes in every process (diffusers' private keys,
    such as `_use_default_values`, a list built from a set, are left out)."""
    return json.dumps({k: v for k, v in config.items() if not k.startswith("_")}, sort_keys=True, default=str)
