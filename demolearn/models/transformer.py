"""A GPT-style causal transformer over a sequence of per-step feature vectors (minGPT's layout).

For inputs x_1 .. x_T (each step's encoded observation):

    h_t^0 = Dropout_emb( LN( W x_t + p_t ) )                 p_t: learned (zeros at init) or sinusoidal
    h^l   = h^{l-1} + Drop_out( W_o Attn( LN_1(h^{l-1}) ) )  causal: step t attends to steps <= t
    h^l   = h^l + Drop_out( MLP( LN_2(h^l) ) )               MLP: Linear(E, 4E) - GELU - Linear(4E, E)
    y_t   = LN_f( h_t^L )

    Attn(x) = concat_heads softmax( q k^T / sqrt(E / H) + causal mask ) v,   [q k v] = x W_qkv (no bias)

Attention is `torch.nn.functional.scaled_dot_product_attention` with `is_causal=True` (the fused
kernel; dropout on the attention weights in training). Blocks are pre-norm, as in robomimic's
`GPT_Backbone`, and initialised like it: Linear weights N(0, 0.02), biases 0, LayerNorm (1, 0);
the input projection keeps PyTorch's default init, as there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import torch
import torch.nn.functional as F
from torch import nn


class PositionEncoding(str, Enum):
    """How step t of the context is told apart from the others."""

    LEARNED = "learned"
    """A learned (T, E) table added to the embeddings, zeros at init (robomimic's
    `nn_parameter_for_timesteps=True`, its default)."""
    SINUSOIDAL = "sinusoidal"
    """The fixed sin / cos encoding of Vaswani et al. (robomimic's `sinusoidal_embedding=True`)."""


class Activation(str, Enum):
    """Nonlinearity of each block's MLP."""

    GELU = "gelu"
    GEGLU = "geglu"
    """a * GELU(b) over the two halves of a twice-as-wide first layer (Shazeer 2020)."""


@dataclass
class TransformerConfig:
    """Transformer settings (robomimic's `algo.transformer.*`; defaults: its values)."""

    context_length: int = 10
    """T: observations in the context (robomimic: `context_length`, = `train.frame_stack`)."""
    embed_dim: int = 512
    """E: embedding width."""
    num_layers: int = 6
    """Transformer blocks."""
    num_heads: int = 8
    """Attention heads per block (must divide embed_dim)."""
    emb_dropout: float = 0.1
    """Dropout on the input embeddings."""
    attn_dropout: float = 0.1
    """Dropout on the attention weights."""
    block_output_dropout: float = 0.1
    """Dropout on the outputs of each block's attention and MLP."""
    position: PositionEncoding = PositionEncoding.LEARNED
    """Position encoding: learned (robomimic's default) or sinusoidal."""
    activation: Activation = Activation.GELU
    """MLP nonlinearity: gelu or geglu."""

    def __post_init__(self) -> None:
        self.position = PositionEncoding(self.position)
        self.activation = Activation(self.activation)
        if self.context_length < 1 or self.num_layers < 1 or self.num_heads < 1:
            raise ValueError("transformer.context_length, num_layers and num_heads must be >= 1")
        if self.embed_dim % self.num_heads:
            raise ValueError(
                f"transformer.embed_dim={self.embed_dim} is not a multiple of "
                f"transformer.num_heads={self.num_heads}: pick heads that divide it"
            )
        if self.position is PositionEncoding.SINUSOIDAL and self.embed_dim % 2:
            raise ValueError(f"transformer.embed_dim={self.embed_dim}: sinusoidal positions need an even width")
        for name in ("emb_dropout", "attn_dropout", "block_output_dropout"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"transformer.{name}={getattr(self, name)}: must be in [0, 1)")


def sinusoidal_positions(length: int, dim: int) -> torch.Tensor:
    """(length, dim): p[t, 2i] = sin(t / 10000^(2i/dim)), p[t, 2i+1] = cos(t / 10000^(2i/dim))."""
    t = torch.arange(length, dtype=torch.float32)[:, None]
    freq = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32) * (-math.log(10000.0) / dim))
    out = torch.zeros(length, dim)
    out[:, 0::2] = torch.sin(t * freq)
    out[:, 1::2] = torch.cos(t * freq)
    return out


class _GEGLU(nn.Module):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        a, b = x.chunk(2, dim=-1)
        return a * F.gelu(b)


class CausalBlock(nn.Module):
    """One pre-norm block: causal multi-head self-attention, then the MLP, each with a residual."""

    def __init__(self, cfg: TransformerConfig) -> None:
        super().__init__()
        e = cfg.embed_dim
        self.num_heads = cfg.num_heads
        self.attn_dropout = cfg.attn_dropout
        self.ln1 = nn.LayerNorm(e)
        self.qkv = nn.Linear(e, 3 * e, bias=False)
        self.proj = nn.Linear(e, e)
        self.ln2 = nn.LayerNorm(e)
        wide = 2 if cfg.activation is Activation.GEGLU else 1
        act: nn.Module = _GEGLU() if cfg.activation is Activation.GEGLU else nn.GELU()
        self.mlp = nn.Sequential(nn.Linear(e, 4 * e * wide), act, nn.Linear(4 * e, e))
        self.drop = nn.Dropout(cfg.block_output_dropout)

    def attention(self, x: torch.Tensor) -> torch.Tensor:
        b, t, e = x.shape
        q, k, v = self.qkv(x).view(b, t, 3, self.num_heads, e // self.num_heads).permute(2, 0, 3, 1, 4)
        y = F.scaled_dot_product_attention(
            q, k, v, dropout_p=self.attn_dropout if self.training else 0.0, is_causal=True
        )
        return self.proj(y.transpose(1, 2).reshape(b, t, e))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.drop(self.attention(self.ln1(x)))
        return x + self.drop(self.mlp(self.ln2(x)))


def _gpt_init(module: nn.Module) -> None:
    if isinstance(module, nn.Linear):
        nn.init.normal_(module.weight, mean=0.0, std=0.02)
        if module.bias is not None:
            nn.init.zeros_(module.bias)
    elif isinstance(module, nn.LayerNorm):
        nn.init.ones_(module.weight)
        nn.init.zeros_(module.bias)


class CausalTransformer(nn.Module):
    """(B, T', in_dim) -> (B, T', E) for T' <= context_length; output t depends on inputs <= t only."""

    def __init__(self, in_dim: int, cfg: TransformerConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.embed = nn.Linear(in_dim, cfg.embed_dim)
        self.position: torch.Tensor
        """(T, E) added to the embedded steps: a parameter, or a fixed buffer (not in checkpoints)."""
        if cfg.position is PositionEncoding.LEARNED:
            self.position = nn.Parameter(torch.zeros(cfg.context_length, cfg.embed_dim))
        else:
            self.register_buffer("position", sinusoidal_positions(cfg.context_length, cfg.embed_dim), persistent=False)
        self.embed_ln = nn.LayerNorm(cfg.embed_dim)
        self.embed_drop = nn.Dropout(cfg.emb_dropout)
        self.blocks = nn.Sequential(*[CausalBlock(cfg) for _ in range(cfg.num_layers)])
        self.out_ln = nn.LayerNorm(cfg.embed_dim)
        self.blocks.apply(_gpt_init)
        self.out_ln.apply(_gpt_init)

    @property
    def out_dim(self) -> int:
        return self.cfg.embed_dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        t = x.shape[1]
        if t > self.cfg.context_length:
            raise ValueError(f"CausalTransformer: {t} steps, more than context_length={self.cfg.context_length}")
        h = self.embed_drop(self.embed_ln(self.embed(x) + self.position[:t]))
        return self.out_ln(self.blocks(h))
