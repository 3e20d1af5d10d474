"""A prior camera pose in matching: the coarse gate, the fine gate and the agreement check of PnP.

Convention (the one ``pose.pnp.pose_covariance`` reports, so a registration's covariance can be fed back
as the next frame's): the prior is T_cam_cloud, its covariance Sigma (6x6) that of the error delta =
(x, y, z, rx, ry, rz) (metres, radians) of a left perturbation in the camera frame,
T_true = [Exp(rx, ry, rz) | (x, y, z)] @ T_prior; to first order a camera-frame point p moves to
p + (x, y, z) + (rx, ry, rz) x p.

Gate: a node (point patch centre) projects under the prior to pixel q_i with a 2x2 pixel covariance
J_i Sigma J_i^T (J_i its 2x6 ``reprojection_jacobian``); it may match an image patch whose pixel box lies
within r_i = ``base_px`` + ``sigmas`` sqrt(largest eigenvalue) + the node's own projected extent of q_i.
Nodes nearer than ``min_depth`` (or behind the camera) under the prior match nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from ca_i2p_core.geometry import invert, project, transform
from ca_i2p_core.ops.tensors import to_numpy
from ca_i2p_core.pose.pnp import reprojection_jacobian

POSE_DOF = 6


@dataclass
class Gate:
    allowed: np.ndarray  # (P, Nn) bool: image patch p may match node n
    node_pixels: np.ndarray  # (Nn, 2) projection of each node under the prior (model-image pixels)
    node_radius: np.ndarray  # (Nn,) gate radius, pixels; -1 for nodes excluded (behind / too near)

    def keeps(self, pixels: np.ndarray, nodes: np.ndarray) -> np.ndarray:
        """(M,) bool: a fine match's pixel lies within its node's gate radius of the node's projection."""
        dist = np.linalg.norm(pixels - self.node_pixels[nodes], axis=1)
        return dist <= self.node_radius[nodes]


def _largest_eigenvalue(S: np.ndarray) -> np.ndarray:
    """Largest eigenvalue of each symmetric 2x2 matrix of S (n, 2, 2), in closed form."""
    a, b, c = S[:, 0, 0], S[:, 0, 1], S[:, 1, 1]
    return (a + c) / 2 + np.sqrt(((a - c) / 2) ** 2 + b**2)


def _patch_boxes(inputs: dict) -> tuple[np.ndarray, np.ndarray]:
    """(P, 2) lowest and highest (u, v) of each image patch's lattice pixels. A patch is a grid cell and
    its table row lists the row-major lattice in order (ops.patches.image_patches), so the first and the
    last entry are the cell's corners."""
    lattice = to_numpy(inputs["lattice"]).astype(np.float64)
    table = to_numpy(inputs["patch_pixels"])
    last = (table < len(lattice)).sum(1) - 1
    return lattice[table[:, 0]], lattice[table[np.arange(len(table)), last]]


def _node_extents(inputs: dict) -> np.ndarray:
    """(Nn,) metres from each node to the farthest point of its patch (0 for an empty patch)."""
    points = to_numpy(inputs["points"][0]).astype(np.float64)
    nodes = to_numpy(inputs["points"][-1]).astype(np.float64)
    table = to_numpy(inputs["node_points"])
    dist = np.linalg.norm(np.concatenate([points, np.zeros((1, 3))])[table] - nodes[:, None], axis=2)
    return np.where(table < len(points), dist, 0.0).max(1)


def prior_gate(inputs: dict, prior: np.ndarray, covariance: np.ndarray, cfg_prior) -> Gate:
    """The gate of ``prior`` (T_cam_cloud) with ``covariance`` over the patches and nodes of ``inputs``
    (``prepare_inputs``; its K and pixels are those of the image the model sees)."""
    K = to_numpy(inputs["K"]).astype(np.float64)
    nodes = to_numpy(inputs["points"][-1]).astype(np.float64)
    cam = transform(prior, nodes)
    front = cam[:, 2] > cfg_prior.min_depth
    pixels = np.full((len(nodes), 2), np.nan)
    radius = np.full(len(nodes), -1.0)
    lo, hi = _patch_boxes(inputs)
    allowed = np.zeros((len(lo), len(nodes)), dtype=bool)
    if front.any():
        c = cam[front]
        pixels[front] = q = project(c, K)[0]
        J = reprojection_jacobian(c, K).reshape(-1, 2, 6)
        spread = np.sqrt(np.maximum(_largest_eigenvalue(J @ covariance @ J.transpose(0, 2, 1)), 0.0))
        extent = max(K[0, 0], K[1, 1]) * _node_extents(inputs)[front] / c[:, 2]
        radius[front] = cfg_prior.base_px + cfg_prior.sigmas * spread + extent
        gap2 = np.zeros(allowed[:, front].shape)  # (P, front nodes) squared pixel distance box -> projection
        for axis in (0, 1):  # per axis on (P, n) arrays: 3x faster than a (P, n, 2) array and a norm
            gap = np.maximum(np.maximum(lo[:, axis, None] - q[:, axis], q[:, axis] - hi[:, axis, None]), 0.0)
            gap2 += gap * gap
        allowed[:, front] = gap2 <= radius[front] ** 2
    return Gate(allowed, pixels, radius)


def point_gate(
    pixels: np.ndarray, points: np.ndarray, prior: np.ndarray, covariance: np.ndarray, K: np.ndarray, cfg_prior
) -> np.ndarray:
    """(M,) bool: 2D-3D correspondences whose point projects under ``prior`` within ``base_px`` + ``sigmas``
    standard deviations (its 2x2 pixel covariance under ``covariance``) of its pixel, the node gate for a
    single point (no extent); points nearer than ``min_depth`` under the prior are dropped."""
    cam = transform(prior, np.asarray(points, dtype=np.float64))
    keep = cam[:, 2] > cfg_prior.min_depth
    if keep.any():
        c = cam[keep]
        J = reprojection_jacobian(c, K).reshape(-1, 2, 6)
        spread = np.sqrt(np.maximum(_largest_eigenvalue(J @ covariance @ J.transpose(0, 2, 1)), 0.0))
        distance = np.linalg.norm(project(c, K)[0] - pixels[keep], axis=1)
        keep[keep] = distance <= cfg_prior.base_px + cfg_prior.sigmas * spread
    return keep


def covariance_problem(cov: np.ndarray, tolerance: float) -> str:
    """What keeps ``cov`` from being a pose covariance (finite, symmetric, positive semi-definite 6x6, within
    ``tolerance`` x its largest entry), or "" when nothing does."""
    cov = np.asarray(cov, dtype=np.float64)
    if cov.shape != (6, 6) or not np.all(np.isfinite(cov)):
        what = f"shape {cov.shape}" if cov.shape != (6, 6) else "non-finite entries"
        return f"expected a finite 6x6 matrix, got {what}"
    tol = tolerance * float(np.abs(cov).max())
    if np.abs(cov - cov.T).max() > tol:
        return f"not symmetric (|C - C^T| = {np.abs(cov - cov.T).max():.3g})"
    lowest = float(np.linalg.eigvalsh(cov).min())
    if lowest < -tol:
        return f"not positive semi-definite (eigenvalue {lowest:.3g})"
    return ""


def pose_error(T: np.ndarray, prior: np.ndarray) -> np.ndarray:
    """delta (6,) with T = [Exp(delta[3:]) | delta[:3]] @ prior (the module's convention)."""
    D = T @ invert(prior)
    return np.concatenate([D[:3, 3], Rotation.from_matrix(D[:3, :3]).as_rotvec()])


def mahalanobis(T: np.ndarray, prior: np.ndarray, prior_covariance: np.ndarray, pose_covariance: np.ndarray) -> float:
    """Mahalanobis distance of pose T from the prior under prior_covariance + pose_covariance (the latter
    left out where it is not finite: a PnP pose whose covariance could not be estimated)."""
    total = prior_covariance + (pose_covariance if np.all(np.isfinite(pose_covariance)) else 0.0)
    delta = pose_error(T, prior)
    # pseudo-inverse: defined for a zero-variance direction (an exact prior, no PnP covariance), which it
    # leaves unchecked; a PnP pose always brings a covariance
    return float(np.sqrt(max(delta @ np.linalg.pinv(total, hermitian=True) @ delta, 0.0)))


def max_mahalanobis(cfg_prior) -> float:
    """The distance at the ``max_mahalanobis_quantile`` of the chi-square distribution of 6 dof."""
    return float(np.sqrt(chi2.ppf(cfg_prior.max_mahalanobis_quantile, POSE_DOF)))
