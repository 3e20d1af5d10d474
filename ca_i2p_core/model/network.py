"""CAI2P: backbones -> fusion transformer -> CAA (ICE, PCE, CMCF) -> patch features; loss.

The network handles one image / cloud pair at a time (2D3D-MATR trains with batch size 1); a trainer
with a larger batch sums the per-pair losses. Switches: ``caa.ice``, ``caa.pce``, ``caa.cmcf``
build or skip their modules. Matching the features is ``ca_i2p_core.matching`` (the registrar calls it).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ca_i2p_core.model.caa import CMCF, ICE, PCE, WeightedSum
from ca_i2p_core.model.image_backbone import FeaturePyramid, ImageBackbone
from ca_i2p_core.model.losses import coarse_loss, fine_loss
from ca_i2p_core.model.point_backbone import PointBackbone
from ca_i2p_core.model.transformer import FourierPosition, FusionTransformer
from ca_i2p_core.ops.timing import StageTimer


class CAI2P(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        if cfg.image.fine_dim != cfg.point.fine_dim:
            raise ValueError(f"image.fine_dim ({cfg.image.fine_dim}) must equal point.fine_dim ({cfg.point.fine_dim})")
        self.cfg = cfg
        t, d = cfg.transformer, cfg.transformer.d_model
        self.image_backbone = ImageBackbone(cfg.image)
        self.point_backbone = PointBackbone(cfg.point)
        self.image_in = nn.Linear(cfg.image.coarse_dim, d)
        self.point_in = nn.Linear(cfg.point.widths[-1], d)
        self.image_position = FourierPosition(2, t.fourier_frequencies, d)
        self.point_position = FourierPosition(3, t.fourier_frequencies, d)
        self.transformer = FusionTransformer(t)
        c = cfg.caa
        self.ice = ICE(c.ice_kernel) if c.ice else None
        self.ice_fusion = WeightedSum(c.fusion_init) if c.ice else None
        self.pce = PCE(d, c.pce_mode) if c.pce else None
        self.pce_fusion = WeightedSum(c.fusion_init) if c.pce else None
        self.cmcf = CMCF(c) if c.cmcf else None
        self.pyramid = FeaturePyramid(cfg.image, d, t.pyramid_levels)
        self.point_out = nn.Linear(d, d)

    @staticmethod
    def _grid_positions(gh: int, gw: int, device) -> torch.Tensor:
        v, u = torch.meshgrid(
            torch.linspace(0, 1, gh, device=device), torch.linspace(0, 1, gw, device=device), indexing="ij"
        )
        return torch.stack([u, v], -1).reshape(-1, 2)

    def forward(self, inputs: dict) -> dict:
        """Features of one pair. Output keys: patch_feats (P, d) and node_feats (Nn, d), L2-normalised;
        image_fine (1, Cf, h/2, w/2) (sample with ``sample_fine``); point_fine (N, Cf); node_valid (Nn,);
        cmcf_loss (scalar, 0 without CMCF); timings {stage: s}; inputs (the given dict)."""
        timings: dict = {}
        timer = StageTimer(timings)
        gh, gw = self.cfg.transformer.token_grid
        coarse_map, image_fine = self.image_backbone(inputs["image"])
        timer.lap("image_backbone")
        node_raw, point_fine = self.point_backbone(inputs)
        timer.lap("point_backbone")

        tokens = F.interpolate(coarse_map, size=(gh, gw), mode="bilinear", align_corners=True)
        tokens = tokens[0].flatten(1).t()  # (gh gw, C)
        nodes = inputs["points"][-1]
        image = self.image_in(tokens) + self.image_position(self._grid_positions(gh, gw, tokens.device))
        points = self.point_in(node_raw) + self.point_position(nodes - nodes.mean(0))
        image, points = self.transformer(image, points)
        timer.lap("transformer")

        if self.ice is not None and self.ice_fusion is not None:  # built together (caa.ice)
            grid = image.t().reshape(1, -1, gh, gw)
            image = self.ice_fusion(image, self.ice(grid)[0].flatten(1).t())
        if self.pce is not None and self.pce_fusion is not None:  # built together (caa.pce)
            points = self.pce_fusion(points, self.pce(points))
        cmcf_loss = image.new_zeros(())
        if self.cmcf is not None:
            image, points, cmcf_loss = self.cmcf(image, points)
        timer.lap("caa")

        levels = self.pyramid(image.t().reshape(1, -1, gh, gw))
        patch_feats = F.normalize(torch.cat([lvl[0].flatten(1).t() for lvl in levels]), dim=1)
        node_feats = F.normalize(self.point_out(points), dim=1)
        timer.lap("caa")
        return {
            "patch_feats": patch_feats,
            "node_feats": node_feats,
            "image_fine": image_fine,
            "point_fine": point_fine,
            "node_valid": inputs["node_valid"],
            "cmcf_loss": cmcf_loss,
            "timings": timings,
            "inputs": inputs,
        }

    def loss(self, out: dict, gt: dict, generator: torch.Generator | None = None) -> dict:
        """Losses of one pair. ``gt`` holds the data layer's sample keys depth (H, W) metres,
        K (3, 3), transform (4, 4) cloud_to_image, corr_pixels (M, 2) int (u, v), corr_points (M,) int
        into the points given to prepare_inputs. Returns {"total", "coarse", "fine", "cmcf"}."""
        lc = self.cfg.loss
        coarse = coarse_loss(out, gt, self.cfg)
        fine = fine_loss(out, gt, self.cfg, generator)
        cmcf = out["cmcf_loss"]
        total = lc.l1_cmcf * cmcf + lc.l2_coarse * coarse + lc.l3_fine * fine
        return {"total": total, "coarse": coarse, "fine": fine, "cmcf": cmcf}
