"""Geometry of rigid KPConv: the grid-subsampled point pyramid, the kernel and its influences.

The pyramid (grid subsampling, radius neighbours, nearest-node upsampling) is pure geometry: it is
built with numpy / scipy's cKDTree outside autograd, once per cloud, so no compiled extension is
needed. Neighbour index arrays are padded with the support size (an index one past the last point);
the convolution appends a far-away "shadow" point with zero features for that index.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy.spatial import cKDTree

from ca_i2p_core.geometry import voxel_downsample

SHADOW_DISTANCE = 1e6  # shadow neighbours sit this far away, so their kernel influence is 0


def stage_radius(cfg_point, level: int) -> float:
    return cfg_point.kernel_radius * 2.0**level


def stage_sigma(cfg_point, level: int) -> float:
    return cfg_point.kernel_sigma * 2.0**level


def radius_neighbors(queries: np.ndarray, support: cKDTree, radius: float, limit: int) -> np.ndarray:
    """(M, <= limit) indices of the nearest points of the ``support`` tree within ``radius``; missing ones =
    the tree's size."""
    n = int(support.n)
    if len(queries) == 0:
        return np.zeros((0, limit), dtype=np.int64)
    k = min(limit, n)
    _, idx = support.query(queries, k=k, distance_upper_bound=radius)
    idx = np.asarray(idx, dtype=np.int64).reshape(len(queries), k)
    # columns that are padding in every row carry nothing: drop them (neighbours come sorted by distance)
    used = int((idx < n).sum(1).max())
    return np.ascontiguousarray(idx[:, : max(used, 1)])


def build_pyramid(points: np.ndarray, cfg_point) -> dict:
    """Point pyramid of ``1 + len(voxel_sizes)`` levels; level 0 is the input cloud.

    Returns numpy arrays in lists indexed by level: ``points[l]`` (N_l, 3), ``neighbors[l]`` (N_l, k_l)
    into level l, ``subsampling[l]`` (N_{l+1}, k_l) into level l, ``upsampling[l]`` (N_l,) nearest
    point of level l+1.
    """
    points = np.ascontiguousarray(points, dtype=np.float32)
    levels = [points]
    for voxel in cfg_point.voxel_sizes:
        levels.append(voxel_downsample(levels[-1].astype(np.float64), voxel).astype(np.float32))
    trees = [cKDTree(pts) for pts in levels]  # one tree a level, shared by the three queries that use it
    neighbors, subsampling, upsampling = [], [], []
    for level, pts in enumerate(levels):
        radius, limit = stage_radius(cfg_point, level), cfg_point.neighbor_limits[level]
        neighbors.append(radius_neighbors(pts, trees[level], radius, limit))
        if level + 1 < len(levels):
            subsampling.append(radius_neighbors(levels[level + 1], trees[level], radius, limit))
            _, nearest = trees[level + 1].query(pts, k=1)
            upsampling.append(np.asarray(nearest, dtype=np.int64))
    return {"points": levels, "neighbors": neighbors, "subsampling": subsampling, "upsampling": upsampling}


def kernel_disposition(num_points: int, shell: float) -> np.ndarray:
    """Rigid kernel: one point at the centre and the rest on a Fibonacci sphere of radius ``shell``.

    Deterministic and evenly spread (KPConv's optimised dispositions are close to this for 15 points).
    """
    n = num_points - 1
    i = np.arange(n) + 0.5
    phi = np.arccos(1.0 - 2.0 * i / n)
    theta = math.pi * (1.0 + 5.0**0.5) * i
    sphere = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], axis=1)
    return np.concatenate([np.zeros((1, 3)), shell * sphere]).astype(np.float32)


def gather_rows(table: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """table[index] for an (M, k) index; index_select (its backward is index_add) is much faster on CPU."""
    return table.index_select(0, index.reshape(-1)).view(*index.shape, *table.shape[1:])


@torch.no_grad()
def kernel_influence(
    queries: torch.Tensor, support: torch.Tensor, neighbors: torch.Tensor, kernel: torch.Tensor, sigma: float
) -> torch.Tensor:
    """(M, k, K) linear influence max(0, 1 - d / sigma) of each neighbour on each kernel point.

    Geometry only, so it is computed once per pyramid level and shared by every KPConv of that level.
    Rows are divided by the number of real neighbours, which makes the convolution a mean, not a sum.
    """
    shadow = torch.full((1, 3), SHADOW_DISTANCE, dtype=support.dtype, device=support.device)
    offsets = gather_rows(torch.cat([support, shadow]), neighbors) - queries[:, None, :]  # (M, k, 3)
    # |o - k|^2 = |o|^2 - 2 o.k + |k|^2, then max(0, 1 - d / sigma): in place on one (M, k, K) buffer,
    # 3x faster than allocating each step (this runs once a level every registration)
    influence = offsets @ (-2.0 * kernel.t())
    influence += (offsets * offsets).sum(-1, keepdim=True)
    influence += (kernel * kernel).sum(-1)
    influence.clamp_(min=0.0).sqrt_().mul_(-1.0 / sigma).add_(1.0).clamp_(min=0.0)
    count = (neighbors < len(support)).sum(1).clamp(min=1).to(influence.dtype)
    return influence.div_(count[:, None, None])
