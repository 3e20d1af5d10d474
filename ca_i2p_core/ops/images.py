"""The image backbone's input normalisation, shared by training samples and inference."""

from __future__ import annotations

import numpy as np
import torch

GRAY_WEIGHTS = np.array([0.2125, 0.7154, 0.0721], dtype=np.float32)  # ITU-R BT.709 luma, as skimage


def image_tensor(rgb: np.ndarray, gray: bool) -> torch.Tensor:
    """(H, W, 3) uint8 -> (C, H, W) float32 zero-mean input of the image backbone."""
    img = rgb.astype(np.float32) / 255.0
    if gray:
        g = img @ GRAY_WEIGHTS
        return torch.from_numpy((g - g.mean())[None].copy())
    img = img - img.reshape(-1, 3).mean(axis=0)
    return torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1)))
