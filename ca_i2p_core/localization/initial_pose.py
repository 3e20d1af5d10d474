"""An operator's initial pose (amcl's ``initial_pose.*`` parameters, RViz's /initialpose, robot_localization's
set_pose) as a camera prior.

Operators give the robot's pose (base_frame in the map), usually planar: x, y, yaw. The registration
needs the camera's pose and its covariance; the camera sits on the base at the base -> camera transform,
and for a bare camera without one, base_frame is taken as the camera's body frame (REP-103: x forward,
y left, z up), whose optical frame (x right, y down, z forward) is a fixed rotation of it. In the TF modes
without a base (map_camera, map_root) a pose sent on a topic is the camera's own.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ca_i2p_core import geometry as geo
from ca_i2p_core.localization.covariance import offset_pose_covariance
from ca_i2p_core.localization.frame import FrameError
from ca_i2p_core.localization.params import LocalizerParams
from ca_i2p_core.localization.tf_buffer import TransformError

# REP-103 body frame -> camera optical frame: optical z is body x, optical x is body -y, optical y is body -z
R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
T_BODY_OPTICAL = geo.make_pose(R_BODY_OPTICAL, np.zeros(3))


def planar_pose(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    """T_map_base of a robot at (x, y, z) turned ``yaw`` rad about the map's z axis."""
    c, s = np.cos(yaw), np.sin(yaw)
    return geo.make_pose(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), [x, y, z])


def planar_covariance(sigma_xy: float, sigma_yaw: float, floor_position: float, floor_rotation: float) -> np.ndarray:
    """6x6 covariance (x y z roll pitch yaw) of a planar pose: the given spreads in x, y and yaw, the floors
    for z, roll and pitch (which a ground robot's base -> camera transform fixes)."""
    return np.diag(
        [sigma_xy**2, sigma_xy**2, floor_position, floor_rotation, floor_rotation, max(sigma_yaw**2, floor_rotation)]
    )


def camera_prior(T_map_base: np.ndarray, cov_base: np.ndarray, T_base_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T_map_cam, its 6x6 covariance in the map frame) of the camera at ``T_base_cam`` on the base."""
    T_map_cam = T_map_base @ T_base_cam
    cov = offset_pose_covariance(cov_base, T_map_base[:3, :3], T_base_cam[:3, 3])
    return T_map_cam, cov


PARAMETERS = "the initial_pose.* parameters"  # the source of the parameters' pose, as log messages name it
CAMERA_POSE_MODES = ("map_camera", "map_root")  # TF modes in which a pose sent on a topic is the camera's


def parameter_pose(p: LocalizerParams) -> tuple[np.ndarray, np.ndarray]:
    """The initial_pose.* parameters: (T_map_base, its 6x6 covariance)."""
    T = planar_pose(p.initial_pose_x, p.initial_pose_y, p.initial_pose_z, p.initial_pose_yaw)
    cov = planar_covariance(
        p.initial_pose_position_sigma_m,
        p.initial_pose_yaw_sigma_rad,
        p.covariance_floor_position_m2,
        p.covariance_floor_rotation_rad2,
    )
    return T, cov


@dataclass(frozen=True)
class GivenPose:
    """An initial pose as it was given: a pose in ``frame_id`` with its 6x6 covariance."""

    T: np.ndarray
    covariance: np.ndarray
    frame_id: str
    source: str  # /initialpose, ~/set_pose or PARAMETERS


def camera_initial_pose(
    given: GivenPose,
    map_frames: tuple[str, str],
    tf_mode: str,
    base_to_camera: Callable[[], np.ndarray] | None,
) -> tuple[np.ndarray, np.ndarray, str] | None:
    """(T_map_cam, its covariance, frame) for LocalizerCore.set_initial_pose. ``map_frames``: (map_frame, the
    core's map frame); ``tf_mode`` resolved; ``base_to_camera`` looks up T_base_cam, None while the camera
    frame is unknown (no image yet): a base's pose then waits (returns None). The parameters' pose is always
    the base's, of a bare camera's body frame when tf_mode map_camera has no base -> camera. Raises
    FrameError for a pose in another frame than the map's, TransformError without base -> camera."""
    map_frame, core_frame = map_frames
    frame = given.frame_id.lstrip("/") or core_frame  # "/map" (RViz, ROS 1) is "map"
    expected = map_frame or core_frame
    if expected and frame and frame != expected:
        raise FrameError(f"its frame {frame!r} is not the map frame {expected!r}")
    from_parameters = given.source == PARAMETERS
    if not from_parameters and tf_mode in CAMERA_POSE_MODES:
        return given.T, given.covariance, frame
    if base_to_camera is None:
        return None
    try:
        T_base_cam = base_to_camera()
    except TransformError:
        if not (from_parameters and tf_mode == "map_camera"):
            raise
        T_base_cam = T_BODY_OPTICAL
    return (*camera_prior(given.T, given.covariance, T_base_cam), frame)


def describe(T_map_cam: np.ndarray, cov: np.ndarray, frame: str) -> str:
    """The log line of an initial pose taken: the camera's position and, when given, its largest spread."""
    spread = f" (position sigma {np.sqrt(np.max(np.diag(cov)[:3])):.3f} m)" if np.any(cov) else ""
    return f"initial pose set: camera at {np.round(T_map_cam[:3, 3], 3).tolist()} in {frame!r}{spread}"
