"""Small layers shared by the backbones: GroupNorm sizing and point-wise (N, C) norms."""
from __future__ import annotations

from torch import nn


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
