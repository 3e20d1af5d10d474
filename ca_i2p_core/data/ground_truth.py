"""Pixel-point ground truth (design notes, "Patches and ground truth").

A pixel (u, v) with depth and a cloud point correspond when

- the pixel back-projected with its depth lies within ``gt_dist_3d`` (3.75 cm) of the point, AND
- the point, moved into the camera with ``cloud_to_image`` and projected, lands within
  ``gt_dist_2d`` (8 px) of the pixel.

Pixels are taken on the grid ``u, v = 0, s, 2s, ...`` (``s`` = ``DataConfig.pixel_stride``). The
correspondence set is the union of two nearest-neighbour passes, so that every pixel and every point
that has a partner appears at least once (patch overlaps are counted on both sides):

- pixel-driven: each pixel with depth -> its nearest cloud point in 3D, kept if both tests pass;
- point-driven: each point in the camera frustum -> its nearest grid pixel in 3D, kept if both pass.

Results are cached as ``.npz`` next to the pair's cloud, keyed by pair, cloud size and parameters.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ca_i2p_core import geometry as geo

CACHE_VERSION = 1


def depth_pixels(depth: np.ndarray, K: np.ndarray, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """Grid pixels (u, v) at ``stride`` that have depth, and their camera-frame points."""
    v, u = np.nonzero(depth[::stride, ::stride] > 0)
    pixels = np.stack([u, v], axis=1).astype(np.int64) * stride
    points, _ = geo.backproject(depth, K, pixels)
    return pixels, points


def match_pixels(
    pixels: np.ndarray,
    pixel_points: np.ndarray,
    cloud: np.ndarray,
    tree: cKDTree,
    cloud_to_image: np.ndarray,
    K: np.ndarray,
    dist_3d: float,
    dist_2d: float,
):
    """Pixel-driven pass. ``tree`` indexes ``cloud`` in its own frame. Returns (pixel rows, point indices)."""
    if len(pixels) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    query = geo.transform(geo.invert(cloud_to_image), pixel_points)
    dist, idx = tree.query(query, distance_upper_bound=dist_3d)
    rows = np.nonzero(dist < dist_3d)[0]
    idx = idx[rows]
    uv, z = geo.project(geo.transform(cloud_to_image, cloud[idx].astype(np.float64)), K)
    with np.errstate(invalid="ignore"):
        ok = (z > 0) & (np.linalg.norm(uv - pixels[rows], axis=1) < dist_2d)
    return rows[ok].astype(np.int64), idx[ok].astype(np.int64)


def match_points(
    points_cam: np.ndarray,
    pixels: np.ndarray,
    pixel_points: np.ndarray,
    K: np.ndarray,
    shape: tuple[int, int],
    dist_3d: float,
    dist_2d: float,
):
    """Point-driven pass on camera-frame points. Returns (pixel rows, point indices)."""
    if len(pixels) == 0 or len(points_cam) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    uv, z = geo.project(points_cam, K)
    cand = np.nonzero(geo.in_image(uv, shape[1], shape[0], margin=-dist_2d) & (z > 0))[0]
    dist, rows = cKDTree(pixel_points).query(points_cam[cand], distance_upper_bound=dist_3d)
    ok = dist < dist_3d
    cand, rows = cand[ok], rows[ok]
    ok = np.linalg.norm(uv[cand] - pixels[rows], axis=1) < dist_2d
    return rows[ok].astype(np.int64), cand[ok].astype(np.int64)


def correspondences(
    depth: np.ndarray,
    K: np.ndarray,
    points: np.ndarray,
    cloud_to_image: np.ndarray,
    dist_3d: float,
    dist_2d: float,
    stride: int,
) -> tuple[np.ndarray, np.ndarray]:
    """(M, 2) int64 pixels (u, v) and (M,) int64 indices into ``points``, unique and sorted."""
    pixels, pixel_points = depth_pixels(depth, K, stride)
    cloud = np.asarray(points, dtype=np.float64)
    r1, p1 = match_pixels(pixels, pixel_points, cloud, cKDTree(cloud), cloud_to_image, K, dist_3d, dist_2d)
    r2, p2 = match_points(geo.transform(cloud_to_image, cloud), pixels, pixel_points, K, depth.shape, dist_3d, dist_2d)
    pairs = np.unique(np.stack([np.concatenate([r1, r2]), np.concatenate([p1, p2])], axis=1), axis=0)
    return pixels[pairs[:, 0]], pairs[:, 1].astype(np.int64)


def pixel_overlap(
    pixels: np.ndarray,
    pixel_points: np.ndarray,
    cloud: np.ndarray,
    tree: cKDTree,
    cloud_to_image: np.ndarray,
    K: np.ndarray,
    dist_3d: float,
    dist_2d: float,
) -> float:
    """Share of the image's depth pixels that have a corresponding cloud point (the pair overlap)."""
    if len(pixels) == 0:
        return 0.0
    rows, _ = match_pixels(pixels, pixel_points, cloud, tree, cloud_to_image, K, dist_3d, dist_2d)
    return len(rows) / len(pixels)


def cache_path(
    cloud_file: Path, pair_id: str, num_points: int, points_digest: str, dist_3d: float, dist_2d: float, stride: int
) -> Path:
    key = f"v{CACHE_VERSION}|{pair_id}|{num_points}|{points_digest}|{dist_3d:.6f}|{dist_2d:.3f}|{stride}"
    digest = hashlib.sha1(key.encode()).hexdigest()[:16]
    cloud_file = Path(cloud_file)
    return cloud_file.parent / "gt" / f"{cloud_file.stem}.{digest}.npz"


def cached_correspondences(
    cache_file: Path | None, depth, K, points, cloud_to_image, dist_3d: float, dist_2d: float, stride: int
):
    """``correspondences`` through an ``.npz`` cache (None: no cache). A folder that cannot be
    written (a read-only release) just means no cache."""
    if cache_file is not None and Path(cache_file).is_file():
        with np.load(cache_file) as z:
            return z["pixels"], z["points"]
    pixels, idx = correspondences(depth, K, points, cloud_to_image, dist_3d, dist_2d, stride)
    if cache_file is not None:
        try:
            Path(cache_file).parent.mkdir(parents=True, exist_ok=True)
            tmp = Path(f"{cache_file}.tmp.npz")
            np.savez(tmp, pixels=pixels, points=idx)
            tmp.replace(cache_file)
        except OSError:
            pass
    return pixels, idx


def points_digest(points: np.ndarray) -> str:
    return hashlib.sha1(np.ascontiguousarray(points, dtype=np.float32).tobytes()).hexdigest()[:16]
