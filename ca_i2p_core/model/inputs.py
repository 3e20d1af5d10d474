"""Everything the network needs that is not learned, built outside autograd (numpy / scipy).

``prepare_inputs(image, K, points, cfg)`` is called by ``training.items.training_item`` and by ``Registrar``;
the network itself only runs torch ops on its result. It uses no depth.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from ca_i2p_core.ops.images import image_tensor
from ca_i2p_core.ops.kpconv import build_pyramid
from ca_i2p_core.ops.patches import image_patches, node_patches


def prepare_image(image, cfg) -> torch.Tensor:
    """Image -> (1, C, h, w) float32 at ``image.input_scale``.

    ``image``: (H, W) or (H, W, 3) uint8 (normalised here with the data layer's ``image_tensor``:
    gray minus its own mean, or RGB minus each channel's mean, per ``data.gray``), or a (C, H, W) float
    tensor that is already normalised (a ``PairDataset`` sample's "image").
    """
    if torch.is_tensor(image):
        tensor = image.float()
    else:
        img = np.asarray(image)
        tensor = image_tensor(np.repeat(img[..., None], 3, axis=2) if img.ndim == 2 else img, cfg.data.gray)
    if tensor.shape[0] != cfg.image.in_channels:
        raise ValueError(
            f"image has {tensor.shape[0]} channels but image.in_channels is {cfg.image.in_channels} "
            f"(data.gray={cfg.data.gray})"
        )
    tensor = tensor[None]
    if cfg.image.input_scale != 1.0:
        size = [max(1, round(s * cfg.image.input_scale)) for s in tensor.shape[2:]]
        tensor = F.interpolate(tensor, size=size, mode="bilinear", align_corners=False, antialias=True)
    return tensor.contiguous()


def prepare_inputs(image: np.ndarray, K: np.ndarray, points: np.ndarray, cfg, appearance=None) -> dict:
    """Network inputs for one image / cloud pair.

    ``points`` are used as given (level 0 of the pyramid); callers cap their number
    (``data.max_points``). Returned keys (torch tensors unless noted):
    image (1, C, h, w); K (3, 3) float64; image_size (H, W) tuple; points / neighbors / subsampling /
    upsampling: lists per pyramid level (see ``kpconv.build_pyramid``); node_points (Nn, max) padded with
    N; node_counts, node_valid (Nn,); point_node (N,) node of each level-0 point or -1; lattice (L, 2)
    full-resolution pixels (u, v); patch_pixels (P, max) padded with L; patch_level (P,);
    lattice_patch (L, levels). ``appearance``: optional ((N, D) float32 lifted descriptors, (N,) bool seen)
    of the points, as point_appearance / point_seen (read when ``point.appearance_input`` is on).
    """
    points = np.asarray(points, dtype=np.float32)
    height, width = image.shape[-2:] if torch.is_tensor(image) else np.asarray(image).shape[:2]
    pyramid = build_pyramid(points, cfg.point)
    nodes = node_patches(points, pyramid["points"][-1], cfg.matching.patch_max_points, cfg.matching.patch_min_points)
    patches = image_patches(
        (height, width), cfg.transformer.token_grid, cfg.transformer.pyramid_levels, cfg.matching.patch_pixel_stride
    )
    inputs = {
        "image": prepare_image(image, cfg),
        "K": torch.tensor(np.asarray(K, dtype=np.float64)),
        "image_size": (int(height), int(width)),
    }
    for key, arrays in pyramid.items():
        inputs[key] = [torch.from_numpy(a) for a in arrays]
    for key, value in {**nodes, **patches}.items():
        inputs[key] = torch.from_numpy(np.asarray(value))
    if appearance is not None:
        descriptors, seen = appearance
        if len(descriptors) != len(points) or len(seen) != len(points):
            raise ValueError(f"appearance: {len(descriptors)} descriptors for {len(points)} points; expected one each")
        inputs["point_appearance"] = torch.from_numpy(np.asarray(descriptors, dtype=np.float32))
        inputs["point_seen"] = torch.from_numpy(np.asarray(seen, dtype=bool))
    return inputs


def inputs_to(inputs: dict, device) -> dict:
    """Move every tensor (also inside the per-level lists) to ``device``."""

    def move(v):
        if torch.is_tensor(v):
            return v.to(device)
        if isinstance(v, list):
            return [move(x) for x in v]
        return v

    return {k: move(v) for k, v in inputs.items()}
