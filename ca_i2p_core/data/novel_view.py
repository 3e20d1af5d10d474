"""Novel training views: the frame's own coloured depth points seen by a virtual camera near the real one.

Views are the scarcest thing in these datasets (a few hundred real camera poses a room), so a training
sample may be re-rendered from a virtual camera that orbits the real one: rotated by up to
``novel_view_deg`` about a random axis through a pivot on the optical axis at the frame's median depth,
and shifted by ``novel_view_shift_m`` (sigma, per axis). The image is z-buffer splatted from the valid
depth pixels, each a ``SPLAT`` x ``SPLAT`` footprint so a surface seen up to that much larger stays
closed; pixels no point reaches (disocclusions, the frame's own invalid depth, outside its view) stay
black with depth 0, as the issue asked (no inpainting). The pose is exact: a camera-frame point p is at
T p in the virtual camera, so ``cloud_to_image`` becomes T @ cloud_to_image and the rendered depth is
that of the splatted points. K does not change.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ca_i2p_core import geometry as geo
from ca_i2p_core.data.augment import draw

SPLAT = 2  # footprint side in pixels
# footprint pixels other than a point's own lose depth ties by this share of their depth, so a pixel keeps
# the point that projects into it unless a clearly nearer surface covers it
FOOTPRINT_PENALTY = 0.01
DEPTH_STEPS = 1 << 20  # depth sort resolution: 0.1 mm up to 104 m


@dataclass
class NovelView:
    image: np.ndarray  # (H, W, C) as the input's dtype, 0 where no point landed
    depth: np.ndarray  # (H, W) float32 metres, 0 = no point
    K: np.ndarray  # (3, 3), the input's
    cloud_to_image: np.ndarray  # (4, 4) camera_move @ the input's
    camera_move: np.ndarray  # (4, 4) old camera frame -> virtual camera frame


def orbit(rng: np.random.Generator, pivot: np.ndarray, max_deg: float, shift_sigma: float) -> np.ndarray:
    """T (4, 4) old camera -> virtual camera: a rotation about ``pivot`` by up to ``max_deg`` about a random
    axis, then a Gaussian shift."""
    R = geo.random_rotation(rng, max_deg)
    t = pivot - R @ pivot + rng.normal(scale=shift_sigma, size=3)
    return geo.make_pose(R, t)


def splat(colors: np.ndarray, points: np.ndarray, K: np.ndarray, shape: tuple[int, int]):
    """Z-buffered forward splat of camera-frame ``points`` (N, 3) with ``colors`` (N, C) into an image of
    ``shape`` (h, w): (image (h, w, C) of colors.dtype, depth (h, w) float32, 0 = no point)."""
    h, w = shape
    uv, z = geo.project(points, K)
    front = z > 1e-3
    uv, z, colors = uv[front], z[front], colors[front]
    base, nearest = np.floor(uv).astype(np.int64), np.rint(uv).astype(np.int64)
    cell_parts: list[np.ndarray] = []
    depth_parts: list[np.ndarray] = []
    source_parts: list[np.ndarray] = []
    for du in range(SPLAT):
        for dv in range(SPLAT):
            u, v = base[:, 0] + du, base[:, 1] + dv
            inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
            own = (u == nearest[:, 0]) & (v == nearest[:, 1])  # the pixel the point projects into
            cell_parts.append(v[inside] * w + u[inside])
            depth_parts.append((z * np.where(own, 1.0, 1.0 + FOOTPRINT_PENALTY))[inside])
            source_parts.append(np.nonzero(inside)[0])
    cells, depths, sources = np.concatenate(cell_parts), np.concatenate(depth_parts), np.concatenate(source_parts)
    # one int64 sort key, cell-major, then depth in 0.1 mm steps (one argsort instead of a lexsort of two)
    key = cells * DEPTH_STEPS + np.minimum(depths * 1e4, DEPTH_STEPS - 1).astype(np.int64)
    order = np.argsort(key)
    sorted_cells = cells[order]
    win = order[np.concatenate([[True], sorted_cells[1:] != sorted_cells[:-1]])]  # nearest of each cell
    image = np.zeros((h * w, colors.shape[1]), colors.dtype)
    depth = np.zeros(h * w, np.float32)
    image[cells[win]] = colors[sources[win]]
    depth[cells[win]] = z[sources[win]]
    return image.reshape(h, w, -1), depth.reshape(h, w)


def novel_view(
    image: np.ndarray, depth: np.ndarray, K: np.ndarray, cloud_to_image: np.ndarray, rng: np.random.Generator, cfg
) -> NovelView | None:
    """The frame re-rendered from a virtual camera (``cfg.novel_view_*``); None when not drawn, or when
    fewer than ``novel_view_min_valid`` of the pixels would get a point (nothing changes then)."""
    # off draws nothing, so runs without novel views keep the random stream they had before it existed
    if cfg.novel_view_prob <= 0.0 or not draw(rng, cfg.novel_view_prob):
        return None
    if image.shape[:2] != depth.shape:
        raise ValueError(f"novel view: image {image.shape[:2]} and depth {depth.shape} differ in size")
    K = np.asarray(K, dtype=np.float64)
    points, pixels = geo.backproject(depth, K)
    if len(points) == 0:
        return None
    pivot = np.array([0.0, 0.0, float(np.median(points[:, 2]))])
    T = orbit(rng, pivot, cfg.novel_view_deg, cfg.novel_view_shift_m)
    colors = image.reshape(len(depth), depth.shape[1], -1)[pixels[:, 1], pixels[:, 0]]
    new_image, new_depth = splat(colors, geo.transform(T, points), K, depth.shape)
    if np.count_nonzero(new_depth) < cfg.novel_view_min_valid * new_depth.size:
        return None
    return NovelView(new_image.reshape(image.shape), new_depth, K, T @ cloud_to_image, T)
