"""Image encoders: ResNet-18 (from scratch) or the shallow conv of Finn et al., then spatial softmax.

Per camera: uint8 HWC -> float CHW in [0, 1] -> pixel-shift randomization (a random crop in
training, the center crop at evaluation; paper appendix: 84->76, 120->108, 240->216) -> conv
trunk -> spatial softmax (expected 2-D keypoint positions) -> linear to `feature_dim`.
No pretrained weights are loaded: nothing is downloaded at run time.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import torch
import torch.nn.functional as F
from torch import nn

from demolearn.data.arrays import ObsKeySpec


class ImageEncoderKind(str, Enum):
    RESNET18 = "resnet18"
    SHALLOW_CONV = "shallow_conv"


def crop_size(side: int) -> int:
    """The paper's crop for an image side: 84->76, 120->108, 240->216 (0.9, rounded down to even)."""
    table = {84: 76, 120: 108, 240: 216}
    return table.get(side, int(side * 0.9) // 2 * 2)


class CropRandomizer(nn.Module):
    """Random crop per image in training, center crop in eval mode (pixel-shift randomization)."""

    def __init__(self, size: int, crop: int) -> None:
        super().__init__()
        self.size, self.crop = size, crop

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (N, C, H, W)
        n, _, h, w = x.shape
        k = self.crop
        if k >= h and k >= w:
            return x
        if not self.training:
            top, left = (h - k) // 2, (w - k) // 2
            return x[:, :, top : top + k, left : left + k]
        tops = torch.randint(0, h - k + 1, (n,), device=x.device)
        lefts = torch.randint(0, w - k + 1, (n,), device=x.device)
        ar = torch.arange(k, device=x.device)
        rows = (tops[:, None] + ar)[:, :, None]  # (N, k, 1)
        cols = (lefts[:, None] + ar)[:, None, :]  # (N, 1, k)
        batch = torch.arange(n, device=x.device)[:, None, None]
        return x.permute(0, 2, 3, 1)[batch, rows, cols].permute(0, 3, 1, 2)


class SpatialSoftmax(nn.Module):
    """Keypoints as the softmax-weighted mean (x, y) of each of `num_kp` feature maps."""

    def __init__(self, in_channels: int, num_kp: int = 64) -> None:
        super().__init__()
        self.proj = nn.Conv2d(in_channels, num_kp, 1)
        self.num_kp = num_kp
        self.temperature = nn.Parameter(torch.ones(1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.proj(x)
        n, k, h, w = x.shape
        ys = torch.linspace(-1.0, 1.0, h, device=x.device, dtype=x.dtype)
        xs = torch.linspace(-1.0, 1.0, w, device=x.device, dtype=x.dtype)
        attn = F.softmax(x.reshape(n, k, h * w) / self.temperature, dim=-1).reshape(n, k, h, w)
        ex = (attn.sum(2) * xs).sum(-1)
        ey = (attn.sum(3) * ys).sum(-1)
        return torch.stack([ex, ey], dim=-1).reshape(n, 2 * k)


def resnet18_trunk() -> nn.Module:
    from torchvision.models import resnet18

    net = resnet18(weights=None)
    return nn.Sequential(net.conv1, net.bn1, net.relu, net.maxpool, net.layer1, net.layer2, net.layer3, net.layer4)


def batch_norm_to_group_norm(module: nn.Module, channels_per_group: int = 16) -> nn.Module:
    """`module` with every BatchNorm2d replaced, in place, by a GroupNorm of `channels_per_group`.

    GroupNorm has no running statistics, so an exponential moving average of the weights (diffusion
    policy's EMA) is a consistent network; with BatchNorm the averaged weights would meet running
    statistics of other weights. ResNet-18's BatchNorms (64 to 512 channels) become 4 to 32 groups.
    """
    for name, child in list(module.named_children()):
        if isinstance(child, nn.BatchNorm2d):
            groups = max(1, child.num_features // channels_per_group)
            setattr(module, name, nn.GroupNorm(groups, child.num_features))
        else:
            batch_norm_to_group_norm(child, channels_per_group)
    return module


def shallow_conv_trunk() -> nn.Module:
    """Finn et al. (2016): conv 64@7x7/2, then three conv 32@5x5, ReLU."""
    return nn.Sequential(
        nn.Conv2d(3, 64, 7, stride=2),
        nn.ReLU(),
        nn.Conv2d(64, 32, 5),
        nn.ReLU(),
        nn.Conv2d(32, 32, 5),
        nn.ReLU(),
        nn.Conv2d(32, 32, 5),
        nn.ReLU(),
    )


class ImageEncoder(nn.Module):
    """uint8 (..., H, W, 3) -> (..., feature_dim)."""

    def __init__(
        self,
        spec: ObsKeySpec,
        kind: ImageEncoderKind,
        num_kp: int,
        feature_dim: int,
        randomize: bool,
        bf16: bool = False,
    ):
        super().__init__()
        self.bf16 = bf16
        """Run the conv trunk under bf16 autocast (AMX on CPU; see benchmarks/RESULTS.md)."""
        h, w, c = spec.shape
        if c != 3:
            raise ValueError(f"{spec.key}: images must be HWC with 3 channels, got shape {spec.shape}")
        side = min(h, w)
        self.crop = CropRandomizer(side, crop_size(side) if randomize else side)
        self.trunk = resnet18_trunk() if kind is ImageEncoderKind.RESNET18 else shallow_conv_trunk()
        with torch.no_grad():
            k = self.crop.crop
            channels = self.trunk(torch.zeros(1, 3, k, k)).shape[1]
        self.trunk.to(memory_format=torch.channels_last)  # oneDNN's fast layout (images arrive HWC)
        self.keypoints = SpatialSoftmax(channels, num_kp)
        self.fc = nn.Linear(2 * num_kp, feature_dim)
        self.out_dim = feature_dim

    def forward(self, img: torch.Tensor) -> torch.Tensor:
        lead = img.shape[:-3]
        x = img.reshape(-1, *img.shape[-3:]).permute(0, 3, 1, 2).float().div_(255.0)
        x = self.crop(x).contiguous(memory_format=torch.channels_last)
        with torch.autocast(device_type=x.device.type, dtype=torch.bfloat16, enabled=self.bf16):
            features = self.trunk(x)
        return self.fc(self.keypoints(features.float())).reshape(*lead, self.out_dim)


@dataclass(frozen=True)
class ImageEncoderConfig:
    """How every camera is encoded; `build` is the factory an `ObsEncoder` calls per image key."""

    kind: ImageEncoderKind = ImageEncoderKind.RESNET18
    """Conv trunk."""
    num_keypoints: int = 64
    """Spatial-softmax keypoints per camera."""
    feature_dim: int = 64
    """Feature size of each camera's encoding."""
    random_crop: bool = True
    """Pixel-shift randomization (random crops in training, center crop at evaluation)."""
    bf16: bool = False
    """Conv trunk under bf16 autocast."""

    def build(self, spec: ObsKeySpec) -> ImageEncoder:
        return ImageEncoder(
            spec, ImageEncoderKind(self.kind), self.num_keypoints, self.feature_dim, self.random_crop, bf16=self.bf16
        )
