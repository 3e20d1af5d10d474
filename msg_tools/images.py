"""sensor_msgs/Image and sensor_msgs/CompressedImage <-> numpy.

Arrays keep the message's channel order (an ``rgb8`` image is (H, W, 3) RGB, ``bgr8`` is BGR);
``to_rgb`` converts any 8-bit colour or mono image to RGB for the model. Rows are read with the
message's ``step`` (padding skipped) and byte order (``is_bigendian``).
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from ca_i2p_core.config import BagConfig
from msg_tools.errors import MessageError
from msg_tools.typestore import byte_buffer, bytes_field, header, make, msgtype_of

# encoding -> (numpy dtype, channels)
ENCODINGS = {
    "rgb8": (np.uint8, 3),
    "bgr8": (np.uint8, 3),
    "rgba8": (np.uint8, 4),
    "bgra8": (np.uint8, 4),
    "mono8": (np.uint8, 1),
    "8UC1": (np.uint8, 1),
    "8UC3": (np.uint8, 3),
    "mono16": (np.uint16, 1),
    "16UC1": (np.uint16, 1),
    "32FC1": (np.float32, 1),
    "64FC1": (np.float64, 1),
}
COMPRESSED_FORMATS = ("jpeg", "png")


def _encoding(encoding: str, what: str) -> tuple[np.dtype, int]:
    if encoding not in ENCODINGS:
        raise MessageError(f"{what}: unknown image encoding {encoding!r}; expected one of {list(ENCODINGS)}")
    dtype, channels = ENCODINGS[encoding]
    return np.dtype(dtype), channels


def image_to_numpy(msg) -> np.ndarray:
    """Image message -> (H, W) or (H, W, C) array in the message's encoding (a copy, native byte order)."""
    what = f"{msgtype_of(msg)} (encoding {msg.encoding!r}, {msg.width}x{msg.height})"
    dtype, channels = _encoding(msg.encoding, what)
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    row_bytes = w * channels * dtype.itemsize
    if step < row_bytes:
        raise MessageError(f"{what}: step {step} is smaller than width x channels x bytes = {row_bytes}")
    data = byte_buffer(msg.data, what)
    if data.size != h * step:
        raise MessageError(f"{what}: data has {data.size} bytes, expected height x step = {h} x {step} = {h * step}")
    rows = data.reshape(h, step)[:, :row_bytes]
    order: Literal[">", "<"] = ">" if msg.is_bigendian else "<"
    pixels = np.ascontiguousarray(rows).view(dtype.newbyteorder(order)).astype(dtype)  # astype: native, copy
    return pixels.reshape((h, w) if channels == 1 else (h, w, channels))


def numpy_to_image(
    array: np.ndarray,
    encoding: str,
    frame_id: str = "",
    stamp_ns: int = 0,
    flavor: str = "rosbags",
    step: int | None = None,
    is_bigendian: bool = False,
):
    """(H, W[, C]) array -> Image message; ``step`` larger than a row pads each row with zeros."""
    what = f"image for encoding {encoding!r}"
    dtype, channels = _encoding(encoding, what)
    array = np.asarray(array)
    shape = array.shape
    if array.ndim == 2:
        array = array[:, :, None]
    if array.ndim != 3 or array.shape[2] != channels:
        raise MessageError(
            f"{what}: array shape {shape}, expected (H, W, {channels})" + (" or (H, W)" if channels == 1 else "")
        )
    if array.dtype != dtype:
        raise MessageError(f"{what}: array dtype {array.dtype}, expected {dtype}")
    h, w = array.shape[:2]
    row_bytes = w * channels * dtype.itemsize
    step = row_bytes if step is None else int(step)
    if step < row_bytes:
        raise MessageError(f"{what}: step {step} is smaller than one row ({row_bytes} bytes)")
    pixels = array.astype(dtype.newbyteorder(">" if is_bigendian else "<"), copy=False)
    if step == row_bytes:
        buf = np.ascontiguousarray(pixels).tobytes()
    else:
        padded = np.zeros((h, step), dtype=np.uint8)
        padded[:, :row_bytes] = np.ascontiguousarray(pixels).view(np.uint8).reshape(h, row_bytes)
        buf = padded.tobytes()
    return make(
        "sensor_msgs/msg/Image",
        flavor,
        header=header(frame_id, stamp_ns, flavor),
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=int(bool(is_bigendian)),
        step=step,
        data=bytes_field(buf, flavor),
    )


def to_rgb(array: np.ndarray, encoding: str) -> np.ndarray:
    """An 8-bit image array in ``encoding`` -> (H, W, 3) uint8 RGB."""
    import cv2

    conversions = {
        "rgb8": None,
        "8UC3": None,
        "bgr8": cv2.COLOR_BGR2RGB,
        "rgba8": cv2.COLOR_RGBA2RGB,
        "bgra8": cv2.COLOR_BGRA2RGB,
        "mono8": cv2.COLOR_GRAY2RGB,
        "8UC1": cv2.COLOR_GRAY2RGB,
    }
    if encoding not in conversions:
        raise MessageError(f"cannot convert encoding {encoding!r} to rgb8; expected one of {list(conversions)}")
    code = conversions[encoding]
    return np.ascontiguousarray(array) if code is None else cv2.cvtColor(array, code)


def image_to_rgb(msg) -> np.ndarray:
    """Image message (rgb8, bgr8, rgba8, bgra8, mono8) -> (H, W, 3) uint8 RGB."""
    return to_rgb(image_to_numpy(msg), msg.encoding)


def numpy_to_compressed(
    array: np.ndarray,
    encoding: str,
    fmt: str = "jpeg",
    frame_id: str = "",
    stamp_ns: int = 0,
    flavor: str = "rosbags",
    jpeg_quality: int | None = None,
):
    """rgb8 / bgr8 / mono8 (jpeg, png) or mono16 (png) array -> CompressedImage.

    ``format`` follows image_transport's compressed plugin: ``"<encoding>; <fmt> compressed <stored>"``.
    """
    import cv2

    if fmt not in COMPRESSED_FORMATS:
        raise MessageError(f"unknown compressed format {fmt!r}; expected one of {COMPRESSED_FORMATS}")
    allowed = ("rgb8", "bgr8", "mono8") + (("mono16", "16UC1") if fmt == "png" else ())
    if encoding not in allowed:
        raise MessageError(f"cannot {fmt}-compress encoding {encoding!r}; expected one of {allowed}")
    array = np.asarray(array)
    stored = "bgr8" if encoding in ("rgb8", "bgr8") else encoding
    pixels = cv2.cvtColor(array, cv2.COLOR_RGB2BGR) if encoding == "rgb8" else array
    quality = BagConfig().jpeg_quality if jpeg_quality is None else int(jpeg_quality)
    params = [cv2.IMWRITE_JPEG_QUALITY, quality] if fmt == "jpeg" else []
    ok, buf = cv2.imencode(".jpg" if fmt == "jpeg" else ".png", pixels, params)
    if not ok:
        raise MessageError(f"OpenCV could not {fmt}-encode an array of shape {array.shape}, dtype {array.dtype}")
    return make(
        "sensor_msgs/msg/CompressedImage",
        flavor,
        header=header(frame_id, stamp_ns, flavor),
        format=f"{encoding}; {fmt} compressed {stored}",
        data=bytes_field(buf.tobytes(), flavor),
    )


def compressed_to_numpy(msg) -> tuple[np.ndarray, str]:
    """CompressedImage -> (array, encoding); colour comes back in the encoding named by ``format``
    (``rgb8`` or ``bgr8``, bgr8 when the format names none)."""
    import cv2

    fmt = str(msg.format)
    what = f"{msgtype_of(msg)} (format {fmt!r})"
    if not any(k in fmt.lower() for k in ("jpeg", "jpg", "png")):
        raise MessageError(f"{what}: unknown compressed format; expected jpeg or png")
    data = byte_buffer(msg.data, what)
    pixels = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if pixels is None:
        raise MessageError(f"{what}: {data.size} bytes do not decode as an image")
    original = fmt.split(";")[0].strip() if ";" in fmt else ""
    if pixels.ndim == 2:
        return pixels, ("mono16" if pixels.dtype == np.uint16 else "mono8")
    if pixels.shape[2] == 4:
        return pixels, "bgra8"
    if original == "rgb8":
        return cv2.cvtColor(pixels, cv2.COLOR_BGR2RGB), "rgb8"
    return pixels, "bgr8"
