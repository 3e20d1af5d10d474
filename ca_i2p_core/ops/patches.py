"""2D pyramid patches, 3D node patches, and the patch-level ground truth used by the coarse loss.

Image patches: the token grid (e.g. 24x32) and its 2x-pooled pyramid (12x16, 6x8) cut the image into
cells; patch ``p`` of level l, cell (r, c), holds the lattice pixels u = s i, v = s j (s =
``matching.patch_pixel_stride``, full-resolution pixels) with floor(v gh / H) = r, floor(u gw / W) = c.
Patches are numbered level by level, row-major inside a level.

Point patches: every level-0 point goes to its nearest node (coarsest pyramid level); a node keeps its
``patch_max_points`` nearest points and is valid with more than ``patch_min_points``.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree


def pyramid_grids(token_grid: tuple, levels: int) -> list[tuple[int, int]]:
    gh, gw = token_grid
    grids = [(gh >> lv, gw >> lv) for lv in range(levels)]
    if any(h < 1 or w < 1 for h, w in grids) or any((gh % (1 << lv)) or (gw % (1 << lv)) for lv in range(levels)):
        raise ValueError(f"transformer.token_grid {token_grid} must halve evenly {levels - 1} times")
    return grids


def image_patches(image_size: tuple[int, int], token_grid: tuple, levels: int, stride: int) -> dict:
    """Lattice pixels (L, 2) and each patch's lattice indices (P, max_pixels) padded with L."""
    height, width = image_size
    us, vs = np.arange(0, width, stride), np.arange(0, height, stride)
    lattice = np.stack(np.meshgrid(us, vs), -1).reshape(-1, 2).astype(np.int64)  # (L, 2) u, v
    per_level, patch_level, offset = [], [], 0
    cells_of_lattice = []
    for level, (gh, gw) in enumerate(pyramid_grids(token_grid, levels)):
        cell = (lattice[:, 1] * gh // height) * gw + lattice[:, 0] * gw // width
        order = np.argsort(cell, kind="stable")
        counts = np.bincount(cell, minlength=gh * gw)
        table = np.full((gh * gw, counts.max()), len(lattice), dtype=np.int64)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        rank = np.arange(len(order)) - np.repeat(starts, counts)
        table[cell[order], rank] = order
        per_level.append(table)
        patch_level += [level] * (gh * gw)
        cells_of_lattice.append(cell + offset)
        offset += gh * gw
    width_max = max(t.shape[1] for t in per_level)
    patch_pixels = np.concatenate(
        [np.pad(t, ((0, 0), (0, width_max - t.shape[1])), constant_values=len(lattice)) for t in per_level]
    )
    return {
        "lattice": lattice,
        "patch_pixels": patch_pixels,
        "patch_level": np.asarray(patch_level),
        "lattice_patch": np.stack(cells_of_lattice, 1),
    }  # (L, levels) patch of each lattice pixel


def node_patches(points: np.ndarray, nodes: np.ndarray, max_points: int, min_points: int) -> dict:
    """Point patches around nodes: (Nn, max_points) level-0 indices padded with N, validity, membership."""
    n = len(points)
    _, owner = cKDTree(nodes).query(points, k=1)
    owner = np.asarray(owner, dtype=np.int64)
    dist = np.linalg.norm(points - nodes[owner], axis=1)
    order = np.lexsort((dist, owner))  # by node, nearest first
    counts = np.bincount(owner, minlength=len(nodes))
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    rank = np.arange(n) - np.repeat(starts, counts)
    keep = rank < max_points
    table = np.full((len(nodes), max_points), n, dtype=np.int64)
    table[owner[order][keep], rank[keep]] = order[keep]
    kept = np.minimum(counts, max_points)
    in_patch = np.full(n, -1, dtype=np.int64)  # node of each point, -1 if dropped by the cap
    in_patch[order[keep]] = owner[order][keep]
    return {"node_points": table, "node_counts": kept, "node_valid": kept > min_points, "point_node": in_patch}


def patch_overlaps(
    inputs: dict, corr_pixels: np.ndarray, corr_points: np.ndarray, depth: np.ndarray, stride: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Overlap ratios (P, Nn) of every image patch with every node patch, seen from each side.

    2D: patch pixels (on the lattice, with valid depth) that correspond to a point of the node, over
    the patch's lattice pixels with valid depth. 3D: node points that correspond to a pixel of the
    image patch, over the node's points. Ground-truth pairs off the lattice are ignored.
    """
    lattice_patch = inputs["lattice_patch"].cpu().numpy()
    lattice = inputs["lattice"].cpu().numpy()
    point_node = inputs["point_node"].cpu().numpy()
    node_counts = inputs["node_counts"].cpu().numpy()
    num_patches, num_nodes = len(inputs["patch_level"]), len(node_counts)
    height, width = depth.shape
    cols = width // stride + (width % stride > 0)
    valid_pixel = depth[lattice[:, 1], lattice[:, 0]] > 0
    pixel_total = np.zeros(num_patches)
    for level in range(lattice_patch.shape[1]):
        np.add.at(pixel_total, lattice_patch[valid_pixel, level], 1.0)
    corr_pixels, corr_points = np.asarray(corr_pixels, dtype=np.int64), np.asarray(corr_points, dtype=np.int64)
    on_lattice = (corr_pixels[:, 0] % stride == 0) & (corr_pixels[:, 1] % stride == 0)
    pix, pts = corr_pixels[on_lattice], corr_points[on_lattice]
    lat = (pix[:, 1] // stride) * cols + pix[:, 0] // stride
    node = point_node[pts]
    ok = (node >= 0) & valid_pixel[lat]
    lat, pts, node = lat[ok], pts[ok], node[ok]
    # flat (patch, node) sums, reshaped to (P, Nn) below
    o2d: np.ndarray = np.zeros(num_patches * num_nodes)
    o3d: np.ndarray = np.zeros(num_patches * num_nodes)
    for level in range(lattice_patch.shape[1]):
        pair = lattice_patch[lat, level] * num_nodes + node  # flat (patch, node)
        pixel_keys = np.unique(pair * len(lattice) + lat)  # distinct pixels per pair
        o2d += np.bincount(pixel_keys // len(lattice), minlength=len(o2d))
        point_keys = np.unique(pair * len(point_node) + pts)  # distinct points per pair
        o3d += np.bincount(point_keys // len(point_node), minlength=len(o3d))
    o2d, o3d = o2d.reshape(num_patches, num_nodes), o3d.reshape(num_patches, num_nodes)
    o2d /= np.maximum(pixel_total, 1.0)[:, None]
    o3d /= np.maximum(node_counts, 1)[None, :]
    return torch.from_numpy(o2d).float(), torch.from_numpy(o3d).float()
