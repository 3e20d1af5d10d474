"""Small layers shared by the backbones: GroupNorm sizing, point-wise (N, C) norms, rigid KPConv."""

from __future__ import annotations

import math

import torch
from torch import nn

from ca_i2p_core.ops.kpconv import gather_rows


def group_count(channels: int, max_groups: int, min_group_channels: int) -> int:
    """Largest group count <= max_groups that divides ``channels`` with >= min_group_channels a group."""
    for groups in range(min(max_groups, channels), 0, -1):
        if channels % groups == 0 and channels // groups >= min_group_channels:
            return groups
    return 1


def group_norm(channels: int, max_groups: int, min_group_channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(group_count(channels, max_groups, min_group_channels), channels)


class PointGroupNorm(nn.Module):
    """GroupNorm over the points of one cloud: (N, C) features, statistics over all N points."""

    def __init__(self, channels: int, max_groups: int, min_group_channels: int):
        super().__init__()
        self.norm = group_norm(channels, max_groups, min_group_channels)

    def forward(self, x):
        return self.norm(x.t()[None])[0].t()


class KPConv(nn.Module):
    """Rigid kernel point convolution: out_i = sum_k sum_j h(x_j - x_i, k) W_k f_j."""

    def __init__(self, in_dim: int, out_dim: int, kernel_points: int):
        super().__init__()
        self.in_dim, self.out_dim, self.kernel_points = in_dim, out_dim, kernel_points
        self.weight = nn.Parameter(torch.empty(kernel_points * in_dim, out_dim))
        # influences of one output sum to about 1, so the fan-in that matters is in_dim
        bound = 1.0 / math.sqrt(in_dim)
        nn.init.uniform_(self.weight, -bound, bound)

    def forward(self, features: torch.Tensor, neighbors: torch.Tensor, influence: torch.Tensor) -> torch.Tensor:
        padded = torch.cat([features, features.new_zeros(1, features.shape[1])])
        gathered = gather_rows(padded, neighbors)  # (M, k, C)
        weighted = torch.einsum("mkp,mkc->mpc", influence, gathered)  # (M, K, C)
        return weighted.reshape(len(neighbors), -1) @ self.weight
