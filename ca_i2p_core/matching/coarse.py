"""Coarse (patch-level) matching: 2D3D-MATR's mutual top-k, or CA-I2P's GOS optimal transport.

Scores are S = exp(-d^2) of L2-normalised features (d^2 = 2 - 2 cos), in (0, 1].
GOS solves min_T <T, 1 - S> - eps H(T) by log-domain Sinkhorn, then reads matches from the plan
(``gos.readout``). The plan is reported row-normalised (the share of an image patch's mass sent to each
node), which is what ``gos.readout_threshold`` compares against. With uniform marginals every node must
take mass, so patches and nodes outside the overlap are matched too; the ``dustbin`` readout adds an
unmatched row and column (SuperGlue) with similarity ``gos.dustbin_score`` where that mass can go.

An ``allowed`` mask (a prior pose's gate, pose/prior.py) restricts the readout to the pairs it allows:
candidates are the mutual top-k among allowed pairs only. GOS's plan itself stays the global one: solving
the transport over allowed pairs only forces the mass of patches outside the overlap onto their few
allowed nodes, past ``gos.readout_threshold`` (PIR 93.6 vs 98.3 %, and 20 ms more: docs/prior_matching.md).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

READOUTS = ("mutual_argmax", "mutual_topk", "dustbin")


def similarity(image_feats: torch.Tensor, point_feats: torch.Tensor) -> torch.Tensor:
    return torch.exp(-torch.clamp(2.0 - 2.0 * image_feats @ point_feats.t(), min=0.0))


def mutual_topk_mask(scores: torch.Tensor, k: int, allowed: torch.Tensor | None = None) -> torch.Tensor:
    """Entries among the k best of their row AND of their column; with ``allowed`` (bool, like scores),
    allowed entries among the allowed ones (scores must be >= 0: a disallowed entry at -1 never outranks)."""
    if allowed is not None:
        return mutual_topk_mask(scores.masked_fill(~allowed, -1.0), k) & allowed
    m, n = scores.shape
    row = torch.zeros_like(scores, dtype=torch.bool)
    row.scatter_(1, scores.topk(min(k, n), dim=1).indices, True)
    col = torch.zeros_like(scores, dtype=torch.bool)
    col.scatter_(0, scores.topk(min(k, m), dim=0).indices, True)
    return row & col


def keep_above(candidates: torch.Tensor, values: torch.Tensor, threshold: float, fallback: int) -> torch.Tensor:
    """(K, 2) [row, col] of the ``candidates`` (bool mask) with value > threshold; if fewer than
    ``fallback`` pass, the ``fallback`` best candidates regardless of it."""
    keep = candidates & (values > threshold)
    if keep.sum() < fallback:
        ranked = torch.where(candidates, values, torch.full_like(values, -math.inf)).flatten()
        best = ranked.topk(min(fallback, int(candidates.sum()))).indices
        keep = torch.zeros_like(candidates).flatten()
        keep[best] = True
        keep = keep.view_as(candidates)
    return keep.nonzero()


def mutual_topk(
    scores: torch.Tensor, k: int, threshold: float, fallback: int, allowed: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """(K, 2) [row, col] pairs that are mutual top-k with score > threshold (at least ``fallback``), and
    their scores; with ``allowed``, among the allowed pairs only."""
    pairs = keep_above(mutual_topk_mask(scores, k, allowed), scores, threshold, fallback)
    return pairs, scores[pairs[:, 0], pairs[:, 1]]


def log_sinkhorn(
    cost: torch.Tensor,
    epsilon: float,
    iterations: int,
    log_a: torch.Tensor | None = None,
    log_b: torch.Tensor | None = None,
) -> torch.Tensor:
    """Entropic OT plan (M, N) for ``cost`` with log marginals ``log_a`` (rows) and ``log_b`` (columns),
    uniform 1/M and 1/N when not given.

    Log domain for stability at small epsilon; the last update is on the columns, so column marginals
    are exact and row marginals converge with the iterations.
    """
    m, n = cost.shape
    log_k = -cost / epsilon
    if log_a is None:
        log_a = torch.full((m,), -math.log(m), dtype=cost.dtype, device=cost.device)
    if log_b is None:
        log_b = torch.full((n,), -math.log(n), dtype=cost.dtype, device=cost.device)
    f = torch.zeros_like(log_a)
    g = torch.zeros_like(log_b)
    for _ in range(iterations):
        f = log_a - torch.logsumexp(log_k + g[None, :], dim=1)
        g = log_b - torch.logsumexp(log_k + f[:, None], dim=0)
    return torch.exp(log_k + f[:, None] + g[None, :])


def dustbin_plan(scores: torch.Tensor, cfg_gos) -> torch.Tensor:
    """Row-normalised plan (M + 1, N + 1) with an unmatched row and column of similarity
    ``dustbin_score``: every patch and node carries mass 1, the column bin can take all M patches' mass,
    the row bin all N nodes' (SuperGlue's marginals)."""
    m, n = scores.shape
    cost = F.pad(1.0 - scores, (0, 1, 0, 1), value=1.0 - cfg_gos.dustbin_score)
    log_total = math.log(m + n)
    log_a = torch.cat([scores.new_full((m,), -log_total), scores.new_full((1,), math.log(n) - log_total)])
    log_b = torch.cat([scores.new_full((n,), -log_total), scores.new_full((1,), math.log(m) - log_total)])
    return log_sinkhorn(cost, cfg_gos.sinkhorn_epsilon, cfg_gos.sinkhorn_iterations, log_a, log_b) * (m + n)


def gos(
    scores: torch.Tensor, cfg_gos, cfg_matching, allowed: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """GOS selection: pairs (K, 2), their similarity scores, and the row-normalised plan (M, N); with
    ``allowed`` (bool, like scores), pairs among the allowed ones only."""
    if cfg_gos.readout not in READOUTS:
        raise ValueError(f"gos.readout must be one of {READOUTS}, got {cfg_gos.readout!r}")
    if cfg_gos.readout == "dustbin":
        plan = dustbin_plan(scores, cfg_gos)
        bins_allowed = None if allowed is None else F.pad(allowed, (0, 1, 0, 1), value=True)
        candidates = mutual_topk_mask(plan, 1, bins_allowed)[:-1, :-1]  # best is the bin: drops out
        plan = plan[:-1, :-1]
    else:
        plan = log_sinkhorn(1.0 - scores, cfg_gos.sinkhorn_epsilon, cfg_gos.sinkhorn_iterations) * scores.shape[0]
        k = 1 if cfg_gos.readout == "mutual_argmax" else cfg_matching.coarse_topk
        candidates = mutual_topk_mask(plan, k, allowed)
    pairs = keep_above(candidates, plan, cfg_gos.readout_threshold, cfg_gos.readout_fallback)
    return pairs, scores[pairs[:, 0], pairs[:, 1]], plan


def coarse_match(image_feats, point_feats, point_valid, cfg, allowed=None) -> tuple[torch.Tensor, torch.Tensor]:
    """Coarse pairs (K, 2) = [image patch, node] indices and their scores; invalid nodes never match, nor
    pairs outside ``allowed`` (P, Nn) bool when given (a prior's gate)."""
    valid_idx = point_valid.nonzero()[:, 0]
    if len(valid_idx) == 0 or len(image_feats) == 0:
        return torch.zeros((0, 2), dtype=torch.long, device=image_feats.device), image_feats.new_zeros(0)
    scores = similarity(image_feats.float(), point_feats[valid_idx].float())  # float32 also under AMP
    if allowed is not None:
        allowed = allowed[:, valid_idx]
    if cfg.gos.enabled:
        pairs, pair_scores, _ = gos(scores, cfg.gos, cfg.matching, allowed)
    else:
        m = cfg.matching
        pairs, pair_scores = mutual_topk(scores, m.coarse_topk, m.coarse_threshold, m.coarse_fallback, allowed)
    pairs = torch.stack([pairs[:, 0], valid_idx[pairs[:, 1]]], 1)
    return pairs, pair_scores
