"""sensor_msgs/PointCloud2 <-> numpy: layouts built by hand (any offsets, order, padding, byte order),
float64, rgb + intensity, organized clouds with NaNs, both flavours, and bad layouts."""

from __future__ import annotations

import numpy as np
import pytest

from msg_tools.errors import MessageError
from msg_tools.pointcloud import cloud_to_numpy, cloud_to_points, numpy_to_cloud
from msg_tools.typestore import TYPESTORE, header, make, serialize

FLOAT32, FLOAT64, UINT8, UINT16, UINT32 = 7, 8, 2, 4, 6


def hand_cloud(records: np.ndarray, fields, height=1, row_pad=0, big_endian=False, point_step=None):
    """A PointCloud2 whose data is the raw bytes of a numpy structured array (independent of numpy_to_cloud)."""
    point_step = point_step or records.dtype.itemsize
    width = records.size // height
    rows = records.view(np.uint8).reshape(height, width * records.dtype.itemsize)
    data = np.concatenate([rows, np.zeros((height, row_pad), np.uint8)], axis=1).reshape(-1)
    return make(
        "sensor_msgs/msg/PointCloud2",
        header=header("lidar", 42),
        height=height,
        width=width,
        fields=[make("sensor_msgs/msg/PointField", name=n, offset=o, datatype=d, count=1) for n, o, d in fields],
        is_bigendian=big_endian,
        point_step=point_step,
        row_step=width * point_step + row_pad,
        data=data,
        is_dense=False,
    )


@pytest.fixture
def pts():
    return np.random.default_rng(1).uniform(-10, 10, (500, 3))


@pytest.mark.parametrize("big_endian", [False, True])
def test_foreign_layout_z_y_x_with_gaps_and_row_padding(pts, big_endian):
    bo = ">" if big_endian else "<"
    dt = np.dtype(
        {
            "names": ["z", "ring", "y", "x"],
            "formats": [bo + "f4", bo + "u2", bo + "f4", bo + "f4"],
            "offsets": [2, 6, 12, 20],
            "itemsize": 32,
        }
    )
    rec = np.zeros(len(pts), dt)
    rec["x"], rec["y"], rec["z"], rec["ring"] = pts[:, 0], pts[:, 1], pts[:, 2], 7
    msg = hand_cloud(
        rec,
        [("z", 2, FLOAT32), ("ring", 6, UINT16), ("y", 12, FLOAT32), ("x", 20, FLOAT32)],
        height=5,
        row_pad=24,
        big_endian=big_endian,
    )
    cloud = cloud_to_numpy(msg, fields=("ring",))
    np.testing.assert_allclose(cloud.points, pts.astype(np.float32), rtol=0, atol=0)
    assert cloud.dropped == 0 and cloud.height == 5 and cloud.width == 100 and cloud.frame_id == "lidar"
    assert np.all(cloud.fields["ring"] == 7) and cloud.stamp_ns == 42


def test_float64_coordinates_keep_precision(pts):
    big = pts + 1e6  # float32 would lose centimetres here
    dt = np.dtype({"names": list("xyz"), "formats": ["<f8"] * 3, "offsets": [0, 8, 16], "itemsize": 32})
    rec = np.zeros(len(big), dt)
    rec["x"], rec["y"], rec["z"] = big.T
    out = cloud_to_points(hand_cloud(rec, [("x", 0, FLOAT64), ("y", 8, FLOAT64), ("z", 16, FLOAT64)]))
    np.testing.assert_array_equal(out, big)
    msg = numpy_to_cloud(big, dtype=np.float64)
    assert msg.point_step == 24 and [f.datatype for f in msg.fields] == [FLOAT64] * 3
    np.testing.assert_array_equal(cloud_to_points(msg), big)


@pytest.mark.parametrize("flavor", ["rosbags", "rclpy"])
def test_rgb_and_intensity_round_trip(pts, flavor):
    rng = np.random.default_rng(2)
    rgb = rng.integers(0, 256, (len(pts), 3), dtype=np.uint8)
    intensity = rng.uniform(0, 1, len(pts)).astype(np.float32)
    msg = numpy_to_cloud(pts, "map", 9, rgb=rgb, fields={"intensity": intensity}, point_step=32, flavor=flavor)
    assert msg.point_step == 32 and [f.name for f in msg.fields] == ["x", "y", "z", "rgb", "intensity"]
    cloud = cloud_to_numpy(msg, rgb=True, fields=("intensity",))
    np.testing.assert_allclose(cloud.points, pts, atol=1e-5)
    np.testing.assert_array_equal(cloud.rgb, rgb)
    np.testing.assert_array_equal(cloud.fields["intensity"], intensity)
    # PCL's packing: float32 field whose bits are 0x00RRGGBB
    back = TYPESTORE.deserialize_cdr(serialize(msg), "sensor_msgs/msg/PointCloud2")
    packed = np.frombuffer(back.data.tobytes(), np.uint8).reshape(-1, 32)[:, 12:16].copy().view("<u4").ravel()
    assert packed[0] == (int(rgb[0, 0]) << 16 | int(rgb[0, 1]) << 8 | int(rgb[0, 2]))


def test_separate_rgb_uint8_fields(pts):
    dt = np.dtype(
        {
            "names": ["x", "y", "z", "b", "g", "r"],
            "formats": ["<f4"] * 3 + ["u1"] * 3,
            "offsets": [0, 4, 8, 12, 13, 14],
            "itemsize": 16,
        }
    )
    rec = np.zeros(len(pts), dt)
    rec["x"], rec["y"], rec["z"] = pts.T
    rec["r"], rec["g"], rec["b"] = 10, 20, 30
    fields = [
        ("x", 0, FLOAT32),
        ("y", 4, FLOAT32),
        ("z", 8, FLOAT32),
        ("b", 12, UINT8),
        ("g", 13, UINT8),
        ("r", 14, UINT8),
    ]
    cloud = cloud_to_numpy(hand_cloud(rec, fields), rgb=True)
    assert np.all(cloud.rgb == [10, 20, 30])


def test_organized_cloud_with_nans_and_infs():
    rng = np.random.default_rng(3)
    grid = rng.uniform(0.5, 4, (48, 64, 3)).astype(np.float32)
    bad = rng.random((48, 64)) < 0.3
    grid[bad, 2] = np.nan
    grid[0, 0, 0] = np.inf
    bad[0, 0] = True
    msg = numpy_to_cloud(grid, "cam", flavor="rclpy")
    assert (msg.height, msg.width, msg.is_dense) == (48, 64, False)
    cloud = cloud_to_numpy(msg)
    assert cloud.dropped == int(bad.sum()) and len(cloud.points) == 48 * 64 - bad.sum()
    np.testing.assert_array_equal(cloud.valid.reshape(48, 64), ~bad)
    np.testing.assert_array_equal(cloud.points, grid[~bad].astype(np.float64))


def test_empty_cloud():
    msg = numpy_to_cloud(np.zeros((0, 3)), "map")
    assert cloud_to_points(msg).shape == (0, 3)


def _xyz(point_step=12, data_len=None, n=4):
    rec = np.zeros(n, np.dtype({"names": list("xyz"), "formats": ["<f4"] * 3, "offsets": [0, 4, 8], "itemsize": 12}))
    msg = hand_cloud(rec, [("x", 0, FLOAT32), ("y", 4, FLOAT32), ("z", 8, FLOAT32)])
    msg.point_step, msg.row_step = point_step, point_step * n
    if data_len is not None:
        msg.data = np.zeros(data_len, np.uint8)
    return msg


def test_bad_layouts_name_the_problem():
    with pytest.raises(MessageError, match=r"field 'z' ends at byte 12 but point_step is 10"):
        cloud_to_numpy(_xyz(point_step=10, data_len=40))
    with pytest.raises(MessageError, match=r"data has 47 bytes, expected height x row_step = 1 x 48"):
        cloud_to_numpy(_xyz(data_len=47))
    msg = _xyz()
    msg.fields = msg.fields[:2]
    with pytest.raises(MessageError, match=r"no field 'z'; fields are \['x', 'y'\]"):
        cloud_to_numpy(msg)
    with pytest.raises(MessageError, match="no colour field"):
        cloud_to_numpy(_xyz(), rgb=True)
    with pytest.raises(MessageError, match="point_step 8 is smaller than its fields"):
        numpy_to_cloud(np.zeros((3, 3)), point_step=8)
    with pytest.raises(MessageError, match=r"expected \(N, 3\)"):
        numpy_to_cloud(np.zeros((3, 4)))
