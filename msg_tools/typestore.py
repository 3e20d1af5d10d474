"""The ROS 2 Jazzy type store and the two message flavours msg_tools speaks.

Messages come in two flavours with the same field names: rosbags' dataclasses (``uint8[]`` fields are
numpy arrays; what bags decode to) and rclpy's generated classes (``uint8[]`` fields are
``array.array``; what a node receives). Readers here duck-type on field names and accept both;
builders take ``flavor="rosbags"`` (default) or ``"rclpy"``. rclpy's classes are imported only when
that flavour is asked for, so this package imports without ROS installed.
"""

from __future__ import annotations

import array
import importlib

import numpy as np
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore

from ca_i2p_core.units import NS_PER_S
from msg_tools.errors import MessageError

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
FLAVORS = ("rosbags", "rclpy")


def _rclpy_msgtype(msg) -> str | None:
    parts = type(msg).__module__.split(".")  # rclpy: sensor_msgs.msg._image
    return f"{parts[0]}/msg/{type(msg).__name__}" if len(parts) == 3 and parts[1] == "msg" else None


def msgtype_of(msg) -> str:
    """``pkg/msg/Name`` of a rosbags or rclpy message; other duck-typed objects (e.g. mcap_ros2's
    decoded messages) give their class name."""
    return getattr(type(msg), "__msgtype__", None) or _rclpy_msgtype(msg) or type(msg).__name__


def flavor_of(msg) -> str:
    if getattr(type(msg), "__msgtype__", None):
        return "rosbags"
    if _rclpy_msgtype(msg):
        return "rclpy"
    raise MessageError(f"{type(msg).__name__} is neither a rosbags nor an rclpy message")


def message_class(msgtype: str, flavor: str = "rosbags"):
    if flavor == "rosbags":
        try:
            return TYPESTORE.types[msgtype]
        except KeyError:
            raise MessageError(f"unknown message type {msgtype!r} in the ROS 2 Jazzy type store") from None
    if flavor == "rclpy":
        pkg, _, name = msgtype.split("/")
        return getattr(importlib.import_module(f"{pkg}.msg"), name)
    raise MessageError(f"unknown message flavour {flavor!r}; expected one of {FLAVORS}")


def make(msgtype: str, flavor: str = "rosbags", **fields):
    """Build a message; rosbags' dataclasses need every field, rclpy's accept the same keywords."""
    return message_class(msgtype, flavor)(**fields)


def byte_buffer(data, what: str) -> np.ndarray:
    """A ``uint8[]`` field (numpy array, array.array, bytes, list) as a flat uint8 array, no copy if possible."""
    if isinstance(data, np.ndarray):
        return data.reshape(-1).view(np.uint8) if data.dtype.itemsize == 1 else data.reshape(-1)
    if isinstance(data, (bytes, bytearray, memoryview, array.array)):
        return np.frombuffer(data, dtype=np.uint8)
    try:
        return np.asarray(data, dtype=np.uint8).reshape(-1)
    except (TypeError, ValueError) as err:
        raise MessageError(f"{what}: expected a byte buffer, got {type(data).__name__} ({err})") from None


def bytes_field(buf: np.ndarray | bytes, flavor: str):
    """Value for a ``uint8[]`` field: one buffer assignment, never element by element."""
    if flavor == "rosbags":
        return (
            np.frombuffer(buf, dtype=np.uint8)
            if isinstance(buf, (bytes, bytearray))
            else np.ascontiguousarray(buf).reshape(-1).view(np.uint8)
        )
    return buf if isinstance(buf, bytes) else np.ascontiguousarray(buf).tobytes()


def float_sequence(values, flavor: str):
    """Value for a ``float64[]`` field (e.g. CameraInfo.d)."""
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    return values.copy() if flavor == "rosbags" else array.array("d", values.tobytes())


def float_array(values, size: int) -> np.ndarray:
    """Value for a fixed ``float64[size]`` field (numpy in both flavours)."""
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    if values.size != size:
        raise MessageError(f"expected {size} values for a float64[{size}] field, got {values.size}")
    return values.copy()


def stamp_to_ns(stamp) -> int:
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def time_msg(stamp_ns: int, flavor: str = "rosbags"):
    sec, nanosec = divmod(int(stamp_ns), NS_PER_S)
    return make("builtin_interfaces/msg/Time", flavor, sec=sec, nanosec=nanosec)


def header(frame_id: str, stamp_ns: int, flavor: str = "rosbags"):
    return make("std_msgs/msg/Header", flavor, stamp=time_msg(stamp_ns, flavor), frame_id=str(frame_id))


def serialize(msg) -> bytes | memoryview:
    """CDR bytes of a message of either flavour (what rosbag2 stores and DDS sends)."""
    if flavor_of(msg) == "rosbags":
        return TYPESTORE.serialize_cdr(msg, msgtype_of(msg))
    from rclpy.serialization import serialize_message

    return serialize_message(msg)


def deserialize(data: bytes | memoryview, msgtype: str):
    """CDR bytes -> rosbags message object."""
    try:
        return TYPESTORE.deserialize_cdr(data, msgtype)
    except SerdeError as err:
        raise MessageError(f"could not decode {len(data)} CDR bytes as {msgtype}: {err}") from None
