"""Reading a feature map at sub-pixel positions."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def sample_fine(fine: torch.Tensor, pixels: torch.Tensor, image_size: tuple[int, int]) -> torch.Tensor:
    """Features (M, C) of the full-resolution fine map at full-resolution pixels (M, 2) (u, v).

    Equals upsampling ``fine`` to ``image_size`` with bilinear align_corners=True and reading the
    pixels, because align_corners maps pixel 0 and pixel W-1 onto the map's first and last column.
    """
    height, width = image_size
    grid = torch.stack(
        [2.0 * pixels[:, 0] / max(width - 1, 1) - 1.0, 2.0 * pixels[:, 1] / max(height - 1, 1) - 1.0], dim=-1
    ).to(fine.dtype)
    out = F.grid_sample(fine, grid[None, None], mode="bilinear", align_corners=True)  # (1, C, 1, M)
    return out[0, :, 0].t()
