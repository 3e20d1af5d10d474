"""The appearance source of 2D-3D correspondences for ``Registrar.register(keyframes=...)``: the query's
XFeat features matched against its best keyframes (near the prior, else by retrieval), gated by the
prior like CA-I2P's matches, and the map crop those keyframes see (where CA-I2P then matches).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ca_i2p_core import geometry as geo
from ca_i2p_core.appearance.keyframes import AppearanceMatches, KeyframeSet
from ca_i2p_core.appearance.xfeat import XFeat
from ca_i2p_core.ops.timing import StageTimer
from ca_i2p_core.pose.prior import point_gate


def appearance_matches(
    xfeat: XFeat, image: np.ndarray, K: np.ndarray, keyframes: KeyframeSet, prior, cfg_prior, timings: dict
) -> AppearanceMatches:
    """Matches of ``image`` (intrinsics ``K``) against ``keyframes``; with ``prior`` (T_cam_map, covariance)
    the keyframes near it are tried first and, with ``appearance.prior_gate``, matches outside the prior's
    gate are dropped. Stage times: appearance_features, retrieval, appearance_matching."""
    timer = StageTimer(timings)
    features = xfeat.detect(image)
    timer.lap("appearance_features")
    chosen, how = keyframes.candidates(features, None if prior is None else prior[0], xfeat.cfg)
    timer.lap("retrieval")
    matches = keyframes.match_candidates(features, chosen, how, xfeat.cfg)
    if prior is not None and xfeat.cfg.prior_gate and len(matches):
        keep = point_gate(matches.pixels, matches.points, prior[0], prior[1], K, cfg_prior)
        matches.pixels, matches.points, matches.scores = (
            matches.pixels[keep],
            matches.points[keep],
            matches.scores[keep],
        )
    timer.lap("appearance_matching")
    return matches


def keyframe_crop(points: np.ndarray, keyframes: KeyframeSet, chosen: list, cfg) -> np.ndarray:
    """The points inside the frustum of any of the best ``crop_keyframes`` chosen keyframes (widened by
    ``crop_margin`` of the image, up to ``crop_max_range_m``); all of them when no keyframe was chosen or
    none sees a point."""
    if not chosen or len(points) == 0:
        return points
    keep = np.zeros(len(points), dtype=bool)
    for k in chosen[: cfg.crop_keyframes]:
        kf = keyframes.keyframes[k]
        uv, z = geo.project(geo.transform(kf.T_cam_map, points), kf.K)
        margin = -cfg.crop_margin * max(kf.width, kf.height)
        keep |= geo.in_image(uv, kf.width, kf.height, margin) & (z > 0) & (z <= cfg.crop_max_range_m)
    return points[keep] if keep.any() else points


def appearance_pnp(cfg_pnp, cfg_appearance):
    """The PnP settings when appearance matches take part: ``cfg_pnp`` with the appearance inlier threshold
    (``reprojection_error_px``), inlier floors (``min_inliers``, ``min_inlier_ratio``) and position sigma limit
    (``max_position_sigma_m``)."""
    a = cfg_appearance
    return dataclasses.replace(
        cfg_pnp,
        reprojection_error=a.reprojection_error_px,
        min_inliers=a.min_inliers,
        min_inlier_ratio=a.min_inlier_ratio,
        max_position_sigma_m=a.max_position_sigma_m,
    )
