"""Pose, PoseStamped, PoseWithCovariance(Stamped), Transform(Stamped) <-> 4x4 (+ 6x6 covariance).

Covariances are row-major 6x6 in ROS order (x, y, z, rotation about x, y, z), the same order as
``RegistrationResult.covariance``. Quaternions are normalised on the way in; a zero quaternion is an
error. Readers duck-type: any message with ``position``/``orientation`` (or ``translation``/``rotation``),
possibly nested under ``.pose`` or ``.transform``, works in either flavour.
"""

from __future__ import annotations

import numpy as np

from ca_i2p_core import geometry as geo
from msg_tools.errors import MessageError
from msg_tools.typestore import float_array, header, make, msgtype_of, stamp_to_ns


def _core(msg):
    """Unwrap PoseStamped / PoseWithCovariance(Stamped) / TransformStamped to the Pose / Transform."""
    while True:
        if hasattr(msg, "orientation") or hasattr(msg, "rotation"):
            return msg
        inner = getattr(msg, "pose", None)
        inner = getattr(msg, "transform", None) if inner is None else inner
        if inner is None:
            raise MessageError(f"{msgtype_of(msg)}: not a pose or transform message")
        msg = inner


def pose_to_matrix(msg) -> np.ndarray:
    """Any pose or transform message -> 4x4 (the pose of the child frame in the header's frame)."""
    core = _core(msg)
    if hasattr(core, "orientation"):
        p, q = core.position, core.orientation
    else:
        p, q = core.translation, core.rotation
    try:
        R = geo.quat_to_matrix([q.w, q.x, q.y, q.z])
    except geo.GeometryError as err:
        raise MessageError(f"{msgtype_of(msg)}: {err}") from None
    t = [float(p.x), float(p.y), float(p.z)]
    if not np.all(np.isfinite(t)):
        raise MessageError(f"{msgtype_of(msg)}: translation {t} is not finite")
    return geo.make_pose(R, t)


def covariance_of(msg) -> np.ndarray:
    """PoseWithCovariance(Stamped) -> 6x6 covariance."""
    inner = msg
    while not hasattr(inner, "covariance"):
        inner = getattr(inner, "pose", None)
        if inner is None:
            raise MessageError(f"{msgtype_of(msg)}: has no covariance")
    return np.asarray(inner.covariance, dtype=np.float64).reshape(6, 6).copy()


def stamp_of(msg) -> int:
    return stamp_to_ns(msg.header.stamp)


def _validated(T, flavor: str):
    """Translation (x, y, z) and a Quaternion message of a validated 4x4 rigid transform."""
    try:
        T = geo.validate_pose(T, atol=1e-3)
    except geo.GeometryError as err:
        raise MessageError(str(err)) from None
    w, x, y, z = geo.matrix_to_quat(T[:3, :3])
    q = make("geometry_msgs/msg/Quaternion", flavor, x=float(x), y=float(y), z=float(z), w=float(w))
    return {k: float(v) for k, v in zip("xyz", T[:3, 3], strict=True)}, q


def matrix_to_pose(T, flavor: str = "rosbags"):
    t, q = _validated(T, flavor)
    return make("geometry_msgs/msg/Pose", flavor, position=make("geometry_msgs/msg/Point", flavor, **t), orientation=q)


def matrix_to_transform(T, flavor: str = "rosbags"):
    t, q = _validated(T, flavor)
    return make(
        "geometry_msgs/msg/Transform", flavor, translation=make("geometry_msgs/msg/Vector3", flavor, **t), rotation=q
    )


def pose_stamped(T, frame_id: str, stamp_ns: int, flavor: str = "rosbags"):
    return make(
        "geometry_msgs/msg/PoseStamped",
        flavor,
        header=header(frame_id, stamp_ns, flavor),
        pose=matrix_to_pose(T, flavor),
    )


def pose_with_covariance_stamped(T, covariance, frame_id: str, stamp_ns: int, flavor: str = "rosbags"):
    cov = np.asarray(covariance, dtype=np.float64)
    if cov.shape != (6, 6) or not np.all(np.isfinite(cov)):
        raise MessageError(f"covariance: expected a finite 6x6 matrix, got shape {cov.shape}")
    inner = make(
        "geometry_msgs/msg/PoseWithCovariance", flavor, pose=matrix_to_pose(T, flavor), covariance=float_array(cov, 36)
    )
    return make(
        "geometry_msgs/msg/PoseWithCovarianceStamped", flavor, header=header(frame_id, stamp_ns, flavor), pose=inner
    )


def odometry(T, covariance, frame_id: str, child_frame_id: str, stamp_ns: int, flavor: str = "rosbags"):
    """nav_msgs/Odometry of a pose with its covariance; the twist is unknown (covariance[0] = -1, REP 145's
    convention for "not measured")."""
    inner = pose_with_covariance_stamped(T, covariance, frame_id, stamp_ns, flavor).pose
    twist_cov = np.zeros(36)
    twist_cov[0] = -1.0
    twist = make("geometry_msgs/msg/TwistWithCovariance", flavor, covariance=float_array(twist_cov, 36))
    return make(
        "nav_msgs/msg/Odometry",
        flavor,
        header=header(frame_id, stamp_ns, flavor),
        child_frame_id=str(child_frame_id),
        pose=inner,
        twist=twist,
    )


def transform_stamped(T, frame_id: str, child_frame_id: str, stamp_ns: int, flavor: str = "rosbags"):
    """T = T_frame_child: the child frame's pose in ``frame_id`` (tf's convention)."""
    return make(
        "geometry_msgs/msg/TransformStamped",
        flavor,
        header=header(frame_id, stamp_ns, flavor),
        child_frame_id=str(child_frame_id),
        transform=matrix_to_transform(T, flavor),
    )
