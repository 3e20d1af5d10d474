"""PLY / PCD / NPY readers on real 7-Scenes points, files written byte by byte here (not by the reader)."""

from __future__ import annotations

import numpy as np
import pytest

from ca_i2p_core import geometry
from ca_i2p_core.cloud_io import CloudFormatError, read_cloud
from ca_i2p_core.data.frames import read_depth


@pytest.fixture(scope="module")
def real_points(sevenscenes_root):
    depth = read_depth(sevenscenes_root / "redkitchen/seq-01/frame-000000.depth.png", 1000.0, 6.0)
    pts, _ = geometry.backproject(depth, geometry.intrinsics(585, 585, 320, 240))
    return pts[::97].astype(np.float32)  # a few thousand real points


def _ply_header(fmt, n, props):
    lines = ["ply", f"format {fmt} 1.0", "comment written by the test", f"element vertex {n}"]
    lines += [f"property {t} {name}" for name, t in props]
    lines += ["element face 1", "property list uchar int vertex_indices", "end_header"]
    return ("\n".join(lines) + "\n").encode()


@pytest.mark.parametrize("fmt,order", [("binary_little_endian", "<"), ("binary_big_endian", ">")])
def test_binary_ply_with_extra_properties(tmp_path, real_points, fmt, order):
    props = [("x", "float"), ("y", "float"), ("z", "float"), ("red", "uchar"), ("intensity", "double")]
    rec = np.zeros(
        len(real_points),
        dtype=[
            ("x", order + "f4"),
            ("y", order + "f4"),
            ("z", order + "f4"),
            ("red", "u1"),
            ("intensity", order + "f8"),
        ],
    )
    rec["x"], rec["y"], rec["z"] = real_points.T
    rec["red"], rec["intensity"] = 7, 0.5
    face = np.array([3], "u1").tobytes() + np.array([0, 1, 2], order + "i4").tobytes()
    path = tmp_path / "cloud.ply"
    path.write_bytes(_ply_header(fmt, len(rec), props) + rec.tobytes() + face)
    np.testing.assert_array_equal(read_cloud(path), real_points.astype(np.float64))


def test_ascii_ply_and_truncated_ply(tmp_path, real_points):
    pts = real_points[:50]
    body = "".join(f"{x:.6f} {y:.6f} {z:.6f} 255\n" for x, y, z in pts) + "3 0 1 2\n"
    path = tmp_path / "cloud.ply"
    path.write_bytes(
        _ply_header("ascii", 50, [("x", "float"), ("y", "float"), ("z", "float"), ("alpha", "uchar")]) + body.encode()
    )
    np.testing.assert_allclose(read_cloud(path), pts, atol=1e-6)
    good = _ply_header("binary_little_endian", 50, [("x", "float"), ("y", "float"), ("z", "float")])
    path.write_bytes(good + pts.astype("<f4").tobytes()[:-10])
    with pytest.raises(CloudFormatError, match="truncated"):
        read_cloud(path)


def test_pcd_ascii_and_binary(tmp_path, real_points):
    n = len(real_points)
    header = (
        "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 1 1 1 1\n"
        f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA binary\n"
    )
    rec = np.zeros(n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4")])
    rec["x"], rec["y"], rec["z"] = real_points.T
    path = tmp_path / "cloud.pcd"
    path.write_bytes(header.encode() + rec.tobytes())
    np.testing.assert_array_equal(read_cloud(path), real_points.astype(np.float64))
    body = "".join(f"{x:.6f} {y:.6f} {z:.6f} 0\n" for x, y, z in real_points[:20])
    path.write_text(header.replace(f"POINTS {n}", "POINTS 20").replace("binary", "ascii") + body)
    np.testing.assert_allclose(read_cloud(path), real_points[:20], atol=1e-6)
    path.write_text(header.replace("binary", "binary_compressed"))
    with pytest.raises(CloudFormatError, match="binary_compressed"):
        read_cloud(path)


def test_npy_and_bad_files(tmp_path, real_points):
    path = tmp_path / "cloud.npy"
    np.save(path, np.hstack([real_points, np.ones((len(real_points), 1), np.float32)]))
    np.testing.assert_array_equal(read_cloud(path), real_points.astype(np.float64))
    with pytest.raises(CloudFormatError, match="does not exist"):
        read_cloud(tmp_path / "missing.ply")
    (tmp_path / "c.xyz").write_text("1 2 3\n")
    with pytest.raises(CloudFormatError, match="expected .npy, .ply or .pcd"):
        read_cloud(tmp_path / "c.xyz")
    (tmp_path / "noz.pcd").write_text("FIELDS x y\nSIZE 4 4\nTYPE F F\nCOUNT 1 1\nPOINTS 1\nDATA ascii\n1 2\n")
    with pytest.raises(CloudFormatError, match="no z field"):
        read_cloud(tmp_path / "noz.pcd")
