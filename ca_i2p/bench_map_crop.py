"""Map mode's per-frame crop: brute force (``crop_map``, a frustum test of every map point) against the
voxel index (``MapIndex.crop``) on synthetic buildings of 30k .. 10M points and on the real sample map
(bags/redkitchen_map). Prints a table: index build time and memory, and per size the median over
``--poses`` camera poses looking into the map of the crop time, old and new, in one run (the two crops
are checked to hold the same points).

The synthetic map is a building at a constant surface density (``--spacing``, one point per spacing^2 of
surface, ~1 cm noise): floor slabs, walls between rooms with door gaps, furniture-like boxes; a larger map
is a larger floor plan with more floors, as a lidar map of a bigger site, so a camera sees a small part.

    OMP_NUM_THREADS=1 ca-i2p bench map-crop [--sizes 30000 300000 3000000 10000000]
"""

from __future__ import annotations

import argparse
import gc
import os
import time
from pathlib import Path

import numpy as np

from ca_i2p_core import geometry as geo
from ca_i2p_core.localization.map_crop import crop_map
from ca_i2p_core.localization.map_index import MapIndex
from ca_i2p_core.localization.params import LocalizerParams
from msg_tools.bag_reader import BagReader
from msg_tools.pointcloud import cloud_to_numpy
from msg_tools.poses import pose_to_matrix
from msg_tools.topics import GT_TOPIC, MAP_TOPIC

REPO = Path(__file__).resolve().parents[1]
SAMPLE_BAG = REPO / "bags" / "redkitchen_map"
ROOM = (5.0, 4.0, 3.0)  # m: room width, depth, storey height
DOOR = (1.0, 2.1)  # m: door gap width, height
MAX_FLOORS = 4
ROOMS_PER_FLOOR = 16  # rooms on a floor before another floor is added
K = geo.intrinsics(525.0, 525.0, 319.5, 239.5)  # 7-Scenes' Kinect, the sample map's camera
WIDTH, HEIGHT = 640, 480
COMPACT_BUDGET = 8000  # the shipped compact model's point budget (data.max_points)


# --- synthetic building ---------------------------------------------------------------------------------
def _rectangles(nx: int, ny: int, floors: int, rng) -> list[tuple]:
    """(corner, edge_a, edge_b) surface rectangles of a building of nx x ny rooms on ``floors`` floors."""
    w, d, h = ROOM
    rects = [((0.0, 0.0, k * h), (nx * w, 0, 0), (0, ny * d, 0)) for k in range(floors + 1)]  # slabs + roof
    for k in range(floors):
        z = k * h
        for i in range(nx + 1):  # walls along y, a door gap in each room's wall
            for j in range(ny):
                rects += _wall((i * w, j * d, z), (0, d, 0))
        for j in range(ny + 1):
            for i in range(nx):
                rects += _wall((i * w, j * d, z), (w, 0, 0))
        for i in range(nx):
            for j in range(ny):
                for _ in range(rng.integers(2, 4)):
                    rects += _box((i * w, j * d, z), rng)
    return rects


def _wall(corner, along) -> list[tuple]:
    """A wall segment with a door gap in its middle (the wall above the door kept)."""
    c, a = np.array(corner, float), np.array(along, float)
    length = np.linalg.norm(a)
    u = a / length
    side = (length - DOOR[0]) / 2
    up = np.array([0, 0, ROOM[2]])
    return [
        (c, u * side, up),
        (c + u * (side + DOOR[0]), u * side, up),
        (c + u * side + [0, 0, DOOR[1]], u * DOOR[0], up * (1 - DOOR[1] / ROOM[2])),
    ]


def _box(room_corner, rng) -> list[tuple]:
    """A furniture-like box standing on the floor of a room: its top and four sides."""
    size = rng.uniform([0.4, 0.4, 0.4], [2.0, 1.0, 1.2])
    lo = np.array(room_corner) + [*rng.uniform(0.2, np.array(ROOM[:2]) - size[:2] - 0.2), 0.0]
    sx, sy, sz = np.diag(size)
    return [
        (lo + sz, sx, sy),
        (lo, sx, sz),
        (lo + sy, sx, sz),
        (lo, sy, sz),
        (lo + sx, sy, sz),
    ]


def building(n: int, spacing: float, noise: float, seed: int) -> tuple[np.ndarray, tuple]:
    """(n, 3) points of a building sized for ``n`` points at ``spacing``, and its (nx, ny, floors)."""
    rng = np.random.default_rng(seed)
    w, d, h = ROOM
    per_room = (w * d + (w + d) * h + 10.0) / spacing**2  # slab, half its walls, ~10 m^2 of furniture
    rooms = max(1, round(n / per_room))
    floors = int(np.clip(round(rooms / ROOMS_PER_FLOOR), 1, MAX_FLOORS))
    nx = max(1, round(np.sqrt(rooms / floors)))
    ny = max(1, round(rooms / floors / nx))
    rects = _rectangles(nx, ny, floors, rng)
    areas = np.array([np.linalg.norm(np.cross(a, b)) for _, a, b in rects])
    counts = np.floor(n * areas / areas.sum()).astype(int)
    counts[: n - counts.sum()] += 1  # exactly n points, area-weighted
    points = rng.normal(0, noise, (n, 3))
    ends = np.cumsum(counts)
    for (corner, a, b), end, count in zip(rects, ends, counts, strict=True):  # a rectangle at a time: little memory
        uv = rng.random((count, 2))
        points[end - count : end] += np.add(corner, uv[:, :1] * a + uv[:, 1:] * b)
    return points, (nx, ny, floors)


def building_poses(layout: tuple, count: int, seed: int) -> list[np.ndarray]:
    """T_cam_map of cameras standing in random rooms, 1-1.7 m above the floor, looking level +-15 deg."""
    rng = np.random.default_rng(seed)
    nx, ny, floors = layout
    w, d, h = ROOM
    poses = []
    for _ in range(count):
        room = np.array([rng.integers(nx) * w, rng.integers(ny) * d, rng.integers(floors) * h])
        centre = room + [rng.uniform(0.5, w - 0.5), rng.uniform(0.5, d - 0.5), rng.uniform(1.0, 1.7)]
        poses.append(_looking(centre, rng.uniform(0, 2 * np.pi), np.radians(rng.uniform(-15, 15))))
    return poses


def _looking(centre: np.ndarray, yaw: float, pitch: float) -> np.ndarray:
    """T_cam_map of an optical frame (z forward, y down) at ``centre`` looking along yaw / pitch (z up)."""
    forward = np.array([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), np.sin(pitch)])
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return geo.invert(geo.make_pose(np.stack([right, down, forward], axis=1), centre))


# --- the real sample map ---------------------------------------------------------------------------------
def sample_map(bag_path: str, count: int, seed: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """A map bag's map and ``count`` poses: its ground-truth cameras moved by up to 0.3 m / 15 deg."""
    with BagReader(bag_path) as bag:
        points = next(cloud_to_numpy(m.msg).points for m in bag.messages([MAP_TOPIC]))
        truth = [pose_to_matrix(m.msg.pose) for m in bag.messages([GT_TOPIC])]
    rng = np.random.default_rng(seed)
    poses = []
    for i in range(count):
        T = truth[i % len(truth)].copy()
        angles = np.radians(rng.uniform(-15, 15, 3))
        T[:3, :3] = T[:3, :3] @ geo.quat_to_matrix([1.0, *np.sin(angles / 2)])
        T[:3, 3] += rng.uniform(-0.3, 0.3, 3)
        poses.append(geo.invert(T))
    return points, poses


# --- measuring -------------------------------------------------------------------------------------------
def _rss_mib() -> float:
    return int(Path("/proc/self/statm").read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _reset_peak() -> bool:
    """Restart the kernel's peak-RSS counter (VmHWM); False where the kernel does not allow it."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def _peak_mib() -> float:
    line = next(x for x in Path("/proc/self/status").read_text().splitlines() if x.startswith("VmHWM"))
    return int(line.split()[1]) / 1024


def _median_ms(crop, poses: list, repeats: int) -> float:
    """Median over poses of the best of ``repeats`` calls (the machine is shared: the best is the cost)."""
    best = []
    for T in poses:
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            crop(T)
            times.append(time.perf_counter() - start)
        best.append(min(times))
    return 1e3 * float(np.median(best))


def measure(name: str, points: np.ndarray, poses: list, params: LocalizerParams, repeats: int) -> dict:
    gc.collect()
    rss0, peak_ok = _rss_mib(), _reset_peak()
    index = MapIndex(points, params.map_voxel_m, params.map_global_voxel_m, COMPACT_BUDGET)
    rss1, peak = _rss_mib(), _peak_mib() if peak_ok else float("nan")
    args = (K, WIDTH, HEIGHT, params.map_max_range_m, params.map_frustum_margin)
    sizes = []
    for T in poses:  # the same points both ways (as a multiset: the index orders them by cell)
        old, new = crop_map(points, T, *args), index.crop(T, *args)
        assert len(old) == len(new) and np.array_equal(np.sort(old, axis=0), np.sort(new, axis=0)), name
        sizes.append(len(new))
    old_ms = _median_ms(lambda T: crop_map(points, T, *args), poses, 1 if len(points) > 1e6 else repeats)
    new_ms = _median_ms(lambda T: index.crop(T, *args), poses, repeats)
    return {
        "map": name,
        "points": len(points),
        "cells": index.cells,
        "global": len(index.global_points),
        "build_s": index.build_s,
        "index_mib": index.nbytes / 2**20,
        "rss_mib": rss1 - rss0,
        "peak_mib": peak - rss0,
        "crop_points": int(np.median(sizes)),
        "old_ms": old_ms,
        "new_ms": new_ms,
    }


def _table(rows: list[dict]) -> str:
    head = (
        "| map | points | cells | global pts | build s | index MiB | +RSS MiB | +peak MiB | crop pts | "
        "old ms | new ms | speedup |"
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        lines.append(
            f"| {r['map']} | {r['points']:,} | {r['cells']:,} | {r['global']:,} | {r['build_s']:.2f} | "
            f"{r['index_mib']:.0f} | {r['rss_mib']:.0f} | {r['peak_mib']:.0f} | {r['crop_points']:,} | "
            f"{r['old_ms']:.2f} | {r['new_ms']:.2f} | {r['old_ms'] / r['new_ms']:.0f}x |"
        )
    return "\n".join(lines)


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--sizes", type=int, nargs="+", default=[30_000, 300_000, 3_000_000, 10_000_000])
    ap.add_argument("--spacing", type=float, default=0.08, help="m: one point per spacing^2 of surface")
    ap.add_argument("--noise", type=float, default=0.01, help="m: standard deviation of the points' noise")
    ap.add_argument("--poses", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=3, help="calls per pose (brute force on > 1M points: 1)")
    ap.add_argument("--set", nargs="*", default=[], metavar="NAME=VALUE", help="localizer parameters")
    ap.add_argument("--bag", default=str(SAMPLE_BAG), help="a map-mode bag for the real case (default %(default)s)")


def run(args: argparse.Namespace) -> int:
    params = LocalizerParams.from_strings(dict(kv.split("=", 1) for kv in args.set))
    rows = []
    points, poses = sample_map(args.bag, args.poses, seed=0)
    rows.append(measure("redkitchen (real)", points, poses, params, args.repeats))
    for n in args.sizes:
        points, layout = building(n, args.spacing, args.noise, seed=n)
        name = f"building {layout[0]}x{layout[1]} rooms x {layout[2]} floors"
        rows.append(measure(name, points, building_poses(layout, args.poses, seed=1), params, args.repeats))
        del points
        print(_table(rows[-1:]).splitlines()[-1], flush=True)
    print(
        f"\nOMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}, map_voxel_m {params.map_voxel_m}, "
        f"map_global_voxel_m {params.map_global_voxel_m}, range {params.map_max_range_m} m, margin "
        f"{params.map_frustum_margin}, {WIDTH}x{HEIGHT}, spacing {args.spacing} m, {args.poses} poses\n"
    )
    print(_table(rows))
    return 0
