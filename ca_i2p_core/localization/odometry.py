"""The prior between fixes, moved by odometry: the last fix composed with the camera's motion in the
odometry frame since that fix, its covariance grown by an odometry noise model.

    T_odom_cam_fix, T_odom_cam_now          # odom -> camera at the fix's stamp and at this image's (from /tf)
    T_map_cam, cov = propagate(T_map_cam_fix, cov_fix, T_odom_cam_fix, T_odom_cam_now, noise)

The noise model is amcl's odometry model, its alpha parameters by name and meaning (variances grow with the
square of the motion): alpha1 rotation from rotation, alpha2 rotation from translation, alpha3 translation
from translation, alpha4 translation from rotation. It is applied isotropically (each block's variance is
the same along its three axes), so it holds for a camera that moves in 3D, not only on a plane.

A fix that agrees with the prediction is fused with it (``fuse``: a Kalman update, each pose weighted by
its covariance), as robot_localization's filter does, so one fix that is a few centimetres off moves the
published pose by the share its covariance earns, not all the way.

``drifting_odometry`` makes such an odometry from ground truth with a seeded random-walk drift, as a wheel
odometry would (``ca-i2p replay --odometry gt-drift``): every step's true motion gets a translation error of
``drift_pct`` % of its length and a rotation error of ``drift_deg_per_m`` deg per metre travelled (each a
zero-mean Gaussian per axis, sigma as given), and the errors add up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ca_i2p_core import geometry as geo


@dataclass(frozen=True)
class OdometryNoise:
    """amcl's odom_alpha1..4 (its defaults 0.2: a conservative wheel odometry)."""

    alpha1: float = 0.2  # rotation variance per rad^2 of rotation
    alpha2: float = 0.2  # rotation variance (rad^2) per m^2 of translation
    alpha3: float = 0.2  # translation variance per m^2 of translation
    alpha4: float = 0.2  # translation variance (m^2) per rad^2 of rotation

    def growth(self, distance_m: float, angle_rad: float) -> np.ndarray:
        """6x6 covariance (x y z rx ry rz) added by a motion of ``distance_m`` and ``angle_rad``."""
        var_t = self.alpha3 * distance_m**2 + self.alpha4 * angle_rad**2
        var_r = self.alpha1 * angle_rad**2 + self.alpha2 * distance_m**2
        return np.diag([var_t] * 3 + [var_r] * 3)


def motion(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(distance m, angle rad) between two poses of one frame."""
    delta = geo.invert(T_a) @ T_b
    return float(np.linalg.norm(delta[:3, 3])), float(np.radians(geo.rotation_angle_deg(delta[:3, :3])))


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def propagate(
    T_map_cam_fix: np.ndarray,
    cov_fix: np.ndarray,
    T_odom_cam_fix: np.ndarray,
    T_odom_cam_now: np.ndarray,
    noise: OdometryNoise,
) -> tuple[np.ndarray, np.ndarray]:
    """(T_map_cam now, its 6x6 covariance) from the fix (pose and covariance in the map frame, position and
    left rotation perturbation as PoseWithCovariance) moved by the odometry delta since the fix. The fix's
    rotation uncertainty swings the moved position on the lever arm of the motion; the noise model adds
    what the odometry itself may have got wrong."""
    delta = geo.invert(T_odom_cam_fix) @ T_odom_cam_now  # camera motion in the fix's camera frame
    T_now = T_map_cam_fix @ delta
    lever = T_now[:3, 3] - T_map_cam_fix[:3, 3]
    J = np.eye(6)
    J[:3, 3:] = -_skew(lever)  # position now = position + dtheta x lever
    cov = J @ np.asarray(cov_fix, dtype=np.float64) @ J.T + noise.growth(*motion(T_odom_cam_fix, T_odom_cam_now))
    return T_now, 0.5 * (cov + cov.T)


def fuse(
    T_pred: np.ndarray, cov_pred: np.ndarray, T_fix: np.ndarray, cov_fix: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(T_map_cam, 6x6 covariance) of the odometry's prediction updated with a fix: both poses T_map_cam with
    covariances in the map frame (position, left rotation perturbation, as PoseWithCovariance). The
    innovation is the fix's offset from the prediction in those coordinates; the gain weighs it by the two
    covariances."""
    innovation = np.concatenate(
        [T_fix[:3, 3] - T_pred[:3, 3], Rotation.from_matrix(T_fix[:3, :3] @ T_pred[:3, :3].T).as_rotvec()]
    )
    gain = cov_pred @ np.linalg.inv(cov_pred + cov_fix)
    step = gain @ innovation
    T = geo.make_pose(Rotation.from_rotvec(step[3:]).as_matrix() @ T_pred[:3, :3], T_pred[:3, 3] + step[:3])
    cov = (np.eye(6) - gain) @ cov_pred
    return T, 0.5 * (cov + cov.T)


def drifting_odometry(
    poses: list[np.ndarray], drift_pct: float, drift_deg_per_m: float, seed: int = 0
) -> list[np.ndarray]:
    """T_odom_cam for each of ``poses`` (T_map_cam in time order): the odometry frame starts at the first
    pose (odom = where the camera started, as a robot's does); each step's true motion is perturbed in the
    camera frame and accumulated."""
    if drift_pct < 0 or drift_deg_per_m < 0 or not np.isfinite([drift_pct, drift_deg_per_m]).all():
        raise ValueError(f"odometry drift: expected finite values >= 0, got {drift_pct} %, {drift_deg_per_m} deg/m")
    rng = np.random.default_rng(seed)
    out = [np.eye(4)]
    for a, b in zip(poses[:-1], poses[1:], strict=True):
        step = geo.invert(a) @ b
        d = float(np.linalg.norm(step[:3, 3]))
        dt = rng.normal(0.0, drift_pct / 100.0 * d, 3)
        dr = rng.normal(0.0, np.radians(drift_deg_per_m) * d, 3)
        noisy = geo.make_pose(Rotation.from_rotvec(dr).as_matrix() @ step[:3, :3], step[:3, 3] + dt)
        out.append(out[-1] @ noisy)
    return out
