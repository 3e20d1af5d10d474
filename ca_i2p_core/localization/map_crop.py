"""Map mode: cut a large prior map down to what the camera can see, so cost does not grow with the map.

Around a prior pose the map is cropped to the camera frustum (widened by a margin for the prior's
error) and a range. Without a prior the whole map is used. Either way the registrar then subsamples
to the point budget (the one place that does). The localizer crops through ``map_index.MapIndex``;
``crop_map`` is the brute-force definition it must equal (tests, ``ca-i2p bench map-crop``).
"""

from __future__ import annotations

import numpy as np

from ca_i2p_core import geometry as geo

MIN_DEPTH_M = 1e-3  # nearer points project unstably and are never in the crop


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
    return geo.in_image(uv, width, height, margin=-pad) & (z > MIN_DEPTH_M) & (z <= max_range)


def frustum_planes(
    T_cam_map: np.ndarray, K: np.ndarray, width: int, height: int, max_range: float, margin: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The region ``frustum_mask`` keeps, in the map frame: half-spaces (normals (6, 3) unit, offsets (6,))
    with ``normals @ p + offsets >= 0`` for every kept point p, and a sphere (centre (3,), radius) holding
    every kept point: the pyramid from the camera centre to the far rectangle at depth ``max_range``."""
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    pad = margin * max(width, height)  # the widened image, as geo.in_image tests it: lo <= u < hi
    u_lo, u_hi, v_lo, v_hi = -0.5 - pad, width - 0.5 + pad, -0.5 - pad, height - 0.5 + pad
    # u >= u_lo  <=>  fx x + (cx - u_lo) z >= 0 for z > 0; likewise the other three sides
    normals_cam = np.array(
        [
            [fx, 0.0, cx - u_lo],
            [-fx, 0.0, u_hi - cx],
            [0.0, fy, cy - v_lo],
            [0.0, -fy, v_hi - cy],
            [0.0, 0.0, -1.0],  # z <= max_range
            [0.0, 0.0, 1.0],  # z > MIN_DEPTH_M
        ]
    )
    offsets_cam = np.array([0.0, 0.0, 0.0, 0.0, max_range, -MIN_DEPTH_M])
    norm = np.linalg.norm(normals_cam, axis=1)
    normals_cam, offsets_cam = normals_cam / norm[:, None], offsets_cam / norm
    R, t = T_cam_map[:3, :3], T_cam_map[:3, 3]
    far = max_range * np.array([[(u - cx) / fx, (v - cy) / fy, 1.0] for u in (u_lo, u_hi) for v in (v_lo, v_hi)])
    centre = far.mean(axis=0)  # the far rectangle's centre: a ball around it holds the pyramid's 5 corners
    radius = float(max(np.linalg.norm(far - centre, axis=1).max(), np.linalg.norm(centre)))
    return normals_cam @ R, normals_cam @ t + offsets_cam, R.T @ (centre - t), radius


def crop_map(
    points_map: np.ndarray,
    T_cam_map: np.ndarray | None,
    K: np.ndarray,
    width: int,
    height: int,
    max_range: float,
    margin: float,
) -> np.ndarray:
    """The map points to register against, by brute force: the frustum crop around the prior, or the whole
    map. Costs a frustum test of every map point; ``MapIndex.crop`` gives the same points."""
    if T_cam_map is None:
        return points_map
    return points_map[frustum_mask(points_map, T_cam_map, K, width, height, max_range, margin)]
