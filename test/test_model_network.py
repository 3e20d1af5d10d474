"""CAI2P on a real 7-Scenes pair: output shapes, losses, gradients, switches and the presets."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _model_pair import real_pair

from ca_i2p_core.config import ABLATIONS, get_config
from ca_i2p_core.model import CAI2P
from ca_i2p_core.ops.patches import patch_overlaps
from ca_i2p_core.registrar import match_features
from ca_i2p_core.training.items import training_item


@pytest.fixture(scope="module")
def item(tmp_path_factory, sevenscenes_root):
    cfg = get_config("compact")
    return training_item(real_pair(tmp_path_factory, sevenscenes_root, cfg)[2], cfg)


def _model(ablation="M8", **changes):
    cfg = get_config("compact", ablation)
    for key, value in changes.items():
        section, name = key.split("__")
        setattr(getattr(cfg, section), name, value)
    torch.manual_seed(0)
    return CAI2P(cfg)


def test_forward_outputs(item):
    model = _model()
    out = model(item["inputs"])
    inputs, d = item["inputs"], model.cfg.transformer.d_model
    assert out["patch_feats"].shape == (1008, d)
    assert out["node_feats"].shape == (len(inputs["points"][-1]), d)
    torch.testing.assert_close(out["patch_feats"].norm(dim=1), torch.ones(1008))
    assert out["point_fine"].shape == (len(inputs["points"][0]), model.cfg.point.fine_dim)
    assert out["image_fine"].shape[:2] == (1, model.cfg.image.fine_dim)
    assert out["cmcf_loss"] > 0
    assert set(out["timings"]) == {"image_backbone", "point_backbone", "transformer", "caa"}


def test_losses_and_gradients_reach_every_parameter(item):
    model = _model()
    losses = model.loss(model(item["inputs"]), item["gt"], torch.Generator().manual_seed(0))
    assert set(losses) == {"total", "coarse", "fine", "cmcf"}
    assert all(torch.isfinite(v) and v > 0 for v in losses.values())
    lc = model.cfg.loss
    torch.testing.assert_close(
        losses["total"], lc.l1_cmcf * losses["cmcf"] + lc.l2_coarse * losses["coarse"] + lc.l3_fine * losses["fine"]
    )
    losses["total"].backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
    assert missing == []
    zero = [n for n, p in model.named_parameters() if p.grad.abs().sum() == 0]
    assert zero == []


def test_patch_overlaps_agree_with_ground_truth(item):
    inputs, gt = item["inputs"], item["gt"]
    o2d, o3d = patch_overlaps(inputs, gt["corr_pixels"], gt["corr_points"], gt["depth"], 4)
    assert o2d.shape == o3d.shape == (1008, len(inputs["node_valid"]))
    assert float(o2d.min()) >= 0 and float(o2d.max()) <= 1 and float(o3d.max()) <= 1
    assert ((o2d > 0) == (o3d > 0)).all()  # an overlapping pair overlaps on both sides
    # brute force for the best pair: distinct lattice pixels / node points that correspond
    p, n = np.unravel_index(int(torch.argmax(torch.minimum(o2d, o3d))), o2d.shape)
    lattice = inputs["lattice"].numpy()
    members = inputs["patch_pixels"][p].numpy()
    members = lattice[members[members < len(lattice)]]
    in_node = inputs["point_node"].numpy()[gt["corr_points"]] == n
    in_patch = np.zeros(len(gt["corr_pixels"]), dtype=bool)
    keys = {tuple(m) for m in members}
    in_patch[:] = [tuple(c) in keys for c in gt["corr_pixels"]]
    hit = in_node & in_patch
    valid = (gt["depth"][members[:, 1], members[:, 0]] > 0).sum()
    assert o2d[p, n] == pytest.approx(len({tuple(c) for c in gt["corr_pixels"][hit]}) / valid, abs=1e-6)
    assert o3d[p, n] == pytest.approx(len(set(gt["corr_points"][hit])) / int(inputs["node_counts"][n]), abs=1e-6)
    assert int(((o2d > 0.3) & (o3d > 0.3)).sum()) > 50  # positives exist on this high-overlap pair


@pytest.mark.parametrize("row", sorted(ABLATIONS))
def test_ablation_rows_switch_modules(row, item):
    ice, pce, cmcf, gos = ABLATIONS[row]
    model = _model(row)
    assert (model.ice is not None, model.pce is not None, model.cmcf is not None, model.cfg.gos.enabled) == (
        ice,
        pce,
        cmcf,
        gos,
    )
    if row in ("M1", "M8"):
        with torch.no_grad():
            out = model(item["inputs"])
        assert (float(out["cmcf_loss"]) > 0) == cmcf


def test_switches_change_what_they_should(item):
    """Turning ICE off changes the image patch features but not the point nodes before the fusion
    (the transformer is shared); GOS only changes the coarse selection, not the features."""
    with torch.no_grad():
        full = _model("M8").eval()
        no_ice = _model("M8", caa__ice=False).eval()
        no_ice.load_state_dict({k: v for k, v in full.state_dict().items() if not k.startswith("ice")}, strict=False)
        a, b = full(item["inputs"]), no_ice(item["inputs"])
        assert not torch.allclose(a["patch_feats"], b["patch_feats"])
        torch.testing.assert_close(a["point_fine"], b["point_fine"])  # backbones untouched
        topk = _model("M8", gos__enabled=False).eval()
        topk.load_state_dict(full.state_dict())
        c = topk(item["inputs"])
        torch.testing.assert_close(a["patch_feats"], c["patch_feats"])
        inputs = item["inputs"]
        pairs_gos = match_features(a, inputs, full.cfg, {}).patch_pairs
        pairs_topk = match_features(c, inputs, topk.cfg, {}).patch_pairs
        assert not np.array_equal(pairs_gos, pairs_topk)
        # GOS reads the plan's mutual top-k (docs/gos_readout.md): not one-to-one by design (the old mutual
        # arg-max was, and matched patches outside the overlap); an untrained plan is weak: the fallback count
        assert len(pairs_gos) == full.cfg.gos.readout_fallback


def test_paper_preset_parameter_count():
    """The paper's Table: 31.05 M base, 31.25 M with ICE + PCE (our widths give 30.71 M / 30.91 M)."""
    counts = {row: sum(p.numel() for p in CAI2P(get_config("paper", row)).parameters()) for row in ("M1", "M4")}
    assert 30.0e6 < counts["M1"] < 31.5e6
    d = get_config("paper").transformer.d_model
    assert counts["M4"] - counts["M1"] == 3 * d * d + 3 * (2 * 7 * 7 + 2) + 4  # PCE + ICE + fusion scalars


def test_fine_dims_must_agree():
    cfg = get_config("compact")
    cfg.point.fine_dim = 32
    with pytest.raises(ValueError, match="fine_dim"):
        CAI2P(cfg)
