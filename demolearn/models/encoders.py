"""Observation encoders: a dict of observations to one flat feature vector.

Low-dim keys are normalized with dataset statistics held as buffers (so a checkpoint carries
them) and concatenated in a fixed order; image keys go through one encoder per camera.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import torch
from torch import nn

from demolearn.data.arrays import Modality, ObsKeySpec

ImageEncoderFactory = Callable[[ObsKeySpec], nn.Module]
"""Builds the encoder of one image key (`models.vision.ImageEncoderConfig.build`)."""


class ObsEncoder(nn.Module):
    """Encodes (..., *shape) observation tensors into (..., out_dim) features."""

    def __init__(
        self,
        specs: Sequence[ObsKeySpec],
        stats: Mapping[str, tuple[Sequence[float], Sequence[float]]],
        image_encoder_factory: ImageEncoderFactory | None = None,
    ) -> None:
        super().__init__()
        self.specs = list(specs)
        self.low_dim_keys = [s.key for s in self.specs if s.modality is Modality.LOW_DIM]
        self.image_keys = [s.key for s in self.specs if s.modality is Modality.RGB]
        dims = []
        for s in self.specs:
            if s.modality is not Modality.LOW_DIM:
                continue
            dim = 1
            for d in s.shape:
                dim *= d
            dims.append(dim)
            mean, std = stats.get(s.key, ([0.0] * dim, [1.0] * dim))
            self.register_buffer(f"mean_{s.key}", torch.tensor(mean, dtype=torch.float32))
            self.register_buffer(f"std_{s.key}", torch.tensor(std, dtype=torch.float32))
        self.image_encoders = nn.ModuleDict()
        if self.image_keys:
            if image_encoder_factory is None:
                raise ValueError("ObsEncoder: image keys need an image encoder factory")
            for s in self.specs:
                if s.modality is Modality.RGB:
                    self.image_encoders[s.key] = image_encoder_factory(s)
        image_dims = [int(getattr(e, "out_dim")) for e in self.image_encoders.values()]  # noqa: B009 - nn.Module attr
        self.out_dim = sum(dims) + sum(image_dims)

    def forward(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        parts = []
        for key in self.low_dim_keys:
            x = obs[key].float()
            parts.append((x - getattr(self, f"mean_{key}")) / getattr(self, f"std_{key}"))
        for key in self.image_keys:
            parts.append(self.image_encoders[key](obs[key]))
        return torch.cat(parts, dim=-1)
