"""Camera pose from 2D-3D correspondences: OpenCV PnP-RANSAC, LM refinement, pose covariance.

The covariance is that of a left perturbation T <- Exp(delta) T of the cloud-to-camera pose with
delta = (x, y, z, rx, ry, rz) (translation in metres, rotation vector in radians, camera frame):
Sigma = s^2 (J^T J)^-1, J the (2n x 6) Jacobian of the inliers' reprojections, s^2 the residual
variance sum(r^2) / (2n - 6).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ca_i2p_core.geometry import make_pose

PNP_METHODS = {"P3P": cv2.SOLVEPNP_P3P, "AP3P": cv2.SOLVEPNP_AP3P, "EPNP": cv2.SOLVEPNP_EPNP,
               "ITERATIVE": cv2.SOLVEPNP_ITERATIVE, "SQPNP": cv2.SOLVEPNP_SQPNP}


@dataclass
class PnPResult:
    success: bool
    transform: np.ndarray       # (4, 4) cloud-to-camera; identity when not successful
    inliers: np.ndarray         # (M,) bool
    covariance: np.ndarray      # (6, 6); NaN when it cannot be estimated
    reason: str = ""

    @property
    def num_inliers(self) -> int:
        return int(self.inliers.sum())


def _failed(n: int, reason: str) -> PnPResult:
    return PnPResult(False, np.eye(4), np.zeros(n, dtype=bool), np.full((6, 6), np.nan), reason)


def reprojection_jacobian(points_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(2n, 6) d(u, v) / d(x, y, z, rx, ry, rz) at delta = 0 for camera-frame points."""
    x, y, z = points_cam.T
    fx, fy = K[0, 0], K[1, 1]
    zeros = np.zeros_like(z)
    d_proj = np.stack([np.stack([fx / z, zeros, -fx * x / z ** 2], 1),
                       np.stack([zeros, fy / z, -fy * y / z ** 2], 1)], 1)           # (n, 2, 3)
    skew = np.zeros((len(z), 3, 3))                                                  # d(w x p)/dw = -[p]x
    skew[:, 0, 1], skew[:, 0, 2] = z, -y
    skew[:, 1, 0], skew[:, 1, 2] = -z, x
    skew[:, 2, 0], skew[:, 2, 1] = y, -x
    d_point = np.concatenate([np.broadcast_to(np.eye(3), (len(z), 3, 3)), skew], 2)  # (n, 3, 6)
    return (d_proj @ d_point).reshape(-1, 6)


def pose_covariance(pixels: np.ndarray, points: np.ndarray, K: np.ndarray, T: np.ndarray) -> np.ndarray:
    n = len(points)
    cam = points @ T[:3, :3].T + T[:3, 3]
    if n < 4 or np.any(cam[:, 2] <= 0):
        return np.full((6, 6), np.nan)
    proj = cam[:, :2] / cam[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    residual = (proj - pixels).reshape(-1)
    J = reprojection_jacobian(cam, K)
    sigma2 = float(residual @ residual) / max(2 * n - 6, 1)
    try:
        return sigma2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return np.full((6, 6), np.nan)


def _refine(pixels, points, K, rvec, tvec, mask, cfg_pnp):
    """LM on the inliers, then re-select inliers under the refined pose and repeat until the set is
    stable: RANSAC's minimal-sample pose misses inliers near the threshold, which biases the fit."""
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, cfg_pnp.refine_iterations, cfg_pnp.refine_eps)
    for _ in range(cfg_pnp.refine_rounds):
        rvec, tvec = cv2.solvePnPRefineLM(points[mask], pixels[mask], K, None, rvec, tvec, criteria)
        proj = cv2.projectPoints(points, rvec, tvec, K, None)[0].reshape(-1, 2)
        updated = np.linalg.norm(proj - pixels, axis=1) < cfg_pnp.reprojection_error
        if updated.sum() < 4 or np.array_equal(updated, mask):
            break
        mask = updated
    return rvec, tvec, mask


def solve_pnp(pixels: np.ndarray, points: np.ndarray, K: np.ndarray, cfg_pnp) -> PnPResult:
    """PnP-RANSAC on (M, 2) full-resolution pixels (u, v) and (M, 3) cloud points, zero distortion."""
    pixels = np.ascontiguousarray(pixels, dtype=np.float64).reshape(-1, 2)
    points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    n = len(points)
    if n < max(cfg_pnp.min_correspondences, 4):
        return _failed(n, f"{n} correspondences, fewer than the {max(cfg_pnp.min_correspondences, 4)} PnP needs")
    if cfg_pnp.method not in PNP_METHODS:
        raise ValueError(f"pnp.method must be one of {sorted(PNP_METHODS)}, got {cfg_pnp.method!r}")
    K = np.asarray(K, dtype=np.float64)
    ok, rvec, tvec, inliers = cv2.solvePnPRansac(
        points, pixels, K, None, iterationsCount=cfg_pnp.iterations, reprojectionError=cfg_pnp.reprojection_error,
        confidence=cfg_pnp.confidence, flags=PNP_METHODS[cfg_pnp.method])
    if not ok or inliers is None or len(inliers) < 4:
        return _failed(n, "PnP-RANSAC found no pose with at least 4 inliers")
    mask = np.zeros(n, dtype=bool)
    mask[inliers.reshape(-1)] = True
    if cfg_pnp.refine:
        rvec, tvec, mask = _refine(pixels, points, K, rvec, tvec, mask, cfg_pnp)
    T = make_pose(cv2.Rodrigues(rvec)[0], tvec.reshape(3))
    return PnPResult(True, T, mask, pose_covariance(pixels[mask], points[mask], K, T))
