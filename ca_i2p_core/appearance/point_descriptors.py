"""Pretrained appearance on the point side: each point of a cloud takes the XFeat descriptor of the pixels it
projects to in the RGB-D views that see it, averaged, so that CA-I2P's point branch can see the map's
appearance as well as its geometry (``point.appearance_input``).

A view sees a point when the point lies in front of it, projects inside its image, and the view's own depth
at that pixel is within ``appearance.lift_depth_tolerance_m`` of the point's depth: a point hidden behind
a surface in that view takes nothing from it. Points no view sees are marked unseen (the network gives
them a learned vector instead). Computed once per fragment or site crop, never per training step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ca_i2p_core import geometry as geo
from ca_i2p_core.appearance.xfeat import DESCRIPTOR_DIM, XFeat


@dataclass
class View:
    """One posed RGB-D view: (H, W, 3) or (H, W) uint8 image, (H, W) float32 depth in metres registered to it
    (0 = none), its 3x3 K, and T_cam_cloud (cloud points -> this camera)."""

    image: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    T_cam_cloud: np.ndarray


def visible(points: np.ndarray, view: View, tolerance_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(indices of the points the view sees, their (M, 2) pixels): in front, inside the image, and within
    ``tolerance_m`` of the view's depth at the nearest pixel."""
    cam = geo.transform(view.T_cam_cloud, points)
    pixels, z = geo.project(cam, view.K)
    h, w = view.depth.shape
    idx = np.flatnonzero((z > 0) & geo.in_image(pixels, w, h))
    u, v = np.rint(pixels[idx, 0]).astype(np.int64), np.rint(pixels[idx, 1]).astype(np.int64)
    measured = view.depth[v, u]
    keep = (measured > 0) & (np.abs(measured - z[idx]) <= tolerance_m)
    return idx[keep], pixels[idx[keep]]


def lift_descriptors(
    points: np.ndarray, views: list[View], xfeat: XFeat, tolerance_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """((N, 64) float32 unit descriptors, (N,) bool seen) of ``points`` (N, 3) in the views' cloud frame:
    the normalised mean over the views that see a point; zeros where none does."""
    points = np.asarray(points, dtype=np.float64)
    total = np.zeros((len(points), DESCRIPTOR_DIM), dtype=np.float64)
    count = np.zeros(len(points), dtype=np.int64)
    for view in views:
        idx, pixels = visible(points, view, tolerance_m)
        if len(idx):
            total[idx] += xfeat.describe(view.image, pixels)
            count[idx] += 1
    seen = count > 0
    norms = np.linalg.norm(total, axis=1, keepdims=True)
    descriptors = np.where(seen[:, None], total / np.maximum(norms, 1e-12), 0.0)
    return descriptors.astype(np.float32), seen


def spread_views(frames: list, count: int) -> list:
    """At most ``count`` of ``frames``, evenly spread over them (first and last included)."""
    if len(frames) <= count:
        return list(frames)
    return [frames[i] for i in np.linspace(0, len(frames) - 1, count).round().astype(int)]
