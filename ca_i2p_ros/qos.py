"""QoS profiles of the node's topics, in one place (the replay tool and the tests use them too)."""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

INPUT_QOS = ("sensor", "reliable")


def input_qos(name: str) -> QoSProfile:
    """Camera / scan input: ``sensor`` (best effort, as camera drivers publish) or ``reliable``.

    A best-effort subscription also matches reliable publishers; ``reliable`` asks a reliable
    publisher to resend what was lost (it cannot match a best-effort publisher).
    """
    if name == "sensor":
        return qos_profile_sensor_data
    if name == "reliable":
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=5,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.VOLATILE,
        )
    raise ValueError(f"input_qos: unknown value {name!r}; expected one of {INPUT_QOS}")


def latched(depth: int = 1) -> QoSProfile:
    """Reliable + transient-local: a late subscriber still gets the last ``depth`` messages."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


def reliable(depth: int = 10) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )


MAP = latched(1)  # a prior map: published once, kept
POSE_WITH_COVARIANCE = latched(1)
STATUS = latched(1)
POSE = reliable(10)
INITIAL_POSE = reliable(10)  # as rviz publishes /initialpose
TF = reliable(100)  # tf2_ros's dynamic broadcaster
TF_STATIC = latched(100)  # tf2_ros's static broadcaster
DIAGNOSTICS = reliable(10)
DEBUG_IMAGE = reliable(1)
