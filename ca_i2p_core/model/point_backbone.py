"""KPConv-FPN point backbone ("KPFCNN") over the grid pyramid of ``ops.kpconv.build_pyramid``.

Widths w0..w4: level 0 runs a KPConv (1 -> w0) and a residual block (w0 -> w1); each coarser level l
runs a strided residual block (max-pool shortcut) from level l-1 and two residual blocks
(w_l -> w_{l+1} -> w_{l+1}). The decoder goes back to level 0 by nearest upsampling, concatenation
with the encoder features of that level and a unary layer. Outputs: coarse = last-level nodes
(w4-d), fine = level-0 points (fine_dim-d).
"""

from __future__ import annotations

from typing import cast

import torch
from torch import nn

from ca_i2p_core.model.layers import KPConv, PointGroupNorm
from ca_i2p_core.ops.kpconv import gather_rows, kernel_disposition, kernel_influence, stage_radius, stage_sigma


class Unary(nn.Module):
    def __init__(self, cfg, in_dim, out_dim, act=True):
        super().__init__()
        self.linear = nn.Linear(in_dim, out_dim, bias=False)
        self.norm = PointGroupNorm(out_dim, cfg.norm_groups, cfg.min_group_channels)
        self.act = nn.LeakyReLU(cfg.leaky_slope) if act else nn.Identity()

    def forward(self, x):
        return self.act(self.norm(self.linear(x)))


class KPConvBlock(nn.Module):
    def __init__(self, cfg, in_dim, out_dim):
        super().__init__()
        self.conv = KPConv(in_dim, out_dim, cfg.kernel_points)
        self.norm = PointGroupNorm(out_dim, cfg.norm_groups, cfg.min_group_channels)
        self.act = nn.LeakyReLU(cfg.leaky_slope)

    def forward(self, x, neighbors, influence):
        return self.act(self.norm(self.conv(x, neighbors, influence)))


def max_pool(features: torch.Tensor, neighbors: torch.Tensor) -> torch.Tensor:
    padded = torch.cat([features, features.new_zeros(1, features.shape[1])])
    return gather_rows(padded, neighbors).max(1)[0]


class ResidualBlock(nn.Module):
    """Bottleneck: unary (in -> out/4), KPConv, unary (-> out), plus a (max-pooled when strided) shortcut."""

    def __init__(self, cfg, in_dim, out_dim, strided=False):
        super().__init__()
        mid = max(out_dim // 4, 1)
        self.strided = strided
        self.reduce = Unary(cfg, in_dim, mid) if in_dim != mid else nn.Identity()
        self.conv = KPConvBlock(cfg, mid, mid)
        self.expand = Unary(cfg, mid, out_dim, act=False)
        self.shortcut = Unary(cfg, in_dim, out_dim, act=False) if in_dim != out_dim else nn.Identity()
        self.act = nn.LeakyReLU(cfg.leaky_slope)

    def forward(self, x, neighbors, influence):
        y = self.expand(self.conv(self.reduce(x), neighbors, influence))
        shortcut = max_pool(x, neighbors) if self.strided else x
        return self.act(y + self.shortcut(shortcut))


class AppearanceInput(nn.Module):
    """Lifted point descriptors (N, D) and their seen mask (N,) -> (N, widths[0]) features added to the stem's.
    Unseen points take a learned vector. The last layer starts at zero, so a model that gains the branch
    computes what it computed without it until training moves it."""

    def __init__(self, cfg):
        super().__init__()
        width = cfg.widths[0]
        self.unseen = nn.Parameter(torch.zeros(cfg.appearance_dim))
        out = nn.Linear(width, width)
        nn.init.zeros_(out.weight)
        nn.init.zeros_(out.bias)
        self.mlp = nn.Sequential(nn.Linear(cfg.appearance_dim, width), nn.LeakyReLU(cfg.leaky_slope), out)

    def forward(self, descriptors: torch.Tensor, seen: torch.Tensor) -> torch.Tensor:
        return self.mlp(torch.where(seen[:, None], descriptors, self.unseen))


class PointBackbone(nn.Module):
    kernel: torch.Tensor  # buffer, registered in __init__

    def __init__(self, cfg):
        super().__init__()
        self.cfg = cfg
        w = cfg.widths
        levels = len(cfg.voxel_sizes) + 1
        if len(w) != levels + 1:
            raise ValueError(f"point.widths needs {levels + 1} entries for {levels} levels, got {w}")
        self.register_buffer(
            "kernel", torch.from_numpy(kernel_disposition(cfg.kernel_points, cfg.kernel_shell)), persistent=False
        )
        self.stem = KPConvBlock(cfg, 1, w[0])
        self.appearance = AppearanceInput(cfg) if cfg.appearance_input else None
        self.encoders = nn.ModuleList([nn.ModuleList([ResidualBlock(cfg, w[0], w[1])])])
        for level in range(1, levels):
            self.encoders.append(
                nn.ModuleList(
                    [
                        ResidualBlock(cfg, w[level], w[level], strided=True),
                        ResidualBlock(cfg, w[level], w[level + 1]),
                        ResidualBlock(cfg, w[level + 1], w[level + 1]),
                    ]
                )
            )
        self.decoders = nn.ModuleList()
        for level in range(levels - 2, -1, -1):  # from the second-coarsest level down to 0
            in_dim = w[level + 2] + w[level + 1]
            self.decoders.append(nn.Linear(in_dim, cfg.fine_dim) if level == 0 else Unary(cfg, in_dim, w[level + 1]))

    def influences(self, inputs) -> tuple[list, list]:
        """Kernel influences per level (self neighbourhoods) and per strided step (geometry only)."""
        pts, kernel = inputs["points"], self.kernel
        own = [
            kernel_influence(p, p, n, kernel * stage_radius(self.cfg, lv), stage_sigma(self.cfg, lv))
            for lv, (p, n) in enumerate(zip(pts, inputs["neighbors"], strict=True))
        ]
        down = [
            kernel_influence(pts[lv + 1], pts[lv], n, kernel * stage_radius(self.cfg, lv), stage_sigma(self.cfg, lv))
            for lv, n in enumerate(inputs["subsampling"])
        ]
        return own, down

    def forward(self, inputs) -> tuple[torch.Tensor, torch.Tensor]:
        own, down = self.influences(inputs)
        nbrs, subs = inputs["neighbors"], inputs["subsampling"]
        x = torch.ones(len(inputs["points"][0]), 1, device=self.kernel.device)
        x = self.stem(x, nbrs[0], own[0])
        if self.appearance is not None and "point_appearance" in inputs:  # a cloud without views: geometry alone
            x = x + self.appearance(inputs["point_appearance"], inputs["point_seen"])
        skips = []
        for level, blocks in enumerate(self.encoders):
            for block in cast(nn.ModuleList, blocks):
                x = block(x, subs[level - 1], down[level - 1]) if block.strided else block(x, nbrs[level], own[level])
            skips.append(x)
        coarse = x
        for decoder, level in zip(self.decoders, range(len(skips) - 2, -1, -1), strict=True):
            x = decoder(torch.cat([x.index_select(0, inputs["upsampling"][level]), skips[level]], 1))
        return coarse, x
