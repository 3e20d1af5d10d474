"""Map mode's spatial index (ca_i2p_core.localization.map_index) on the real map of bags/redkitchen_map:
the indexed crop holds the same points as the brute-force frustum test for random poses, the global
fallback is one deterministic downsample, map files load (PCD ascii / binary, PLY) or fail naming the
file, and LocalizerCore swaps a new map in atomically."""

from __future__ import annotations

import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
from _dds import BAGS

from ca_i2p_core import geometry as geo
from ca_i2p_core.localization.frame import Frame, FrameError
from ca_i2p_core.localization.localizer_core import MAP_FILE_FRAME, LocalizerCore
from ca_i2p_core.localization.map_crop import frustum_mask
from ca_i2p_core.localization.map_index import MapIndex
from ca_i2p_core.localization.params import LocalizerParams
from msg_tools.bag_reader import BagReader
from msg_tools.pointcloud import cloud_to_numpy
from msg_tools.poses import pose_to_matrix
from msg_tools.topics import GT_TOPIC, INFO_TOPIC, MAP_TOPIC

BUDGET = 8000  # the compact model's point budget


@pytest.fixture(scope="module")
def real_map():
    """(map points (N, 3) float64, ground-truth T_map_cam list, K, width, height) of the sample bag."""
    with BagReader(BAGS / "redkitchen_map") as bag:
        points = next(cloud_to_numpy(m.msg).points for m in bag.messages([MAP_TOPIC]))
        truth = [pose_to_matrix(m.msg.pose) for m in bag.messages([GT_TOPIC])]
        info = next(m.msg for m in bag.messages([INFO_TOPIC]))
    return points, truth, np.asarray(info.k, dtype=np.float64).reshape(3, 3), int(info.width), int(info.height)


def _rows(points: np.ndarray) -> np.ndarray:
    """The points as a sorted multiset: the index returns them in its own (cell) order."""
    return points[np.lexsort(points.T[::-1])]


def _random_poses(truth: list, points: np.ndarray, count: int, rng) -> list[np.ndarray]:
    """T_cam_map: true cameras moved a little (looking into the map), and cameras anywhere in and around
    the map's box (up to 5 m outside) turned any way (most look away or outside)."""
    lo, hi = points.min(axis=0) - 5.0, points.max(axis=0) + 5.0
    poses = []
    for i in range(count):
        if i % 2:
            T = truth[i % len(truth)].copy()
            T[:3, 3] += rng.normal(0, 0.3, 3)
        else:
            T = geo.make_pose(np.eye(3), rng.uniform(lo, hi))
        T[:3, :3] = T[:3, :3] @ geo.quat_to_matrix(rng.normal(size=4) if i % 2 == 0 else [1, *rng.normal(0, 0.2, 3)])
        poses.append(geo.invert(T))
    return poses


@pytest.mark.parametrize("voxel", [0.05, 0.5, 3.0])
def test_indexed_crop_holds_the_brute_force_points(real_map, voxel):
    points, truth, K, width, height = real_map
    index = MapIndex(points, voxel, 0.025, BUDGET)
    rng = np.random.default_rng(int(voxel * 100))
    sizes = []
    for T in _random_poses(truth, points, 150, rng):
        max_range, margin = rng.choice([0.2, 1.0, 3.0, 6.0, 50.0]), rng.choice([0.0, 0.25, 1.0])
        expected = points[frustum_mask(points, T, K, width, height, max_range, margin)]
        got = index.crop(T, K, width, height, max_range, margin)
        assert got.shape == expected.shape and np.array_equal(_rows(got), _rows(expected)), (T, max_range, margin)
        np.testing.assert_array_equal(index.crop(T, K, width, height, max_range, margin), got)  # same order
        sizes.append(len(got))
    assert min(sizes) == 0 and max(sizes) > 0.9 * len(points)  # empty crops and near-whole ones were tested


def test_crop_order_is_the_index_order_every_time(real_map):
    """Two indexes of the same map crop the same points in the same order: the registrar's seeded
    subsample to the point budget picks the same points."""
    points, truth, K, width, height = real_map
    a, b = MapIndex(points, 0.5, 0.025, BUDGET), MapIndex(points.copy(), 0.5, 0.025, BUDGET)
    T = geo.invert(truth[0])
    np.testing.assert_array_equal(a.crop(T, K, width, height, 6.0, 0.25), b.crop(T, K, width, height, 6.0, 0.25))


def test_global_fallback_is_one_deterministic_downsample(real_map):
    points = real_map[0]
    a, b = MapIndex(points, 0.5, 0.025, BUDGET), MapIndex(points.copy(), 0.5, 0.025, BUDGET)
    np.testing.assert_array_equal(a.global_points, b.global_points)
    # the coarsest grid that keeps the budget: at least the budget, well under the map
    assert BUDGET <= len(a.global_points) < len(points) / 2
    small = MapIndex(points, 0.5, 0.025, 10 * len(points))  # a budget above the map: its finest grid
    assert len(small.global_points) == len(geo.voxel_downsample(points, 0.025))
    assert not a.global_points.flags.writeable and not a.points.flags.writeable  # shared by the frames


def test_bad_maps_are_refused_with_the_reason():
    with pytest.raises(ValueError, match=r"expected \(N, 3\) points with N > 0"):
        MapIndex(np.zeros((0, 3)), 0.5, 0.025, BUDGET)
    with pytest.raises(ValueError, match="1 of 2 points are not finite"):
        MapIndex(np.array([[0.0, 0, 0], [np.nan, 0, 0]]), 0.5, 0.025, BUDGET)
    with pytest.raises(ValueError, match="voxel_size 0"):
        MapIndex(np.zeros((3, 3)), 0.0, 0.025, BUDGET)
    with pytest.raises(ValueError, match="map_voxel_m"):
        MapIndex(np.array([[0.0, 0, 0], [1e9, 1e9, 1e9]]), 0.001, 0.025, BUDGET)


# --- LocalizerCore: map files, the global fallback, atomic replacement ------------------------------------
class _Registrar:
    """Records the cloud of each frame and fails it (the tests here are about the map, not the model)."""

    def __init__(self):
        self.clouds: list[np.ndarray] = []
        self.during = None  # called inside register, as a map arriving while a frame is registered

    def point_budget(self, max_points=None):
        return BUDGET

    def register(self, image, K, points, max_points=None, prior=None, prior_covariance=None):
        self.clouds.append(points)
        if self.during:
            self.during()
        return SimpleNamespace(
            success=False, reason="test", transform=np.eye(4), used_points=len(points), num_inliers=0,
            num_correspondences=0,
        )  # fmt: skip


def _core(**params) -> tuple[LocalizerCore, _Registrar]:
    registrar = _Registrar()
    return LocalizerCore(registrar, LocalizerParams(cloud_mode="map", **params)), registrar


def _map(core: LocalizerCore) -> MapIndex:
    assert core.map_index is not None
    return core.map_index


def _frame(K, width, height) -> Frame:
    return Frame(1, np.zeros((height, width, 3), np.uint8), K, width, height, None, "map")


def _write_pcd(path, points: np.ndarray, data: str) -> None:
    header = (
        f"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {len(points)}\nHEIGHT 1\n"
        f"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(points)}\nDATA {data}\n"
    )
    if data == "ascii":
        body = "".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in points.astype(np.float32).tolist()).encode()
    else:
        body = points.astype("<f4").tobytes()
    path.write_bytes(header.encode() + body)


def _write_ply(path, points: np.ndarray, fmt: str) -> None:
    header = f"ply\nformat {fmt} 1.0\nelement vertex {len(points)}\n"
    header += "property float x\nproperty float y\nproperty float z\nend_header\n"
    if fmt == "ascii":
        body = "".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in points.astype(np.float32).tolist()).encode()
    else:
        body = points.astype("<f4").tobytes()
    path.write_bytes(header.encode() + body)


@pytest.mark.parametrize(
    "name,write",
    [
        ("map.pcd", lambda p, x: _write_pcd(p, x, "ascii")),
        ("map.pcd", lambda p, x: _write_pcd(p, x, "binary")),
        ("map.ply", lambda p, x: _write_ply(p, x, "binary_little_endian")),
        ("map.ply", lambda p, x: _write_ply(p, x, "ascii")),
    ],
)
def test_map_file_loads_with_its_stats(tmp_path, real_map, name, write):
    points = real_map[0]  # float32 values (a PointCloud2's): written and read back exactly
    path = tmp_path / name
    write(path, np.vstack([points, [[np.nan, np.nan, np.nan]]]))  # an organized cloud's NaN point
    core, _ = _core()
    stats = core.load_map_file(path)
    assert (stats.source, stats.points, stats.dropped) == (str(path), len(points), 1)
    assert stats.load_s > 0 and stats.build_s > 0 and stats.cells == _map(core).cells
    assert str(len(points)) in stats.summary() and str(path) in stats.summary()
    np.testing.assert_array_equal(_rows(_map(core).points), _rows(points))
    assert core.map_frame == MAP_FILE_FRAME
    core, _ = _core(map_frame="world")
    core.load_map_file(path)
    assert core.map_frame == "world"


def test_map_file_errors_name_the_file_and_keep_the_old_map(tmp_path, real_map):
    points = real_map[0]
    core, _ = _core()
    core.set_map(points, "map")
    empty_pcd, empty_ply, nan_pcd = tmp_path / "empty.pcd", tmp_path / "empty.ply", tmp_path / "nan.pcd"
    _write_pcd(empty_pcd, np.zeros((0, 3)), "ascii")
    _write_ply(empty_ply, np.zeros((0, 3)), "binary_little_endian")
    _write_pcd(nan_pcd, np.full((4, 3), np.nan), "binary")
    (tmp_path / "map.las").write_bytes(b"LASF")
    cases = [
        (tmp_path / "missing.pcd", "does not exist"),
        (empty_pcd, "POINTS 0; expected at least one point"),
        (empty_ply, "0 vertices; expected at least one point"),
        (nan_pcd, "0 usable points of 4 spanning 0 m; expected a map of at least 100 finite points"),
        (tmp_path / "map.las", r"unknown extension '\.las'; expected \.npy, \.ply or \.pcd"),
    ]
    for path, reason in cases:
        with pytest.raises(ValueError, match=reason) as err:
            core.load_map_file(path)
        assert str(path) in str(err.value)
        assert len(_map(core).points) == len(points)  # the old map stays


PLY_XYZ = "property float x\nproperty float y\nproperty float z\nend_header\n"
PCD_HEAD = "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"


def _hostile_files(tmp_path, points) -> list:
    """(file, what the error must say) for broken map files, written here byte by byte."""
    body = points[:1000].astype("<f4").tobytes()
    files = {
        "empty.npy": b"",
        "text.ply": b"ply\nformat ascii 1.0\nelement vertex\n" + PLY_XYZ.encode(),
        "noformat.ply": b"ply\nelement vertex 3\n" + PLY_XYZ.encode() + b"0 0 0\n" * 3,
        "noname.ply": b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float\nend_header\n",
        "huge.ply": f"ply\nformat binary_little_endian 1.0\nelement vertex {10**15}\n{PLY_XYZ}".encode() + body,
        "huge_ascii.pcd": f"{PCD_HEAD}POINTS {10**12}\nDATA ascii\n0 0 0\n".encode(),
        "points.pcd": f"{PCD_HEAD}POINTS many\nDATA binary\n".encode() + body,
        "size.pcd": b"FIELDS x y z\nSIZE 4 four 4\nTYPE F F F\nPOINTS 1\nDATA binary\n" + body[:12],
        "negative.pcd": f"{PCD_HEAD}POINTS -5\nDATA binary\n".encode() + body,
        "few.pcd": f"{PCD_HEAD}POINTS 10\nDATA binary\n".encode() + body[: 10 * 12],
        "speck.pcd": f"{PCD_HEAD}POINTS 500\nDATA binary\n".encode() + np.full((500, 3), 1.0, "<f4").tobytes(),
    }
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    np.save(tmp_path / "strings.npy", np.array([["a", "b", "c"]] * 4))
    (tmp_path / "folder.ply").mkdir()
    return [
        (tmp_path / "empty.npy", "not a plain .npy array"),
        (tmp_path / "strings.npy", "a .npy of <U1; expected numbers"),
        (tmp_path / "text.ply", "'element vertex' is incomplete; expected"),
        (tmp_path / "noformat.ply", "PLY format None; expected ascii or binary"),
        (tmp_path / "noname.ply", "'property float' is incomplete"),
        (tmp_path / "huge.ply", f"declares {10**15} vertices of 12 bytes .* the file holds 12000 bytes"),
        (tmp_path / "huge_ascii.pcd", f"declares {10**12} ascii points"),
        (tmp_path / "points.pcd", "POINTS 'many' is not an integer"),
        (tmp_path / "size.pcd", "SIZE 'four' is not an integer"),
        (tmp_path / "negative.pcd", "POINTS is -5; expected a count >= 0"),
        (tmp_path / "few.pcd", "10 usable points of 10 spanning .* expected a map of at least 100"),
        (tmp_path / "speck.pcd", "500 usable points of 500 spanning 0 m"),
        (tmp_path / "folder.ply", "is a directory; expected a .npy, .ply or .pcd file"),
    ]


def test_broken_map_files_are_refused_before_anything_is_allocated(tmp_path, real_map):
    core, _ = _core()
    core.set_map(real_map[0], "map")
    for path, reason in _hostile_files(tmp_path, real_map[0]):
        with pytest.raises(ValueError, match=reason) as err:
            core.load_map_file(path)
        assert str(path) in str(err.value)
        assert len(_map(core).points) == len(real_map[0])  # the old map stays


def test_a_stray_point_is_dropped_and_a_big_file_is_read_only_as_far_as_its_header_says(tmp_path, real_map):
    points = real_map[0][:1000].astype(np.float32).astype(np.float64)
    stray = np.vstack([points, [[1e30, 0.0, 0.0]]])
    _write_pcd(tmp_path / "stray.pcd", stray, "binary")
    core, _ = _core()
    stats = core.load_map_file(tmp_path / "stray.pcd")
    assert (stats.points, stats.dropped) == (1000, 1)
    # a valid 1000-point header in front of a 2 GB (sparse) file: only the declared bytes are read
    big = tmp_path / "big.pcd"
    _write_pcd(big, points, "binary")
    with open(big, "r+b") as f:
        f.truncate(2**31)
    code = (
        "import resource, sys; from ca_i2p_core.localization.map_index import read_map; "
        f"p, _ = read_map({str(big)!r}); print(len(p), resource.getrusage(resource.RUSAGE_SELF).ru_maxrss // 1024)"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    count, peak_mib = map(int, run.stdout.split())
    assert count == 1000 and peak_mib < 1000, run.stderr


def test_global_fallback_is_the_same_cloud_every_frame(real_map):
    points, _, K, width, height = real_map
    core, registrar = _core()
    core.set_map(points, "map")
    for _ in range(2):
        core.process(_frame(K, width, height))  # no prior: the whole map
    assert registrar.clouds[0] is registrar.clouds[1] is _map(core).global_points


def test_a_new_map_replaces_the_old_atomically(real_map):
    """A map arriving while a frame is registered: that frame keeps the old map's crop, the next frame
    crops the new one; a bad map raises and leaves the map as it was."""
    points, truth, K, width, height = real_map
    old, new = points, points[::3]
    core, registrar = _core()
    core.set_map(old, "map")
    core.set_initial_pose(truth[0], "map")

    def crop_size(cloud):
        return int(frustum_mask(cloud, geo.invert(truth[0]), K, width, height, 6.0, 0.25).sum())

    registrar.during = lambda: core.set_map(new, "map")
    core.process(_frame(K, width, height))
    registrar.during = None
    assert len(registrar.clouds[0]) == crop_size(old) and len(_map(core).points) == len(new)
    assert core.prior_source == "initialpose"  # the same frame: the prior still holds
    core.process(_frame(K, width, height))
    assert len(registrar.clouds[1]) == crop_size(new)
    with pytest.raises(FrameError, match="not finite; expected finite points; the map was not replaced"):
        core.set_map(np.full((5, 3), np.inf), "map")
    assert len(_map(core).points) == len(new)
    core.set_map(new, "other")
    assert core.prior is None and core.prior_source == "none"  # a prior in another frame means nothing
