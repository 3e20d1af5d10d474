"""Map mode: cut a large prior map down to what the camera can see, so cost does not grow with the map.

Around a prior pose the map is cropped to the camera frustum (widened by a margin for the prior's
error) and a range. Without a prior the whole map is used. Either way the registrar then subsamples
to the point budget (the one place that does).
"""

from __future__ import annotations

import numpy as np

from ca_i2p_core import geometry as geo


def frustum_mask(
    points_map: np.ndarray,
    T_cam_map: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    max_range: float,
    margin: float,
) -> np.ndarray:
    """Map points inside the camera frustum at ``T_cam_map``, widened by ``margin`` x the image size."""
    cam = geo.transform(T_cam_map, points_map)
    uv, z = geo.project(cam, K)
    pad = margin * max(width, height)
    return geo.in_image(uv, width, height, margin=-pad) & (z > 1e-3) & (z <= max_range)


def crop_map(
    points_map: np.ndarray,
    T_cam_map: np.ndarray | None,
    K: np.ndarray,
    width: int,
    height: int,
    max_range: float,
    margin: float,
) -> np.ndarray:
    """The map points to register against: the frustum crop around the prior, or the whole map."""
    if T_cam_map is None:
        return points_map
    return points_map[frustum_mask(points_map, T_cam_map, K, width, height, max_range, margin)]
