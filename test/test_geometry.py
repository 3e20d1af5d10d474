"""SE(3), quaternions, projection, depth conversion and the voxel grid."""

import numpy as np
import pytest

from ca_i2p_core import geometry as geo


def random_pose(rng):
    return geo.make_pose(geo.quat_to_matrix(rng.normal(size=4)), rng.normal(size=3))


def test_invert_compose_and_quaternion_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(20):
        A, B = random_pose(rng), random_pose(rng)
        assert np.allclose(geo.compose(A, geo.invert(A)), np.eye(4))
        assert np.allclose(geo.compose(A, B), A @ B)
        q = geo.matrix_to_quat(A[:3, :3])
        assert q[0] >= 0 and np.allclose(geo.quat_to_matrix(q), A[:3, :3])
        assert np.allclose(geo.quat_to_matrix(geo.matrix_to_quat(A[:3, :3], "xyzw"), "xyzw"), A[:3, :3])
    assert np.allclose(geo.quat_to_matrix([2, 0, 0, 0]), np.eye(3))  # normalised first
    with pytest.raises(geo.GeometryError, match="zero"):
        geo.quat_to_matrix([0, 0, 0, 0])
    with pytest.raises(geo.GeometryError, match="not orthonormal"):
        geo.validate_pose(np.diag([1.0, 2.0, 1.0, 1.0]))
    R = geo.quat_to_matrix([1, 0.1, 0.2, 0.3]) + 3e-4
    assert np.abs(geo.nearest_rotation(R) @ geo.nearest_rotation(R).T - np.eye(3)).max() < 1e-12


def test_project_backproject_round_trip_and_frustum():
    K = geo.intrinsics(585, 585, 320, 240)
    depth = np.zeros((480, 640), np.float32)
    depth[100:200, 300:400] = 2.0
    pts, pix = geo.backproject(depth, K)
    uv, z = geo.project(pts, K)
    assert np.allclose(uv, pix) and np.allclose(z, 2.0)
    cam = np.array([[0, 0, 1.0], [0, 0, -1.0], [10, 0, 1.0]])
    assert geo.visible(cam, K, 640, 480).tolist() == [True, False, False]


def test_depth_to_meters_invalid_values():
    raw = np.array([[0, 65535, 1500, 7000]], np.uint16)
    assert geo.depth_to_meters(raw, 1000.0).tolist() == [[0.0, 0.0, 1.5, 0.0]]


def test_voxel_downsample_means_per_voxel():
    rng = np.random.default_rng(1)
    pts = rng.uniform(-1, 1, size=(5000, 3))
    colors = rng.uniform(size=(5000, 3))
    down, dcol = geo.voxel_downsample(pts, 0.25, colors)
    keys = np.floor(pts / 0.25).astype(int)
    uniq, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    ref = np.stack([pts[inv == i].mean(axis=0) for i in range(len(uniq))])
    assert len(down) == len(uniq) and np.allclose(down, ref)
    assert np.allclose(dcol[3], colors[inv == 3].mean(axis=0))
    with pytest.raises(ValueError):
        geo.voxel_downsample(pts, 0.0)


def test_random_subset_is_sorted_unique_and_seeded():
    a = geo.random_subset(1000, 100, 7)
    assert len(a) == 100 and len(np.unique(a)) == 100 and np.all(np.diff(a) > 0)
    assert np.array_equal(a, geo.random_subset(1000, 100, 7))
    assert not np.array_equal(a, geo.random_subset(1000, 100, 8))
    assert np.array_equal(geo.random_subset(5, 100, 7), np.arange(5))
