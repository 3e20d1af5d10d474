"""Per-pair registration metrics with the paper's definitions (design notes, "Benchmarks and metrics").

- IR: share of predicted pixel-point correspondences whose 3D error (the point moved by the
  ground-truth transform vs the pixel back-projected with its depth) is below ``ir_threshold``
  (5 cm); pixels without depth, or outside the image, count as outliers.
- FMR flag: IR >= ``fmr_threshold`` (0.1).
- RR flag: RMSE over the input cloud of ``T_gt p`` vs ``T_est p`` below ``rr_rmse`` (0.1 m). Fewer
  than ``min_correspondences`` (4) correspondences, or no estimate, is a failure.
- PIR: share of predicted patch pairs whose ground-truth patch overlap is > 0.
- RRE (degrees) and RTE (metres) of the estimate; aggregated over successful pairs only.
"""

from __future__ import annotations

import numpy as np

from ca_i2p_core import geometry as geo
from ca_i2p_core.config import MetricConfig
from ca_i2p_core.ops.tensors import to_numpy


def correspondence_errors(pixels, points, cloud_to_image, depth, K) -> np.ndarray:
    """3D error per correspondence; +inf where the pixel has no depth or lies outside the image."""
    pixels = to_numpy(pixels).reshape(-1, 2).astype(np.float64)
    points = to_numpy(points).reshape(-1, 3).astype(np.float64)
    if len(pixels) != len(points):
        raise ValueError(f"correspondences: {len(pixels)} pixels but {len(points)} points; expected equal counts")
    depth = to_numpy(depth)
    h, w = depth.shape
    errors = np.full(len(pixels), np.inf)
    px = np.round(pixels).astype(np.int64)
    inside = (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
    rows = np.nonzero(inside)[0]
    has_depth = depth[px[rows, 1], px[rows, 0]] > 0
    rows = rows[has_depth]
    if len(rows):
        K = to_numpy(K).astype(np.float64)
        z = depth[px[rows, 1], px[rows, 0]].astype(np.float64)
        # back-project the (sub-pixel) pixel with the depth of the pixel it falls in
        backproj = np.stack(
            [(pixels[rows, 0] - K[0, 2]) * z / K[0, 0], (pixels[rows, 1] - K[1, 2]) * z / K[1, 1], z], 1
        )
        moved = geo.transform(to_numpy(cloud_to_image).astype(np.float64), points[rows])
        errors[rows] = np.linalg.norm(moved - backproj, axis=1)
    return errors


def inlier_ratio(pixels, points, cloud_to_image, depth, K, threshold: float) -> float:
    errors = correspondence_errors(pixels, points, cloud_to_image, depth, K)
    return float(np.mean(errors < threshold)) if len(errors) else 0.0


def registration_rmse(cloud, gt_transform, est_transform) -> float:
    cloud = to_numpy(cloud).astype(np.float64)
    diff = geo.transform(to_numpy(gt_transform).astype(np.float64), cloud) - geo.transform(
        to_numpy(est_transform).astype(np.float64), cloud
    )
    return float(np.sqrt(np.mean(np.sum(diff * diff, axis=1))))


def rotation_translation_errors(gt_transform, est_transform) -> tuple[float, float]:
    """(RRE degrees, RTE metres)."""
    gt, est = to_numpy(gt_transform).astype(np.float64), to_numpy(est_transform).astype(np.float64)
    return geo.rotation_angle_deg(gt[:3, :3].T @ est[:3, :3]), float(np.linalg.norm(gt[:3, 3] - est[:3, 3]))


def patch_inlier_ratio(patch_pairs, patch_overlap) -> float:
    """``patch_pairs`` (P, 2) predicted (image patch, point patch) indices; ``patch_overlap``
    (num image patches, num point patches) ground-truth overlaps. Empty prediction -> 0."""
    pairs = to_numpy(patch_pairs).reshape(-1, 2).astype(np.int64)
    overlap = to_numpy(patch_overlap)
    if overlap.ndim != 2:
        raise ValueError(f"patch_overlap: expected a 2-D (image patches, point patches) array, got {overlap.shape}")
    if len(pairs) == 0:
        return 0.0
    if pairs.min() < 0 or pairs[:, 0].max() >= overlap.shape[0] or pairs[:, 1].max() >= overlap.shape[1]:
        raise ValueError(f"patch_pairs index outside patch_overlap of shape {overlap.shape}")
    return float(np.mean(overlap[pairs[:, 0], pairs[:, 1]] > 0))


def _pair_fields(pair):
    """A data.pairs.Pair or a PairDataset sample dict -> (depth, K, points, T_gt, scene, pair_id)."""
    if isinstance(pair, dict):
        return (
            to_numpy(pair["depth"]),
            to_numpy(pair["K"]),
            to_numpy(pair["points"]),
            to_numpy(pair["transform"]),
            pair["scene"],
            pair["pair_id"],
        )
    return pair.depth, pair.K, pair.points, pair.cloud_to_image, pair.scene, pair.pair_id


def evaluate_pair(
    pixels, points, est_transform, pair, cfg: MetricConfig | None = None, patch_pairs=None, patch_overlap=None
) -> dict:
    """Metrics of one registration. ``est_transform`` None = registration failed."""
    cfg = cfg or MetricConfig()
    depth, K, cloud, gt_T, scene, pair_id = _pair_fields(pair)
    n = len(to_numpy(pixels).reshape(-1, 2))
    ir = inlier_ratio(pixels, points, gt_T, depth, K, cfg.ir_threshold) if n else 0.0
    out = {
        "scene": scene,
        "pair_id": pair_id,
        "num_correspondences": n,
        "IR": ir,
        "FMR": bool(ir >= cfg.fmr_threshold),
        "RR": False,
        "RMSE": None,
        "RRE": None,
        "RTE": None,
        "PIR": None if patch_pairs is None else patch_inlier_ratio(patch_pairs, patch_overlap),
    }
    if est_transform is None or n < cfg.min_correspondences:
        return out
    rmse = registration_rmse(cloud, gt_T, est_transform)
    rre, rte = rotation_translation_errors(gt_T, est_transform)
    out.update(RMSE=rmse, RR=bool(rmse < cfg.rr_rmse), RRE=rre, RTE=rte)
    return out
