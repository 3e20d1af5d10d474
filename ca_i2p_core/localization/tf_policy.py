"""How the node's poses meet TF, without ROS: which transform goes on /tf for tf_mode (map -> camera, base,
odom, or the root of the camera's tree), the robot base's pose, the odometry prior's lookup, a scan-mode
pose moved into map_frame, and which features read /tf at all.

Everything reads a ``TransformBuffer`` filled from /tf and /tf_static. Lookups at an image stamp wait up to
tf_timeout_s: the transform for that stamp may arrive just after the image, on another topic.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from ca_i2p_core import geometry as geo
from ca_i2p_core.localization.covariance import offset_pose_covariance
from ca_i2p_core.localization.localizer_core import Outcome
from ca_i2p_core.localization.params import LocalizerParams
from ca_i2p_core.localization.tf_buffer import TransformBuffer, TransformError


def camera_frame_of(p: LocalizerParams, image_frame: str) -> str:
    """The camera's TF frame: camera_frame, else the image's frame_id."""
    return p.camera_frame or image_frame or "camera_optical_frame"


def tf_readers(p: LocalizerParams) -> list[str]:
    """What needs /tf and /tf_static (empty: the node does not subscribe to them): the TF modes with a base
    or odometry, the odometry prior, a scan's map_frame."""
    needs = (
        (f"tf_mode {p.tf_mode}", p.tf_mode in ("map_base", "map_odom", "auto")),
        ("odometry_prior", p.odometry_prior),
        ("map_frame in scan mode", p.cloud_mode == "scan" and bool(p.map_frame)),
    )
    return [what for what, on in needs if on]


def lookup_waiting(tf: TransformBuffer, target: str, source: str, stamp_ns: int, timeout_s: float) -> np.ndarray:
    """``T_target_source`` at ``stamp_ns``, waiting up to ``timeout_s`` for it; raises TransformError after."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return tf.lookup(target, source, stamp_ns)
        except TransformError:
            if time.monotonic() >= deadline:
                raise
            time.sleep(0.005)


def resolve_mode(p: LocalizerParams, tf: TransformBuffer, camera_frame: str) -> str:
    """tf_mode, with auto resolved by the root of the camera's TF tree (REP-105, never a second parent):
    map_odom when it is odom_frame, map_base when base_frame, map_camera when the camera has no parent,
    else map_root (map -> that root, e.g. a driver's camera_link above its optical frame)."""
    if p.tf_mode != "auto":
        return p.tf_mode
    root = tf.root(camera_frame)
    return {p.odom_frame: "map_odom", p.base_frame: "map_base"}.get(
        root, "map_camera" if root == camera_frame else "map_root"
    )


def map_transform(
    p: LocalizerParams, tf: TransformBuffer, mode: str, T_map_cam: np.ndarray, frames: tuple[str, str], stamp_ns: int
) -> tuple[np.ndarray, str] | None:
    """(T_map_child, child) to publish on /tf for the camera at ``T_map_cam`` in resolved ``mode``, ``frames``
    being (map frame, camera frame): the camera's pose composed with the inverse of the TF chain from the
    child down to the camera at the image stamp. None in map_root when the camera's tree already hangs
    under the map (someone else publishes it: another parent would make a loop). Raises TransformError
    when a transform it needs is missing."""
    map_frame, camera_frame = frames
    if mode == "map_camera":
        return T_map_cam, camera_frame
    if mode == "map_root":
        root = tf.root(camera_frame)
        if root == map_frame:
            return None
        return T_map_cam @ geo.invert(lookup_waiting(tf, root, camera_frame, stamp_ns, p.tf_timeout_s)), root
    T_base_cam = lookup_waiting(tf, p.base_frame, camera_frame, stamp_ns, p.tf_timeout_s)
    T_map_base = T_map_cam @ geo.invert(T_base_cam)
    if mode == "map_base":
        return T_map_base, p.base_frame
    T_odom_base = lookup_waiting(tf, p.odom_frame, p.base_frame, stamp_ns, p.tf_timeout_s)
    return T_map_base @ geo.invert(T_odom_base), p.odom_frame


def base_pose(
    p: LocalizerParams, tf: TransformBuffer, T_map_cam: np.ndarray, cov: np.ndarray, camera_frame: str, stamp_ns: int
) -> tuple[np.ndarray, np.ndarray] | None:
    """(T_map_base, its 6x6 covariance) of base_frame for the camera at ``T_map_cam`` with ``cov``, as
    amcl_pose; None for a bare camera (base_frame is not on TF). Raises TransformError when base -> camera
    is missing at the stamp."""
    if p.base_frame not in tf.frames():
        return None
    T_cam_base = geo.invert(lookup_waiting(tf, p.base_frame, camera_frame, stamp_ns, p.tf_timeout_s))
    return T_map_cam @ T_cam_base, offset_pose_covariance(cov, T_map_cam[:3, :3], T_cam_base[:3, 3])


def odometry(p: LocalizerParams, tf: TransformBuffer, camera_frame: str, stamp_ns: int) -> np.ndarray | None:
    """odom_frame -> the camera at the image stamp (odometry_prior), None where /tf does not have it: the
    prior then grows with time. Waits only once odom_frame is on /tf: a camera without odometry never waits."""
    if not p.odometry_prior or p.odom_frame not in tf.frames():
        return None
    try:
        return lookup_waiting(tf, p.odom_frame, camera_frame, stamp_ns, p.tf_timeout_s)
    except TransformError:
        return None


def into_map_frame(p: LocalizerParams, tf: TransformBuffer, out: Outcome) -> Outcome:
    """Scan mode with a map_frame other than the scan's frame: the pose (and its covariance) moved through
    TF, map_frame -> the scan's frame at the image stamp, so it is in the frame it is published in;
    without that transform the frame gets no pose (a relabelled one would be wrong)."""
    elsewhere = p.cloud_mode == "scan" and p.map_frame and out.cloud_frame not in ("", p.map_frame)
    if not elsewhere or not out.success or out.T_cloud_cam is None:
        return out
    try:
        T_map_cloud = lookup_waiting(tf, p.map_frame, out.cloud_frame, out.stamp_ns, p.tf_timeout_s)
    except TransformError as err:
        reason = f"map_frame {p.map_frame!r}: no transform from the scan's frame {out.cloud_frame!r}: {err}"
        return dataclasses.replace(out, success=False, reason=reason, kind="tf", T_cloud_cam=None)
    M = np.zeros((6, 6))
    M[:3, :3] = M[3:, 3:] = T_map_cloud[:3, :3]  # position and rotation perturbation turn alike
    cov = None if out.covariance is None else M @ out.covariance @ M.T
    return dataclasses.replace(out, T_cloud_cam=T_map_cloud @ out.T_cloud_cam, covariance=cov, cloud_frame=p.map_frame)
