"""Map mode's spatial index: a frame's map crop costs what the camera can see, not the size of the map.

Built once when a map arrives. The points are sorted by voxel cell (cells of ``voxel_size`` on the
world grid; a cell's points are contiguous and keep the map's order) and a cKDTree holds the occupied
cells' centres. A crop asks the tree for the cells in a ball around the crop's frustum, takes every
point of the cells wholly inside the frustum and runs ``frustum_mask`` on the points of the cells on
its edge only: the same points as the brute-force ``crop_map``, in an order fixed by the map and the
pose (index order), so the registrar's seeded subsample to the point budget stays deterministic.

Without a prior the registrar gets ``global_points``: the map voxel-downsampled once here, coarsened
until the next step would fall below the point budget, so the registrar's own subsample of it stays
spatially even and costs little.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ca_i2p_core import geometry as geo
from ca_i2p_core.cloud_io import CloudFormatError, read_cloud
from ca_i2p_core.localization.map_crop import frustum_mask, frustum_planes

GLOBAL_VOXEL_STEP = np.sqrt(2.0)  # the global downsample's ladder: ~2x fewer surface points a step
GLOBAL_CHUNK_POINTS = 1_000_000  # a fine global downsample runs over this many points at a time
CELL_SLACK = 1e-3  # cells count as this much larger than their bounding sphere, for rounding at faces


@dataclass(frozen=True)
class MapStats:
    """What a map load did, for the node's log and diagnostics."""

    source: str  # the file, or "" for a map given as points
    points: int  # points indexed
    dropped: int  # non-finite and stray points left out (file maps; a message's are dropped when it is converted)
    cells: int  # occupied voxel cells
    global_points: int  # points of the global fallback's downsample
    nbytes: int  # memory the index holds
    load_s: float  # reading the file
    build_s: float  # building the index
    keyframes: int = 0  # a site map's keyframes (appearance matches), 0 for a cloud

    def summary(self) -> str:
        where = f" from {self.source}" if self.source else ""
        dropped = f" ({self.dropped} non-finite or stray points dropped)" if self.dropped else ""
        site = f", {self.keyframes} keyframes" if self.keyframes else ""
        return (
            f"map{where}: {self.points} points{dropped}{site}, {self.cells} cells, global fallback "
            f"{self.global_points} points, index {self.nbytes / 2**20:.0f} MiB; "
            f"read {self.load_s:.2f} s, indexed {self.build_s:.2f} s"
        )


class MapIndex:
    """A voxel grid over a map's points (N, 3): ``crop`` = ``crop_map`` at a cost flat in N."""

    def __init__(self, points: np.ndarray, voxel_size: float, global_voxel: float, global_budget: int):
        start = time.perf_counter()
        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
            raise ValueError(f"map: expected (N, 3) points with N > 0, got shape {points.shape}")
        if not np.isfinite(points).all():
            bad = int((~np.isfinite(points).all(1)).sum())
            raise ValueError(f"map: {bad} of {len(points)} points are not finite; expected finite points")
        if not voxel_size > 0 or not global_voxel > 0 or global_budget < 1:
            raise ValueError(
                f"map index: voxel_size {voxel_size} and global_voxel {global_voxel} must be > 0 and "
                f"global_budget {global_budget} >= 1"
            )
        keys, cells_ijk = _cell_keys(points, voxel_size)
        order = np.argsort(keys, kind="stable")  # stable: a cell's points keep the map's order
        keys = keys[order]  # before the points are copied: fewer arrays alive at once (10M points: 80 MB each)
        self.points = np.take(points, order, axis=0)
        del order
        first = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
        self._starts = np.r_[first, len(points)]  # cell c holds points[_starts[c]:_starts[c + 1]]
        self._centres = (cells_ijk(keys[first]) + 0.5) * voxel_size
        del keys
        self._tree = cKDTree(self._centres)
        self._radius = 0.5 * np.sqrt(3.0) * voxel_size * (1.0 + CELL_SLACK)
        self.global_points = _global_downsample(self.points, self._starts, voxel_size, global_voxel, global_budget)
        for shared in (self.points, self.global_points):  # frames on several threads read them
            shared.flags.writeable = False
        self.build_s = time.perf_counter() - start

    @property
    def cells(self) -> int:
        return len(self._centres)

    @property
    def nbytes(self) -> int:
        """Bytes of the index's arrays (the tree keeps ``_centres`` as its data; its nodes, a few bytes a
        cell, aside)."""
        arrays = (self.points, self._starts, self._centres, self._tree.indices, self.global_points)
        return sum(a.nbytes for a in arrays)

    def crop(
        self, T_cam_map: np.ndarray, K: np.ndarray, width: int, height: int, max_range: float, margin: float
    ) -> np.ndarray:
        """The map points in the camera frustum at ``T_cam_map`` (as ``crop_map``): those of the cells
        wholly inside, then those kept of the cells on its edge, each in index order."""
        normals, offsets, centre, radius = frustum_planes(T_cam_map, K, width, height, max_range, margin)
        near = np.sort(np.asarray(self._tree.query_ball_point(centre, radius + self._radius), dtype=np.intp))
        distance = self._centres[near] @ normals.T + offsets  # of each cell's centre to each half-space
        # a cell can hold a kept point only if its bounding sphere reaches into every half-space, and
        # frustum_mask keeps all of a cell's points if its sphere lies inside every one
        inside = (distance >= self._radius).all(axis=1)
        edge = (distance >= -self._radius).all(axis=1) & ~inside
        whole, tested = self._points_of(near[inside]), self._points_of(near[edge])
        kept = tested[frustum_mask(tested, T_cam_map, K, width, height, max_range, margin)]
        return np.concatenate([whole, kept])

    def _points_of(self, cells: np.ndarray) -> np.ndarray:
        return np.take(self.points, _ranges(self._starts[cells], self._starts[cells + 1]), axis=0)

    def stats(self) -> MapStats:
        return MapStats("", len(self.points), 0, self.cells, len(self.global_points), self.nbytes, 0.0, self.build_s)


def _cell_keys(points: np.ndarray, voxel: float):
    """Per point an int64 cell key, x-major (sorting by it orders cells as (i, j, k) would), and the
    decoder of keys to (n, 3) integer cell coordinates on the world grid."""
    lo = np.floor(points.min(axis=0) / voxel)
    dims = np.floor(points.max(axis=0) / voxel) - lo + 1
    if np.prod(dims) >= 2.0**62:
        raise ValueError(
            f"map: spans {np.ptp(points, axis=0).round(1).tolist()} m, too many cells of {voxel} m for an "
            "int64 key; expected a larger cell size (map_voxel_m)"
        )
    dims = dims.astype(np.int64)
    keys = np.zeros(len(points), dtype=np.int64)
    for axis in range(3):  # one axis at a time, in place: the temporaries stay one column each
        column = points[:, axis] / voxel
        np.floor(column, out=column)
        column -= lo[axis]
        keys *= dims[axis]
        keys += column.astype(np.int64)

    def decode(k: np.ndarray) -> np.ndarray:
        ijk = np.empty((len(k), 3))
        for axis in (2, 1, 0):
            k, ijk[:, axis] = np.divmod(k, dims[axis])
        return ijk + lo

    return keys, decode


def _ranges(starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """The indices of ranges [starts[i], ends[i]) one after the other, without a Python loop."""
    lengths = ends - starts
    offsets = np.cumsum(lengths) - lengths  # where each range begins in the output
    return np.arange(lengths.sum()) + np.repeat(starts - offsets, lengths)


def _global_downsample(points: np.ndarray, starts: np.ndarray, cell: float, finest: float, budget: int) -> np.ndarray:
    """The map (sorted by cell, cell c = points[starts[c]:starts[c + 1]]) on the coarsest grid that still
    holds ``budget`` points, no finer than ``finest``: first guessed from the area the cells cover (points
    on a surface ~ 1 / grid^2), then refined or coarsened in GLOBAL_VOXEL_STEP steps."""
    means = np.add.reduceat(points, starts[:-1], axis=0) / np.diff(starts)[:, None]  # the map on the cells

    def on_grid(step: float) -> np.ndarray:
        if step >= cell:  # the cells' means stand for their points: no pass over the whole map
            return geo.voxel_downsample(means, step)
        # finer than the cells: a chunk of cells at a time, so the temporaries stay small (a voxel that a
        # chunk's edge cuts gives two points)
        cuts = np.unique(starts[np.searchsorted(starts, np.arange(0, len(points), GLOBAL_CHUNK_POINTS))])
        ends = np.r_[cuts[1:], len(points)]
        return np.concatenate([geo.voxel_downsample(points[a:b], step) for a, b in zip(cuts, ends, strict=True)])

    step = max(finest, cell * np.sqrt(len(means) / budget))
    down = on_grid(step)
    while len(down) < budget and step > finest:
        step = max(finest, step / GLOBAL_VOXEL_STEP)
        down = on_grid(step)
    while len(down) > budget:
        coarser = on_grid(step * GLOBAL_VOXEL_STEP)
        if len(coarser) < budget:
            break
        step, down = step * GLOBAL_VOXEL_STEP, coarser
    return down


# what a map file must be to localize in: enough points for a PnP and more than a speck; a point this far
# from the map's median is a stray value (a 1e30 in a float field), dropped rather than let it size the grid
MIN_MAP_POINTS = 100
MIN_MAP_EXTENT_M = 0.5
MAP_OUTLIER_M = 1.0e4


def read_map(path) -> tuple[np.ndarray, int]:
    """A map file (.pcd ascii / binary, .ply, .npy) as its finite (N, 3) float64 points and the number left
    out: non-finite ones (organized clouds hold NaN) and strays more than MAP_OUTLIER_M from the median. Raises
    CloudFormatError naming the file: unreadable, or degenerate (too few points, too small an extent)."""
    points = read_cloud(path)
    finite = np.isfinite(points).all(axis=1)
    keep = finite.copy()
    if finite.any():
        keep[finite] = np.abs(points[finite] - np.median(points[finite], axis=0)).max(axis=1) <= MAP_OUTLIER_M
    kept = points[keep] if not keep.all() else points
    extent = float(np.linalg.norm(np.ptp(kept, axis=0))) if len(kept) else 0.0
    if len(kept) < MIN_MAP_POINTS or extent < MIN_MAP_EXTENT_M:
        raise CloudFormatError(
            f"map file {Path(path)}: {len(kept)} usable points of {len(points)} spanning {extent:.3g} m; expected "
            f"a map of at least {MIN_MAP_POINTS} finite points spanning at least {MIN_MAP_EXTENT_M} m"
        )
    return kept, int((~keep).sum())
