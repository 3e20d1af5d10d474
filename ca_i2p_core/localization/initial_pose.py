"""An operator's initial pose (amcl's ``initial_pose.*`` parameters, RViz's /initialpose) as a camera prior.

Operators give the robot's pose (base_frame in the map), usually planar: x, y, yaw. The registration
needs the camera's pose and its covariance; the camera sits on the base at the base -> camera transform,
and for a bare camera without one, base_frame is taken as the camera's body frame (REP-103: x forward,
y left, z up), whose optical frame (x right, y down, z forward) is a fixed rotation of it.
"""

from __future__ import annotations

import numpy as np

from ca_i2p_core import geometry as geo
from ca_i2p_core.localization.covariance import offset_pose_covariance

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
