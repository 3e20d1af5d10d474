"""Coarse matching (mutual top-k, GOS / log-domain Sinkhorn) and fine matching inside patch pairs."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from ca_i2p_core.config import get_config
from ca_i2p_core.matching.coarse import coarse_match, gos, log_sinkhorn, mutual_topk, mutual_topk_mask, similarity
from ca_i2p_core.matching.fine import fine_match


def _many_to_one(pairs: torch.Tensor) -> int:
    """Matches whose image patch or node also appears in another match."""
    rows, row_counts = torch.unique(pairs[:, 0], return_counts=True)
    cols, col_counts = torch.unique(pairs[:, 1], return_counts=True)
    shared_row = row_counts[torch.searchsorted(rows, pairs[:, 0])] > 1
    shared_col = col_counts[torch.searchsorted(cols, pairs[:, 1])] > 1
    return int((shared_row | shared_col).sum())


@pytest.mark.parametrize("shape", [(1008, 380), (1008, 120)])  # the model's patches x nodes
def test_sinkhorn_marginals_after_configured_iterations(shape):
    cfg = get_config("compact").gos
    torch.manual_seed(0)
    m, n = shape
    a = F.normalize(torch.randn(m, 32), dim=1)
    b = F.normalize(a[torch.randint(0, m, (n,))] + 0.3 * torch.randn(n, 32), dim=1)  # structured scores
    plan = log_sinkhorn(1.0 - similarity(a, b), cfg.sinkhorn_epsilon, cfg.sinkhorn_iterations)
    assert cfg.sinkhorn_iterations == 10
    assert torch.all(plan >= 0)
    assert (plan.sum(1) * m - 1).abs().max() < 1e-3  # rows: 1/M each (relative error)
    assert (plan.sum(0) * n - 1).abs().max() < 1e-3  # columns: 1/N each
    assert abs(float(plan.sum()) - 1.0) < 1e-4


def test_sinkhorn_prefers_low_cost():
    cost = torch.tensor([[0.0, 1.0], [1.0, 0.0]])
    plan = log_sinkhorn(cost, 0.05, 10)
    assert plan[0, 0] > 0.49 and plan[0, 1] < 1e-6


def test_gos_fewer_many_to_one_than_mutual_topk_on_repeated_structure():
    """Repeated structure: groups of image patches that look alike (a repeated texture) face as many
    nodes that look alike. Mutual top-k links every patch of a group with every node of it."""
    cfg = get_config("compact")
    torch.manual_seed(0)
    groups, size, dim = 12, 3, 32
    prototypes = F.normalize(torch.randn(groups, dim), dim=1)
    image = F.normalize(prototypes.repeat_interleave(size, 0) + 0.05 * torch.randn(groups * size, dim), dim=1)
    points = F.normalize(prototypes.repeat_interleave(size, 0) + 0.05 * torch.randn(groups * size, dim), dim=1)
    scores = similarity(image, points)
    m = cfg.matching
    topk_pairs, _ = mutual_topk(scores, m.coarse_topk, m.coarse_threshold, m.coarse_fallback)
    # the mutual arg-max readout is one-to-one by design; the default mutual top-k readout is not (it keeps
    # the plan's confident pairs, and at least gos.readout_fallback, like top-k)
    cfg.gos.readout, cfg.gos.readout_threshold = "mutual_argmax", 0.0
    gos_pairs, _, _ = gos(scores, cfg.gos, m)
    assert len(gos_pairs) > 0
    assert _many_to_one(gos_pairs) < _many_to_one(topk_pairs)
    assert _many_to_one(gos_pairs) == 0  # mutual arg-max of the plan: one-to-one
    assert all(a // size == b // size for a, b in gos_pairs.tolist())  # and inside the right group


def _partial_overlap_scores(inside: int = 120, patches: int = 300, nodes: int = 150) -> torch.Tensor:
    """Patch i and node i (i < inside) are the overlap's true pairs (similarity 0.9); every other patch
    and node lies outside the overlap (flat, weak similarities 0.10-0.15)."""
    scores = 0.1 + 0.05 * torch.rand(patches, nodes, generator=torch.Generator().manual_seed(0))
    scores[torch.arange(inside), torch.arange(inside)] = 0.9
    return scores


def test_gos_mutual_argmax_matches_outside_the_overlap():
    """The first readout: uniform marginals make the 30 nodes outside the overlap take mass from the 180
    patches outside it, and the mutual arg-max of the plan pairs them up."""
    cfg = get_config("compact")
    cfg.gos.readout, cfg.gos.readout_threshold = "mutual_argmax", 0.0
    pairs, _, _ = gos(_partial_overlap_scores(), cfg.gos, cfg.matching)
    assert int((pairs[:, 0] >= 120).sum()) > 0


@pytest.mark.parametrize("readout", ["mutual_topk", "dustbin"])
def test_gos_readout_keeps_only_the_overlap(readout):
    cfg = get_config("compact")
    assert cfg.gos.readout == "mutual_topk" and cfg.gos.readout_fallback < 120  # the default, fallback unused
    cfg.gos.readout = readout
    pairs, scores, _ = gos(_partial_overlap_scores(), cfg.gos, cfg.matching)
    assert sorted(map(tuple, pairs.tolist())) == [(i, i) for i in range(120)]
    assert torch.all(scores == 0.9)


def test_gos_readout_keeps_the_fallback_count_on_weak_scores():
    """No plan entry reaches the mass threshold: the best gos.readout_fallback candidates by plan mass."""
    cfg = get_config("compact")
    scores = 0.1 + 0.05 * torch.rand(300, 150, generator=torch.Generator().manual_seed(1))
    pairs, _, plan = gos(scores, cfg.gos, cfg.matching)
    assert float(plan.max()) < cfg.gos.readout_threshold
    assert len(pairs) == cfg.gos.readout_fallback == 96
    candidates = mutual_topk_mask(plan, cfg.matching.coarse_topk)
    kept = torch.zeros_like(candidates)
    kept[pairs[:, 0], pairs[:, 1]] = True
    assert bool(candidates[kept].all())
    assert float(plan[kept].min()) >= float(plan[candidates & ~kept].max())


def test_mutual_topk_threshold_and_fallback():
    scores = torch.tensor([[0.9, 0.1, 0.2], [0.1, 0.8, 0.3], [0.2, 0.3, 0.4]])
    pairs, s = mutual_topk(scores, 1, 0.75, 0)
    assert pairs.tolist() == [[0, 0], [1, 1]] and torch.allclose(s, torch.tensor([0.9, 0.8]))
    pairs, _ = mutual_topk(scores, 1, 0.75, 3)  # fewer than 3 pass: best mutual ones
    assert pairs.tolist() == [[0, 0], [1, 1], [2, 2]]


def test_coarse_match_switch_and_invalid_nodes():
    cfg = get_config("compact")
    torch.manual_seed(0)
    image = F.normalize(torch.randn(30, 16), dim=1)
    points = image[[3, 7, 11, 20]].clone()
    valid = torch.tensor([True, False, True, True])
    for gos_on in (True, False):
        cfg.gos.enabled = gos_on
        pairs, scores = coarse_match(image, points, valid, cfg)
        assert 1 not in pairs[:, 1].tolist()  # the invalid node never matches
        found = {tuple(p) for p in pairs.tolist()}
        assert {(3, 0), (11, 2), (20, 3)} <= found
    cfg.gos.readout = "best_guess"
    cfg.gos.enabled = True
    with pytest.raises(ValueError, match="gos.readout"):
        coarse_match(image, points, valid, cfg)


@pytest.mark.parametrize("readout", ["off", "mutual_topk", "mutual_argmax", "dustbin"])  # off: top-k, no GOS
def test_an_allowed_mask_restricts_every_readout_to_its_pairs(readout):
    """A prior's gate: no pair outside the mask; an all-true mask changes nothing; the planted pairs it allows
    are still found."""
    cfg = get_config("compact")
    cfg.gos.enabled = readout != "off"
    cfg.gos.readout = readout if readout != "off" else cfg.gos.readout
    torch.manual_seed(0)
    image = F.normalize(torch.randn(40, 16), dim=1)
    points = image[[3, 7, 11, 20, 25]].clone()
    valid = torch.tensor([True, True, False, True, True])
    pairs, scores = coarse_match(image, points, valid, cfg)
    same, same_scores = coarse_match(image, points, valid, cfg, torch.ones(40, 5, dtype=torch.bool))
    assert torch.equal(pairs, same) and torch.equal(scores, same_scores)
    allowed = torch.zeros(40, 5, dtype=torch.bool)
    allowed[0:15, 0:3] = True  # patches 0-14 may match nodes 0-2 only (node 2 is invalid)
    allowed[18:22, 3] = True
    gated, _ = coarse_match(image, points, valid, cfg, allowed)
    assert len(gated) > 0 and bool(allowed[gated[:, 0], gated[:, 1]].all())
    assert 2 not in gated[:, 1].tolist()
    assert {(3, 0), (7, 1), (20, 3)} <= {tuple(p) for p in gated.tolist()}


def test_fine_match_recovers_planted_pairs():
    """Pixel features = point features for planted pairs; fine matching inside the coarse pair finds them."""
    cfg = get_config("compact")
    torch.manual_seed(0)
    h, w, dim = 8, 8, 16
    us, vs = np.meshgrid(np.arange(w), np.arange(h))
    lattice = torch.from_numpy(np.stack([us, vs], -1).reshape(-1, 2))  # stride 1, 64 pixels
    fine_map = torch.randn(1, dim, h, w)  # full resolution
    planted = [(5, 0), (17, 1), (40, 2)]  # (lattice index, point)
    point_fine = torch.randn(4, dim)
    for lat, pt in planted:
        u, v = lattice[lat]
        point_fine[pt] = fine_map[0, :, v, u]
    inputs = {
        "lattice": lattice,
        "points": [torch.randn(4, 3)],
        "patch_level": torch.tensor([0]),
        "patch_pixels": torch.arange(64)[None],
        "node_points": torch.tensor([[0, 1, 2, 3]]),
        "image_size": (h, w),
    }
    matches = fine_match(fine_map, point_fine, inputs, torch.tensor([[0, 0]]), torch.tensor([0.9]), cfg.matching)
    found = {(int(p[0]), int(p[1]), int(i)) for p, i in zip(matches.pixels, matches.point_indices, strict=True)}
    for lat, pt in planted:
        assert (int(lattice[lat][0]), int(lattice[lat][1]), pt) in found
    assert np.all(matches.scores > cfg.matching.fine_threshold)
    np.testing.assert_allclose(matches.points, inputs["points"][0][matches.point_indices].numpy())
