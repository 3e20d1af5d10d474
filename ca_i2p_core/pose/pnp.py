"""Camera pose from 2D-3D correspondences: OpenCV PnP-RANSAC, pose covariance, "no reliable pose" verdicts.

Solvers (``pnp.solver``, numbers in ``PnPConfig``; measurements in docs/latency.md):
- ``usac`` (default): matches ordered by matching score (PROSAC sampling: the best matches are tried
  first), capped at ``max_correspondences``, OpenCV's USAC with MSAC scoring and local optimisation; it
  stops as soon as the best pose's inlier ratio makes ``confidence`` reachable, and after
  ``usac_max_iterations`` at most. Before it, an early verdict: matches too few or too weak to hold a
  pose (``min_inliers``, ``verdict_*``) fail at once; after it, a pose with fewer inliers than
  ``min_inliers`` and ``min_inlier_ratio`` of the matches is reported as no reliable pose, not as a pose,
  and so is one whose covariance leaves the camera's position loose (``max_position_sigma_m``, when set).
- ``usac_magsac`` / ``usac_prosac`` / ``usac_accurate``: OpenCV's presets (same ordering, cap, budget and
  verdicts), for comparison.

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

USAC_PRESETS = {"usac_magsac": cv2.USAC_MAGSAC, "usac_prosac": cv2.USAC_PROSAC, "usac_accurate": cv2.USAC_ACCURATE}
SOLVERS = ("usac", *USAC_PRESETS)
USAC_SAMPLERS = {"prosac": cv2.SAMPLING_PROSAC, "uniform": cv2.SAMPLING_UNIFORM}
USAC_SCORES = {"msac": cv2.SCORE_METHOD_MSAC, "magsac": cv2.SCORE_METHOD_MAGSAC}
USAC_LOCAL_OPTIM = {
    "none": cv2.LOCAL_OPTIM_NULL,
    "inner": cv2.LOCAL_OPTIM_INNER_LO,
    "inner_iter": cv2.LOCAL_OPTIM_INNER_AND_ITER_LO,
    "gc": cv2.LOCAL_OPTIM_GC,
    "sigma": cv2.LOCAL_OPTIM_SIGMA,
}
NO_RELIABLE_POSE = "no reliable pose"  # reason prefix of the verdicts (a failure, not a wrong pose)


@dataclass
class PnPResult:
    success: bool
    transform: np.ndarray  # (4, 4) cloud-to-camera; identity when not successful
    inliers: np.ndarray  # (M,) bool
    covariance: np.ndarray  # (6, 6); NaN when it cannot be estimated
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
    d_proj = np.stack(
        [np.stack([fx / z, zeros, -fx * x / z**2], 1), np.stack([zeros, fy / z, -fy * y / z**2], 1)], 1
    )  # (n, 2, 3)
    skew = np.zeros((len(z), 3, 3))  # d(w x p)/dw = -[p]x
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
        updated = _inliers(pixels, points, K, rvec, tvec, cfg_pnp.reprojection_error)
        if updated.sum() < 4 or np.array_equal(updated, mask):
            break
        mask = updated
    return rvec, tvec, mask


def check_config(cfg_pnp) -> None:
    """ValueError naming the pnp key whose value is not one of its choices."""
    for key, allowed in (
        ("solver", SOLVERS),
        ("usac_sampler", USAC_SAMPLERS),
        ("usac_score", USAC_SCORES),
        ("usac_local_optim", USAC_LOCAL_OPTIM),
    ):
        if getattr(cfg_pnp, key) not in allowed:
            raise ValueError(f"pnp.{key} must be one of {sorted(allowed)}, got {getattr(cfg_pnp, key)!r}")


def weak_matches(n: int, scores, cfg_pnp, confident_mask=None) -> str:
    """Why these matches cannot hold a reliable pose ("" if they might): fewer than ``min_inliers``, or
    fewer than ``verdict_min_confident`` scoring ``verdict_score`` or more (``scores`` None: not judged;
    ``confident_mask`` (M,) bool: which matches count as confident, for scores of several scales)."""
    if n < cfg_pnp.min_inliers:
        return f"{n} matches, fewer than the {cfg_pnp.min_inliers} inliers a reliable pose needs"
    if scores is not None:
        mask = np.asarray(scores) >= cfg_pnp.verdict_score if confident_mask is None else confident_mask
        confident = int(np.count_nonzero(mask))
        if confident < cfg_pnp.verdict_min_confident:
            return (
                f"{confident} of {n} matches score {cfg_pnp.verdict_score:g} or more, fewer than "
                f"{cfg_pnp.verdict_min_confident}"
            )
    return ""


def _usac(pixels, points, K, cfg_pnp):
    """OpenCV USAC on matches ordered best first: (ok, rvec, tvec)."""
    if cfg_pnp.solver in USAC_PRESETS:
        ok, rvec, tvec, _ = cv2.solvePnPRansac(
            points,
            pixels,
            K,
            None,
            iterationsCount=cfg_pnp.usac_max_iterations,
            reprojectionError=cfg_pnp.reprojection_error,
            confidence=cfg_pnp.confidence,
            flags=USAC_PRESETS[cfg_pnp.solver],
        )
        return ok, rvec, tvec
    params = cv2.UsacParams()
    params.threshold, params.confidence = cfg_pnp.reprojection_error, cfg_pnp.confidence
    params.maxIterations, params.randomGeneratorState = cfg_pnp.usac_max_iterations, cfg_pnp.seed
    params.sampler, params.score = USAC_SAMPLERS[cfg_pnp.usac_sampler], USAC_SCORES[cfg_pnp.usac_score]
    params.loMethod, params.loIterations = USAC_LOCAL_OPTIM[cfg_pnp.usac_local_optim], cfg_pnp.usac_lo_iterations
    ok, _, rvec, tvec, _ = cv2.solvePnPRansac(points, pixels, K, None, params=params)
    return ok, rvec, tvec


def _inliers(pixels, points, K, rvec, tvec, threshold) -> np.ndarray:
    proj = cv2.projectPoints(points, rvec, tvec, K, None)[0].reshape(-1, 2)
    return np.linalg.norm(proj - pixels, axis=1) < threshold


def _ratio_base(inliers: np.ndarray, groups) -> int:
    """The match count the inlier ratio is taken of: all matches, or those of the source with the best ratio."""
    if groups is None:
        return len(inliers)
    groups = np.asarray(groups)
    sizes = {g: int(np.count_nonzero(groups == g)) for g in np.unique(groups)}
    best = max(sizes, key=lambda g: np.count_nonzero(inliers & (groups == g)) / sizes[g])
    return sizes[best]


def solve_pnp(
    pixels: np.ndarray, points: np.ndarray, K: np.ndarray, cfg_pnp, scores=None, confident=None, groups=None
) -> PnPResult:
    """PnP-RANSAC on (M, 2) full-resolution pixels (u, v) and (M, 3) cloud points, zero distortion.
    ``scores`` (M,) are the matching scores (higher = more confident): they order the matches for the
    USAC solvers and feed the early verdict; None keeps the given order and skips the score test.
    ``confident`` (M,) bool, optional: the matches the verdict counts as confident, when the scores of
    several correspondence sources are not on one scale. ``groups`` (M,) int, optional: the source of each
    match; ``min_inlier_ratio`` then holds for the source with the best ratio (a source that matches nothing
    right must not veto the pose another one found)."""
    check_config(cfg_pnp)
    pixels = np.ascontiguousarray(pixels, dtype=np.float64).reshape(-1, 2)
    points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    n = len(points)
    weak = weak_matches(n, scores, cfg_pnp, confident)
    if weak:
        return _failed(n, f"{NO_RELIABLE_POSE}: {weak}")
    if n < max(cfg_pnp.min_correspondences, 4):
        return _failed(n, f"{n} correspondences, fewer than the {max(cfg_pnp.min_correspondences, 4)} PnP needs")
    # our own writable copy: OpenCV's USAC overload declares cameraMatrix input/output, refuses a read-only
    # K (a ROS message's) and may write to it
    K = np.array(K, dtype=np.float64, order="C")
    order = np.arange(n) if scores is None else np.argsort(-np.asarray(scores, dtype=np.float64), kind="stable")
    order = order[: cfg_pnp.max_correspondences]
    ok, rvec, tvec = _usac(pixels[order], points[order], K, cfg_pnp)
    if not ok or rvec is None:
        return _failed(n, f"{NO_RELIABLE_POSE}: PnP-RANSAC found no pose")
    mask = _inliers(pixels, points, K, rvec, tvec, cfg_pnp.reprojection_error)  # all matches, past the cap too
    needed = max(cfg_pnp.min_inliers, int(np.ceil(cfg_pnp.min_inlier_ratio * _ratio_base(mask, groups))))
    if mask.sum() < needed:
        return _failed(
            n,
            f"{NO_RELIABLE_POSE}: the best pose has {int(mask.sum())} inliers of {n} matches, "
            f"fewer than {needed} (pnp.min_inliers, pnp.min_inlier_ratio)",
        )
    if cfg_pnp.usac_refine:
        rvec, tvec, mask = _refine(pixels, points, K, rvec, tvec, mask, cfg_pnp)
    T = make_pose(cv2.Rodrigues(rvec)[0], tvec.reshape(3))
    covariance = pose_covariance(pixels[mask], points[mask], K, T)
    loose = loose_position(covariance, cfg_pnp)
    if loose:
        return _failed(n, f"{NO_RELIABLE_POSE}: {loose}")
    return PnPResult(True, T, mask, covariance)


def loose_position(covariance: np.ndarray, cfg_pnp) -> str:
    """Why the inliers do not pin the camera's position ("" if they do): its sigma (the square root of the
    trace of the covariance's position block, the camera centre's for a left perturbation) above
    ``max_position_sigma_m``, or unknown. Few inliers, or inliers bunched in one part of the image, leave the
    pose free to slide; such poses were the wrong ones that passed the inlier floors."""
    limit = cfg_pnp.max_position_sigma_m
    if limit <= 0:
        return ""
    sigma = float(np.sqrt(np.trace(covariance[:3, :3])))
    if np.isfinite(sigma) and sigma <= limit:
        return ""
    return f"the camera position's sigma is {sigma * 100:.1f} cm, more than pnp.max_position_sigma_m {limit * 100:g} cm"
