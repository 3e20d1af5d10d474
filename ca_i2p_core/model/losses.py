"""Circle losses for coarse (patch) and fine (pixel-point) matching; L_f comes from CMCF.

Circle loss of an anchor i with positives j and negatives k on L2 feature distances d (CA-I2P eq. 17):
  L_i = 1/gamma log[1 + sum_j exp(gamma w_p (d_ij - Dp)) sum_k exp(gamma w_n (Dn - d_ik))]
with w_p = lambda_p max(0, d_ij - Dp), w_n = max(0, Dn - d_ik) (detached), applied over rows (image
side as anchor) and columns (point side as anchor) and averaged.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ca_i2p_core.ops.patches import patch_overlaps
from ca_i2p_core.ops.sampling import sample_fine
from ca_i2p_core.ops.tensors import to_numpy

BIG = 1e5


def feature_distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """L2 distances (M, N) of L2-normalised features, in float32 (the circle loss's -1e5 masks need it)."""
    return torch.sqrt(torch.clamp(2.0 - 2.0 * a.float() @ b.float().t(), min=1e-12))


def _circle_side(dist, pos, neg, pos_scale, cfg, gamma):
    rows = pos.any(1) & neg.any(1)
    if not rows.any():
        return dist.sum() * 0.0
    dist, pos, neg, pos_scale = dist[rows], pos[rows], neg[rows], pos_scale[rows]
    w_pos = (torch.relu(dist - cfg.positive_margin) * pos_scale).detach()
    w_neg = torch.relu(cfg.negative_margin - dist).detach()
    pos_logits = gamma * w_pos * (dist - cfg.positive_margin) - BIG * (~pos)
    neg_logits = gamma * w_neg * (cfg.negative_margin - dist) - BIG * (~neg)
    return (F.softplus(torch.logsumexp(pos_logits, 1) + torch.logsumexp(neg_logits, 1)) / gamma).mean()


def circle_loss(dist, pos, neg, pos_scale, cfg, gamma) -> torch.Tensor:
    """Mean of the row-anchored and column-anchored circle losses."""
    return 0.5 * (
        _circle_side(dist, pos, neg, pos_scale, cfg, gamma)
        + _circle_side(dist.t(), pos.t(), neg.t(), pos_scale.t(), cfg, gamma)
    )


def coarse_loss(out: dict, gt: dict, cfg) -> torch.Tensor:
    """Circle loss over image patches x valid nodes: positive at overlap > 0.3 (both sides),
    negative when the larger of the two overlaps is < 0.2; positives weighted by sqrt(overlap)."""
    inputs = out["inputs"]
    if "overlap_2d" in gt:  # precomputed by training_item
        o2d, o3d = gt["overlap_2d"].cpu(), gt["overlap_3d"].cpu()
    else:
        o2d, o3d = patch_overlaps(
            inputs,
            to_numpy(gt["corr_pixels"]),
            to_numpy(gt["corr_points"]),
            to_numpy(gt["depth"]),
            cfg.matching.patch_pixel_stride,
        )
    valid = inputs["node_valid"].cpu()
    o2d, o3d = o2d[:, valid], o3d[:, valid]
    low, high = torch.minimum(o2d, o3d), torch.maximum(o2d, o3d)
    device = out["patch_feats"].device
    pos = (low > cfg.loss.coarse_positive_overlap).to(device)
    neg = (high < cfg.loss.coarse_negative_overlap).to(device)
    dist = feature_distance(out["patch_feats"], out["node_feats"][valid.to(device)])
    return circle_loss(dist, pos, neg, torch.sqrt(low).to(device), cfg.loss, cfg.loss.coarse_scale)


def fine_loss(out: dict, gt: dict, cfg, generator: torch.Generator | None = None) -> torch.Tensor:
    """Circle loss over ``fine_samples`` sampled ground-truth pixel-point pairs (all against all):
    positive when 3D < gt_dist_3d and 2D < gt_dist_2d, negative when 3D > fine_neg_dist_3d or
    2D > fine_neg_dist_2d. 3D distance: the pixel back-projected with depth vs the point moved by the
    ground truth; 2D distance: the pixel vs the projected point."""
    inputs, lc = out["inputs"], cfg.loss
    corr_pixels = torch.as_tensor(to_numpy(gt["corr_pixels"]), dtype=torch.long)
    corr_points = torch.as_tensor(to_numpy(gt["corr_points"]), dtype=torch.long)
    device = out["point_fine"].device
    if len(corr_points) == 0:
        return out["point_fine"].sum() * 0.0
    count = min(lc.fine_samples, len(corr_points))
    pick = torch.randperm(len(corr_points), generator=generator)[:count]
    pixels, point_idx = corr_pixels[pick], corr_points[pick]
    depth = torch.as_tensor(to_numpy(gt["depth"]), dtype=torch.float64)
    K = torch.as_tensor(to_numpy(gt["K"]), dtype=torch.float64)
    T = torch.as_tensor(to_numpy(gt["transform"]), dtype=torch.float64)
    z = depth[pixels[:, 1], pixels[:, 0]]
    uv = pixels.double()
    cam_pix = torch.stack([(uv[:, 0] - K[0, 2]) * z / K[0, 0], (uv[:, 1] - K[1, 2]) * z / K[1, 1], z], 1)
    pts = inputs["points"][0].cpu()[point_idx].double() @ T[:3, :3].t() + T[:3, 3]
    proj = pts[:, :2] / pts[:, 2:3].clamp(min=1e-6) * torch.stack([K[0, 0], K[1, 1]]) + torch.stack([K[0, 2], K[1, 2]])
    d3 = torch.cdist(cam_pix, pts)
    d2 = torch.cdist(uv, proj)
    pos = ((d3 < cfg.data.gt_dist_3d) & (d2 < cfg.data.gt_dist_2d)).to(device)
    neg = ((d3 > lc.fine_neg_dist_3d) | (d2 > lc.fine_neg_dist_2d)).to(device)
    pix_feats = F.normalize(sample_fine(out["image_fine"], pixels.to(device).float(), inputs["image_size"]), dim=1)
    pt_feats = F.normalize(out["point_fine"][point_idx.to(device)], dim=1)
    dist = feature_distance(pix_feats, pt_feats)
    return circle_loss(dist, pos, neg, torch.ones_like(dist), lc, lc.fine_scale)
