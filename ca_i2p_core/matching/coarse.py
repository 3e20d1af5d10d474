"""Coarse (patch-level) matching: 2D3D-MATR's mutual top-k, or CA-I2P's GOS optimal transport.

Scores are S = exp(-d^2) of L2-normalised features (d^2 = 2 - 2 cos), in (0, 1].
GOS solves min_T <T, 1 - S> - eps H(T) with uniform marginals (rows 1/M, columns 1/N) by log-domain
Sinkhorn, then reads matches from the plan. The plan is reported row-normalised (T * M: the share of
an image patch's mass sent to each node), which is what ``gos.readout_threshold`` compares against.
"""
from __future__ import annotations

import math

import torch


def similarity(image_feats: torch.Tensor, point_feats: torch.Tensor) -> torch.Tensor:
    return torch.exp(-torch.clamp(2.0 - 2.0 * image_feats @ point_feats.t(), min=0.0))


def mutual_topk_mask(scores: torch.Tensor, k: int) -> torch.Tensor:
    """Entries among the k best of their row AND of their column."""
    m, n = scores.shape
    row = torch.zeros_like(scores, dtype=torch.bool)
    row.scatter_(1, scores.topk(min(k, n), dim=1).indices, True)
    col = torch.zeros_like(scores, dtype=torch.bool)
    col.scatter_(0, scores.topk(min(k, m), dim=0).indices, True)
    return row & col


def mutual_topk(scores: torch.Tensor, k: int, threshold: float, fallback: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(K, 2) [row, col] pairs that are mutual top-k with score > threshold; if fewer than ``fallback``
    pass the threshold, the ``fallback`` best mutual top-k pairs regardless of it."""
    mutual = mutual_topk_mask(scores, k)
    keep = mutual & (scores > threshold)
    if keep.sum() < fallback:
        candidates = torch.where(mutual, scores, torch.full_like(scores, -1.0)).flatten()
        best = candidates.topk(min(fallback, int(mutual.sum()))).indices
        keep = torch.zeros_like(mutual).flatten()
        keep[best] = True
        keep = keep.view_as(mutual)
    pairs = keep.nonzero()
    return pairs, scores[pairs[:, 0], pairs[:, 1]]


def log_sinkhorn(cost: torch.Tensor, epsilon: float, iterations: int) -> torch.Tensor:
    """Entropic OT plan (M, N) for ``cost`` with uniform marginals 1/M (rows) and 1/N (columns).

    Log domain for stability at small epsilon; the last update is on the columns, so column marginals
    are exact and row marginals converge with the iterations.
    """
    m, n = cost.shape
    log_k = -cost / epsilon
    log_a = torch.full((m,), -math.log(m), dtype=cost.dtype, device=cost.device)
    log_b = torch.full((n,), -math.log(n), dtype=cost.dtype, device=cost.device)
    f = torch.zeros_like(log_a)
    g = torch.zeros_like(log_b)
    for _ in range(iterations):
        f = log_a - torch.logsumexp(log_k + g[None, :], dim=1)
        g = log_b - torch.logsumexp(log_k + f[:, None], dim=0)
    return torch.exp(log_k + f[:, None] + g[None, :])


def gos(scores: torch.Tensor, cfg_gos, cfg_matching) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """GOS selection: pairs (K, 2), their similarity scores, and the row-normalised plan (M, N)."""
    plan = log_sinkhorn(1.0 - scores, cfg_gos.sinkhorn_epsilon, cfg_gos.sinkhorn_iterations) * scores.shape[0]
    if cfg_gos.readout == "mutual_argmax":
        keep = mutual_topk_mask(plan, 1)
    elif cfg_gos.readout == "mutual_topk":
        keep = mutual_topk_mask(plan, cfg_matching.coarse_topk)
    else:
        raise ValueError(f"gos.readout must be 'mutual_argmax' or 'mutual_topk', got {cfg_gos.readout!r}")
    keep &= plan > cfg_gos.readout_threshold
    pairs = keep.nonzero()
    return pairs, scores[pairs[:, 0], pairs[:, 1]], plan


def coarse_match(image_feats, point_feats, point_valid, cfg) -> tuple[torch.Tensor, torch.Tensor]:
    """Coarse pairs (K, 2) = [image patch, node] indices and their scores; invalid nodes never match."""
    valid_idx = point_valid.nonzero()[:, 0]
    if len(valid_idx) == 0 or len(image_feats) == 0:
        return torch.zeros((0, 2), dtype=torch.long, device=image_feats.device), image_feats.new_zeros(0)
    scores = similarity(image_feats.float(), point_feats[valid_idx].float())      # float32 also under AMP
    if cfg.gos.enabled:
        pairs, pair_scores, _ = gos(scores, cfg.gos, cfg.matching)
    else:
        m = cfg.matching
        pairs, pair_scores = mutual_topk(scores, m.coarse_topk, m.coarse_threshold, m.coarse_fallback)
    pairs = torch.stack([pairs[:, 0], valid_idx[pairs[:, 1]]], 1)
    return pairs, pair_scores
