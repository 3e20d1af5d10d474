"""The covariance a published camera pose carries, from the registration's covariance."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ca_i2p_core import geometry as geo

# how far each parameter is nudged to propagate the covariance numerically (m, rad)
_COV_STEP = 1e-6


def _pose_params(T_out: np.ndarray, T_ref: np.ndarray) -> np.ndarray:
    """(x, y, z, rx, ry, rz): position, and rotation as a left perturbation of T_ref's rotation."""
    rot = Rotation.from_matrix(T_out[:3, :3] @ T_ref[:3, :3].T).as_rotvec()
    return np.concatenate([T_out[:3, 3], rot])


def _perturbed(T: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Left perturbation: translation delta[:3] and rotation vector delta[3:] applied in T's target frame."""
    D = geo.make_pose(Rotation.from_rotvec(delta[3:]).as_matrix(), delta[:3])
    return D @ T


def camera_pose_covariance(
    T_cam_cloud: np.ndarray, cov_cam_cloud: np.ndarray | None, floor_position: float, floor_rotation: float
) -> np.ndarray:
    """Covariance of the camera pose in the cloud frame (what PoseWithCovariance carries).

    ``cov_cam_cloud`` is the registration's 6x6 covariance of T_cam_cloud, as a left perturbation
    (x y z rx ry rz) in the camera frame. It is propagated through the inverse by a numerical
    Jacobian; non-finite entries fall back to the floors, and each variance is at least its floor,
    so the result is never all zero and never NaN.
    """
    cov = np.asarray(cov_cam_cloud, dtype=np.float64) if cov_cam_cloud is not None else np.zeros((6, 6))
    floors = np.array([floor_position] * 3 + [floor_rotation] * 3)
    if cov.shape != (6, 6) or not np.all(np.isfinite(cov)):
        return np.diag(floors)
    T_ref = geo.invert(T_cam_cloud)
    J = np.zeros((6, 6))
    for i in range(6):
        step = np.zeros(6)
        step[i] = _COV_STEP
        plus = _pose_params(geo.invert(_perturbed(T_cam_cloud, step)), T_ref)
        minus = _pose_params(geo.invert(_perturbed(T_cam_cloud, -step)), T_ref)
        J[:, i] = (plus - minus) / (2 * _COV_STEP)
    out = J @ (0.5 * (cov + cov.T)) @ J.T
    out = 0.5 * (out + out.T)
    idx = np.arange(6)
    out[idx, idx] = np.maximum(out[idx, idx], floors)
    return out


def offset_pose_covariance(cov: np.ndarray, R_cloud_cam: np.ndarray, t_cam_body: np.ndarray) -> np.ndarray:
    """Covariance of a body rigidly attached to the camera (e.g. base_link), from the camera pose's 6x6
    covariance in the cloud frame (x y z rx ry rz, left rotation perturbation). The body sits at
    p_cam + R t: a rotation error d moves it by d x (R t), so J = [[I, -[R t]x], [0, I]]."""
    lever = np.asarray(R_cloud_cam, dtype=np.float64) @ np.asarray(t_cam_body, dtype=np.float64)
    skew = np.array([[0.0, -lever[2], lever[1]], [lever[2], 0.0, -lever[0]], [-lever[1], lever[0], 0.0]])
    J = np.eye(6)
    J[:3, 3:] = -skew
    out = J @ np.asarray(cov, dtype=np.float64) @ J.T
    return 0.5 * (out + out.T)


def registration_covariance(T_cloud_cam: np.ndarray, cov_cloud: np.ndarray) -> np.ndarray:
    """The inverse of ``camera_pose_covariance``: a camera pose's 6x6 covariance in the cloud frame (position
    and left rotation perturbation, as PoseWithCovariance) -> the registrar's covariance of T_cam_cloud (left
    perturbation in the camera frame). To first order both blocks turn by R_cloud_cam^T (the signs of the
    inverse cancel in the product)."""
    R_t = np.asarray(T_cloud_cam, dtype=np.float64)[:3, :3].T
    M = np.zeros((6, 6))
    M[:3, :3] = M[3:, 3:] = R_t
    out = M @ np.asarray(cov_cloud, dtype=np.float64) @ M.T
    return 0.5 * (out + out.T)


def cloud_covariance(T_cloud_cam: np.ndarray, cov_registration: np.ndarray) -> np.ndarray:
    """The inverse of ``registration_covariance``: the registrar's covariance of T_cam_cloud -> the camera
    pose's in the cloud frame (both blocks turn back by R_cloud_cam)."""
    return registration_covariance(geo.invert(T_cloud_cam), cov_registration)
