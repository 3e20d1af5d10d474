"""sensor_msgs/Image and CompressedImage <-> numpy: every encoding, padded rows, byte order, both flavours."""

from __future__ import annotations

import numpy as np
import pytest

from ca_i2p_core.data import SevenScenes
from msg_tools.errors import MessageError
from msg_tools.images import (
    ENCODINGS,
    compressed_to_numpy,
    image_to_numpy,
    image_to_rgb,
    numpy_to_compressed,
    numpy_to_image,
)
from msg_tools.typestore import TYPESTORE, make, serialize

FLAVORS = ("rosbags", "rclpy")


def random_image(encoding, h=7, w=5, seed=0):
    dtype, channels = ENCODINGS[encoding]
    rng = np.random.default_rng(seed)
    shape = (h, w) if channels == 1 else (h, w, channels)
    if np.dtype(dtype).kind == "f":
        return rng.normal(0, 100, shape).astype(dtype)
    return rng.integers(0, np.iinfo(dtype).max, shape, endpoint=True).astype(dtype)


@pytest.mark.parametrize("flavor", FLAVORS)
@pytest.mark.parametrize("big_endian", [False, True])
@pytest.mark.parametrize("pad", [0, 13])
@pytest.mark.parametrize("encoding", list(ENCODINGS))
def test_round_trip_every_encoding(encoding, pad, big_endian, flavor):
    a = random_image(encoding)
    dtype, channels = ENCODINGS[encoding]
    row = a.shape[1] * channels * np.dtype(dtype).itemsize
    msg = numpy_to_image(a, encoding, "cam", 5, flavor=flavor, step=row + pad, is_bigendian=big_endian)
    assert msg.step == row + pad and len(msg.data) == a.shape[0] * (row + pad)
    b = image_to_numpy(msg)
    assert b.dtype == a.dtype and b.shape == a.shape
    np.testing.assert_array_equal(b, a)


def test_reads_a_hand_built_padded_big_endian_mono16():
    values = np.array([[1, 258, 65535], [4096, 0, 7]], dtype=">u2")
    rows = [r.tobytes() + b"\xff\xff" for r in values]  # 2 bytes of padding a row
    Image = TYPESTORE.types["sensor_msgs/msg/Image"]
    msg = make(
        "sensor_msgs/msg/Image",
        header=make("std_msgs/msg/Header", stamp=make("builtin_interfaces/msg/Time", sec=0, nanosec=0), frame_id=""),
        height=2,
        width=3,
        encoding="mono16",
        is_bigendian=1,
        step=8,
        data=np.frombuffer(b"".join(rows), np.uint8),
    )
    assert isinstance(msg, Image)
    out = image_to_numpy(msg)
    assert out.dtype == np.uint16 and out.dtype.isnative
    np.testing.assert_array_equal(out, values.astype(np.uint16))


def test_rclpy_cdr_decodes_with_rosbags():
    """A message built as rclpy's class, serialized by rclpy, reads back through rosbags' type store."""
    a = random_image("bgra8", 11, 9)
    msg = numpy_to_image(a, "bgra8", "cam", 123, flavor="rclpy", step=9 * 4 + 3)
    assert type(msg).__module__.startswith("sensor_msgs.msg")
    back = TYPESTORE.deserialize_cdr(serialize(msg), "sensor_msgs/msg/Image")
    np.testing.assert_array_equal(image_to_numpy(back), a)
    np.testing.assert_array_equal(image_to_numpy(msg), a)


@pytest.fixture(scope="module")
def real_color(sevenscenes_root):
    return SevenScenes(sevenscenes_root, "redkitchen", "seq-01").frame(600).color


def test_to_rgb_from_bgr_rgba_mono(real_color):
    bgr = numpy_to_image(np.ascontiguousarray(real_color[:, :, ::-1]), "bgr8")
    np.testing.assert_array_equal(image_to_rgb(bgr), real_color)
    rgba = np.concatenate([real_color, np.full(real_color.shape[:2] + (1,), 255, np.uint8)], axis=2)
    np.testing.assert_array_equal(image_to_rgb(numpy_to_image(rgba, "rgba8")), real_color)
    gray = image_to_rgb(numpy_to_image(real_color[:, :, 1].copy(), "mono8"))
    assert gray.shape == real_color.shape and np.array_equal(gray[:, :, 0], real_color[:, :, 1])
    with pytest.raises(MessageError, match="16UC1"):
        image_to_rgb(numpy_to_image(np.zeros((2, 2), np.uint16), "16UC1"))


@pytest.mark.parametrize("flavor", FLAVORS)
def test_compressed_jpeg_and_png(real_color, sevenscenes_root, flavor):
    jpeg = numpy_to_compressed(real_color, "rgb8", "jpeg", "cam", 7, flavor=flavor)
    assert jpeg.format == "rgb8; jpeg compressed bgr8" and len(jpeg.data) < real_color.nbytes / 4
    out, enc = compressed_to_numpy(jpeg)
    mse = np.mean((out.astype(float) - real_color) ** 2)
    assert enc == "rgb8" and 10 * np.log10(255**2 / mse) > 30  # PSNR of a real image
    png, enc = compressed_to_numpy(numpy_to_compressed(real_color, "rgb8", "png", flavor=flavor))
    assert enc == "rgb8" and np.array_equal(png, real_color)
    depth = (SevenScenes(sevenscenes_root).depth(600) * 1000).astype(np.uint16)
    d, enc = compressed_to_numpy(numpy_to_compressed(depth, "mono16", "png", flavor=flavor))
    assert enc == "mono16" and np.array_equal(d, depth)


def test_bad_images_name_the_problem():
    good = numpy_to_image(np.zeros((4, 6, 3), np.uint8), "rgb8", "cam")
    bad = TYPESTORE.types["sensor_msgs/msg/Image"](good.header, 4, 6, "yuv422", 0, 18, good.data)
    with pytest.raises(MessageError, match=r"unknown image encoding 'yuv422'.*rgb8"):
        image_to_numpy(bad)
    short = TYPESTORE.types["sensor_msgs/msg/Image"](good.header, 4, 6, "rgb8", 0, 18, good.data[:-1])
    with pytest.raises(MessageError, match=r"71 bytes, expected height x step = 4 x 18 = 72"):
        image_to_numpy(short)
    narrow = TYPESTORE.types["sensor_msgs/msg/Image"](good.header, 4, 6, "rgb8", 0, 17, good.data[:68])
    with pytest.raises(MessageError, match="step 17 is smaller"):
        image_to_numpy(narrow)
    with pytest.raises(MessageError, match=r"shape \(4, 6\), expected .*3\)"):
        numpy_to_image(np.zeros((4, 6), np.uint8), "rgb8")
    with pytest.raises(MessageError, match="dtype float64, expected uint16"):
        numpy_to_image(np.zeros((4, 6)), "16UC1")
    with pytest.raises(MessageError, match="do not decode"):
        compressed_to_numpy(
            make(
                "sensor_msgs/msg/CompressedImage", header=good.header, format="jpeg", data=np.arange(50, dtype=np.uint8)
            )
        )
