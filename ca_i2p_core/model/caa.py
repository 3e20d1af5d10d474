"""Channel Adaptive Adjustment (CA-I2P section 3.2): ICE, PCE, their fusion, and CMCF.

- ICE: three Triplet-Attention branches on the (C, H, W) image tokens. Branch 1 pools over C
  (spatial H-W attention); branch 2 rotates so W is pooled (C-H interaction); branch 3 rotates so H
  is pooled (C-W interaction). Each: GO-Pool (max and mean over the first axis) -> k x k conv 2 -> 1
  -> BatchNorm -> sigmoid -> multiply -> rotate back; the three outputs are averaged.
- PCE: Q, K, V = three bias-free C x C maps of the (N, C) point features, softmax attention scaled by
  C^-0.5. ``pce_mode="channel"`` (default, the paper's text: "channel self-attention", "inter-channel
  correlation") builds a C x C attention from Q^T K / N (the 1/N keeps the logits independent of the
  number of nodes); ``"point"`` (the paper's equation, A in R^{N x N}) builds softmax(Q K^T) over points.
  Both have exactly 3 C^2 parameters.
- Fusion: F_I <- alpha F_I + beta ICE(F_I), F_P <- lambda F_P + mu PCE(F_P), learnable scalars.
- CMCF: instance-normalise each modality, C x C covariances V_I = F^T F / HW and V_P = F^T F / N, the
  variance of each entry across the image and point covariances, 1-D k-means of those variances into
  ``cmcf_groups`` groups, the highest group (strict upper triangle) is the mask M, and
  L_f = mean over iterations of (|V_I . M|_1 + |V_P . M|_1) / |M| (normalised by the mask size as in
  RobustNet's instance-selective whitening, so L_f does not scale with C). The filtered
  (instance-normalised) features are fused back with the inputs by learnable scalars.
  The network runs one pair at a time, so "the batch" is that pair's image and point covariances.
"""

from __future__ import annotations

import torch
from torch import nn


class GOPoolGate(nn.Module):
    """GO-Pool over dim 1 of (1, A, B, C) -> conv k x k (2 -> 1) -> BN -> sigmoid -> gate the input."""

    def __init__(self, kernel: int):
        super().__init__()
        self.conv = nn.Conv2d(2, 1, kernel, padding=kernel // 2, bias=False)
        self.norm = nn.BatchNorm2d(1)

    def forward(self, x):
        pooled = torch.cat([x.max(1, keepdim=True)[0], x.mean(1, keepdim=True)], 1)
        return x * torch.sigmoid(self.norm(self.conv(pooled)))


class ICE(nn.Module):
    """Image channel enhancement on (1, C, H, W) features."""

    def __init__(self, kernel: int):
        super().__init__()
        self.spatial, self.channel_height, self.channel_width = (
            GOPoolGate(kernel),
            GOPoolGate(kernel),
            GOPoolGate(kernel),
        )

    def forward(self, x):
        spatial = self.spatial(x)  # pool C: H-W
        channel_height = self.channel_height(x.permute(0, 3, 1, 2)).permute(0, 2, 3, 1)  # pool W: C-H
        channel_width = self.channel_width(x.permute(0, 2, 1, 3)).permute(0, 2, 1, 3)  # pool H: C-W
        return (spatial + channel_height + channel_width) / 3.0


class PCE(nn.Module):
    """Point channel enhancement on (N, C) features."""

    MODES = ("channel", "point")

    def __init__(self, channels: int, mode: str):
        super().__init__()
        if mode not in self.MODES:
            raise ValueError(f"caa.pce_mode must be one of {self.MODES}, got {mode!r}")
        self.mode, self.scale = mode, channels**-0.5
        self.q = nn.Linear(channels, channels, bias=False)
        self.k = nn.Linear(channels, channels, bias=False)
        self.v = nn.Linear(channels, channels, bias=False)

    def forward(self, x):
        q, k, v = self.q(x), self.k(x), self.v(x)
        if self.mode == "channel":
            attention = torch.softmax(q.t() @ k / len(x) * self.scale, dim=-1)  # (C, C)
            return v @ attention.t()
        attention = torch.softmax(q @ k.t() * self.scale, dim=-1)  # (N, N)
        return attention @ v


class WeightedSum(nn.Module):
    """a * x + b * y with learnable scalars a, b."""

    def __init__(self, init: tuple):
        super().__init__()
        self.a = nn.Parameter(torch.tensor(float(init[0])))
        self.b = nn.Parameter(torch.tensor(float(init[1])))

    def forward(self, x, y):
        return self.a * x + self.b * y


def instance_norm(x: torch.Tensor, eps: float) -> torch.Tensor:
    """(M, C): zero mean, unit variance per channel over the M tokens of one sample."""
    return (x - x.mean(0)) / torch.sqrt(x.var(0, unbiased=False) + eps)


@torch.no_grad()
def kmeans_1d(values: torch.Tensor, groups: int, iterations: int) -> torch.Tensor:
    """Labels 0..groups-1 of a 1-D k-means, ordered so the last label has the highest centre.

    Deterministic: centres start at evenly spaced quantiles.
    """
    centres = torch.quantile(values, torch.linspace(0.0, 1.0, groups, dtype=values.dtype, device=values.device))
    for _ in range(iterations):
        labels = (values[:, None] - centres[None]).abs().argmin(1)
        for g in range(groups):
            members = values[labels == g]
            if len(members):
                centres[g] = members.mean()
    order = torch.argsort(centres)
    rank = torch.empty_like(order)
    rank[order] = torch.arange(groups, device=values.device)
    return rank[(values[:, None] - centres[None]).abs().argmin(1)]


@torch.no_grad()
def sensitive_mask(cov_image: torch.Tensor, cov_points: torch.Tensor, groups: int, iterations: int) -> torch.Tensor:
    """Strict-upper-triangle mask of the covariance entries whose cross-modal variance is in the top group."""
    cov_image, cov_points = cov_image.float(), cov_points.float()
    mean = (cov_image + cov_points) / 2
    variance = ((cov_image - mean) ** 2 + (cov_points - mean) ** 2) / 2
    channels = variance.shape[0]
    rows, cols = torch.triu_indices(channels, channels, offset=1, device=variance.device)
    labels = kmeans_1d(variance[rows, cols], groups, iterations)
    mask = torch.zeros_like(variance)
    top = labels == groups - 1
    mask[rows[top], cols[top]] = 1.0
    return mask


class CMCF(nn.Module):
    def __init__(self, cfg_caa):
        super().__init__()
        self.cfg = cfg_caa
        self.image_fusion = nn.ModuleList(
            [WeightedSum(cfg_caa.cmcf_fusion_init) for _ in range(cfg_caa.cmcf_iterations)]
        )
        self.point_fusion = nn.ModuleList(
            [WeightedSum(cfg_caa.cmcf_fusion_init) for _ in range(cfg_caa.cmcf_iterations)]
        )

    def forward(self, image: torch.Tensor, points: torch.Tensor):
        """(HW, C), (N, C) -> filtered (HW, C), (N, C) and L_f."""
        cfg, losses = self.cfg, []
        image, points = image.float(), points.float()  # statistics in float32 also under AMP
        for image_fusion, point_fusion in zip(self.image_fusion, self.point_fusion, strict=True):
            image_n, points_n = instance_norm(image, cfg.cmcf_eps), instance_norm(points, cfg.cmcf_eps)
            cov_image = image_n.t() @ image_n / len(image_n)
            cov_points = points_n.t() @ points_n / len(points_n)
            mask = sensitive_mask(cov_image, cov_points, cfg.cmcf_groups, cfg.cmcf_kmeans_iterations)
            size = mask.sum().clamp(min=1.0)
            losses.append(((cov_image * mask).abs().sum() + (cov_points * mask).abs().sum()) / size)
            image, points = image_fusion(image, image_n), point_fusion(points, points_n)
        return image, points, torch.stack(losses).mean()
