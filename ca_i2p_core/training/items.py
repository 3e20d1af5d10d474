"""A training sample in the form the network and its losses take (inputs plus the ground truth they read)."""

from __future__ import annotations

import numpy as np

from ca_i2p_core.model.inputs import prepare_inputs
from ca_i2p_core.ops.patches import patch_overlaps
from ca_i2p_core.ops.tensors import to_numpy


def training_item(sample: dict, cfg) -> dict:
    """A ``PairDataset`` sample -> {"inputs": prepare_inputs(...), "gt": the keys ``CAI2P.loss`` reads,
    "scene": the sample's scene name (train_log.csv records it, for per-scene loss curves)}.

    The patch overlaps of the coarse loss depend on geometry only, so they are computed here (in the
    DataLoader worker) as gt["overlap_2d"], gt["overlap_3d"] (P, Nn) tensors."""
    lifted = None
    if "point_appearance" in sample:
        lifted = (to_numpy(sample["point_appearance"]), to_numpy(sample["point_seen"]))
    inputs = prepare_inputs(
        sample["image"], np.asarray(sample["K"], dtype=np.float64), np.asarray(sample["points"]), cfg, lifted
    )
    gt: dict = {k: to_numpy(sample[k]) for k in ("depth", "K", "transform", "corr_pixels", "corr_points")}
    gt["overlap_2d"], gt["overlap_3d"] = patch_overlaps(
        inputs, gt["corr_pixels"], gt["corr_points"], gt["depth"], cfg.matching.patch_pixel_stride
    )
    return {"inputs": inputs, "gt": gt, "scene": str(sample["scene"])}
