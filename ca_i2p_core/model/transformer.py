"""Fourier positional embedding and the shared self/cross fusion transformer.

Every layer's weights are shared by the two modalities. A ``cross`` layer updates the image tokens
from the points first, then the points from the updated image tokens. Post-LayerNorm, ReLU FFN,
no dropout (2D3D-MATR).
"""

from __future__ import annotations

import torch
from torch import nn


def fourier_embed(x: torch.Tensor, frequencies: int) -> torch.Tensor:
    """[x, sin(2^0 x), cos(2^0 x), ..., sin(2^(L-1) x), cos(2^(L-1) x)] (no pi): (M, D) -> (M, D (1 + 2L))."""
    scaled = x[:, None, :] * (2.0 ** torch.arange(frequencies, dtype=x.dtype, device=x.device))[None, :, None]
    return torch.cat([x, torch.stack([scaled.sin(), scaled.cos()], 2).reshape(len(x), -1)], 1)


class FourierPosition(nn.Module):
    def __init__(self, dims: int, frequencies: int, d_model: int):
        super().__init__()
        self.frequencies = frequencies
        self.proj = nn.Linear(dims * (1 + 2 * frequencies), d_model)

    def forward(self, x):
        return self.proj(fourier_embed(x, self.frequencies))


class AttentionLayer(nn.Module):
    """Multi-head attention + residual + LayerNorm, then FFN + residual + LayerNorm."""

    def __init__(self, d_model: int, heads: int, ffn_dim: int):
        super().__init__()
        self.attention = nn.MultiheadAttention(d_model, heads, batch_first=True)
        self.norm1 = nn.LayerNorm(d_model)
        self.ffn = nn.Sequential(nn.Linear(d_model, ffn_dim), nn.ReLU(), nn.Linear(ffn_dim, d_model))
        self.norm2 = nn.LayerNorm(d_model)

    def forward(self, x, memory):
        attended, _ = self.attention(x[None], memory[None], memory[None], need_weights=False)
        x = self.norm1(x + attended[0])
        return self.norm2(x + self.ffn(x))


class FusionTransformer(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        unknown = set(cfg.blocks) - {"self", "cross"}
        if unknown:
            raise ValueError(f"transformer.blocks: unknown kinds {sorted(unknown)}; expected 'self' or 'cross'")
        self.blocks = tuple(cfg.blocks)
        self.layers = nn.ModuleList([AttentionLayer(cfg.d_model, cfg.num_heads, cfg.ffn_dim) for _ in self.blocks])

    def forward(self, image: torch.Tensor, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        for kind, layer in zip(self.blocks, self.layers, strict=True):
            if kind == "self":
                image, points = layer(image, image), layer(points, points)
            else:
                image = layer(image, points)
                points = layer(points, image)
        return image, points
