"""Map mode: cut a large prior map down to what the camera can see, so cost does not grow with the map.

Around a prior pose the map is cropped to the camera frustum (widened by a margin for the prior's
error) and a range, then subsampled to the model's point budget. Without a prior, a subsample of
the whole map is used.
"""
from __future__ import annotations

import numpy as np

from ca_i2p_core import geometry as geo


def subsample(points: np.ndarray, max_points: int, seed: int = 0) -> np.ndarray:
    """At most ``max_points`` of ``points``, the same ones every time for the same input (order kept)."""
    if max_points <= 0 or len(points) <= max_points:
        return points
    return points[geo.random_subset(len(points), max_points, seed)]


def frustum_mask(points_map: np.ndarray, T_cam_map: np.ndarray, K: np.ndarray, width: int, height: int,
                 max_range: float, margin: float) -> np.ndarray:
    """Map points inside the camera frustum at ``T_cam_map``, widened by ``margin`` x the image size."""
    cam = geo.transform(T_cam_map, points_map)
    uv, z = geo.project(cam, K)
    pad = margin * max(width, height)
    return geo.in_image(uv, width, height, margin=-pad) & (z > 1e-3) & (z <= max_range)


def crop_map(points_map: np.ndarray, T_cam_map: np.ndarray | None, K: np.ndarray, width: int, height: int,
             max_range: float, margin: float, max_points: int) -> np.ndarray:
    """The map points to register against: frustum crop around the prior (if any), then subsample."""
    if T_cam_map is not None:
        points_map = points_map[frustum_mask(points_map, T_cam_map, K, width, height, max_range, margin)]
    return subsample(points_map, max_points)
