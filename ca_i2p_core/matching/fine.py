"""Fine matching inside coarse patch pairs (2D3D-MATR): cosine similarity mapped to [0, 1], mutual
top-k inside each pair, a threshold, and the union of all pairs with duplicates removed."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from ca_i2p_core.ops.sampling import sample_fine


@dataclass
class Matches:
    pixels: np.ndarray  # (M, 2) float64 full-resolution (u, v)
    points: np.ndarray  # (M, 3) float64 in the cloud frame
    point_indices: np.ndarray  # (M,) int64 into the level-0 points given to prepare_inputs
    scores: np.ndarray  # (M,) fine similarity in [0, 1]
    patch_pairs: np.ndarray  # (K, 2) int64 [image patch, node] coarse pairs
    patch_scores: np.ndarray  # (K,) coarse scores

    def __len__(self) -> int:
        return len(self.pixels)

    def subset(self, keep: np.ndarray) -> Matches:
        """The matches where ``keep`` (M,) bool is True; the coarse pairs unchanged."""
        return Matches(
            self.pixels[keep],
            self.points[keep],
            self.point_indices[keep],
            self.scores[keep],
            self.patch_pairs,
            self.patch_scores,
        )


def _mutual_topk_batched(sim: torch.Tensor, k: int) -> torch.Tensor:
    b, m, n = sim.shape
    row = torch.zeros_like(sim, dtype=torch.bool).scatter_(2, sim.topk(min(k, n), dim=2).indices, True)
    col = torch.zeros_like(sim, dtype=torch.bool).scatter_(1, sim.topk(min(k, m), dim=1).indices, True)
    return row & col


def fine_match(
    image_fine: torch.Tensor, point_fine: torch.Tensor, inputs: dict, pairs: torch.Tensor, pair_scores: torch.Tensor, mc
) -> Matches:
    """Pixel-point matches inside the coarse ``pairs`` (K, 2) [image patch, node].

    ``image_fine`` (1, C, h, w) and ``point_fine`` (N, C) are the network's fine features; ``inputs`` is
    the geometry ``prepare_inputs`` built (lattice, patch_pixels, patch_level, node_points, points,
    image_size); ``mc`` is the MatchingConfig."""
    lattice = inputs["lattice"]
    points = inputs["points"][0]
    point_fine = F.normalize(point_fine.float(), dim=1)  # float32 also under AMP
    point_fine = torch.cat([point_fine, point_fine.new_zeros(1, point_fine.shape[1])])
    found_pix, found_pts, found_scores = [], [], []
    for level in torch.unique(inputs["patch_level"]).tolist():
        sel = pairs[inputs["patch_level"][pairs[:, 0]] == level]
        if len(sel) == 0:
            continue
        pix_idx = inputs["patch_pixels"][sel[:, 0]]  # (B, P) into lattice
        width = int((pix_idx < len(lattice)).sum(1).max())
        pix_idx = pix_idx[:, :width]
        pt_idx = inputs["node_points"][sel[:, 1]]  # (B, Q) into points
        pix_valid, pt_valid = pix_idx < len(lattice), pt_idx < len(points)
        needed, local = torch.unique(pix_idx[pix_valid], return_inverse=True)
        feats = F.normalize(sample_fine(image_fine.float(), lattice[needed].float(), inputs["image_size"]), dim=1)
        pix_feats = feats.new_zeros(*pix_idx.shape, feats.shape[1])
        pix_feats[pix_valid] = feats[local]
        sim = (1.0 + pix_feats @ point_fine[pt_idx].transpose(1, 2)) / 2.0  # (B, P, Q)
        sim = sim.masked_fill(~(pix_valid[:, :, None] & pt_valid[:, None, :]), -1.0)
        keep = _mutual_topk_batched(sim, mc.fine_topk) & (sim > mc.fine_threshold)
        b, p, q = keep.nonzero(as_tuple=True)
        found_pix.append(pix_idx[b, p])
        found_pts.append(pt_idx[b, q])
        found_scores.append(sim[b, p, q])
    if found_pix:
        pix, pts, scores = torch.cat(found_pix), torch.cat(found_pts), torch.cat(found_scores)
        key = pix * (len(points) + 1) + pts
        _, first_np = np.unique(key.cpu().numpy(), return_index=True)
        first = torch.from_numpy(first_np).to(pix.device)
        pix, pts, scores = pix[first], pts[first], scores[first]
    else:
        pix = pts = torch.zeros(0, dtype=torch.long)
        scores = torch.zeros(0)
    return Matches(
        pixels=lattice[pix].cpu().numpy().astype(np.float64),
        points=points[pts].cpu().numpy().astype(np.float64),
        point_indices=pts.cpu().numpy().astype(np.int64),
        scores=scores.detach().cpu().numpy().astype(np.float64),
        patch_pairs=pairs.cpu().numpy().astype(np.int64),
        patch_scores=pair_scores.detach().float().cpu().numpy().astype(np.float64),
    )
