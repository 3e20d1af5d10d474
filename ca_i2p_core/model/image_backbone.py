"""Image backbone: an encoder and an FPN decoder to a coarse and a fine map.

Encoders (``image.encoder``): ``resnet`` (default, trained from scratch): Conv -> GroupNorm -> LeakyReLU
throughout, a 7x7 stride-2 stem (1/2), then three stages of basic blocks at widths base, 2*base, 4*base
(1/2, 1/4, 1/8); or a pretrained layout of ``pretrained_encoders`` (``xfeat``, ``efficientnet_lite0``),
initialised from its published weights when a run starts from scratch with ``image.pretrained``.
Decoder (2D3D-MATR's layout): 1x1 lateral convolutions added to the bilinearly upsampled
(align_corners=True) coarser level, then ``decoder_convs`` 3x3 convolutions a level (0: one 1x1, the
compact preset); an encoder with maps deeper than 1/8 has them merged top-down into the 1/8 map the
same way. Outputs:
- ``coarse`` (1, coarse_dim, H/8, W/8), resized to the token grid by the network;
- ``fine`` (1, fine_dim, H/2, W/2): the last layer is a 1x1 convolution, which commutes with bilinear
  upsampling, so the full-resolution fine map is obtained exactly by bilinear sampling of this map
  (``ops.sampling.sample_fine``) at any pixel, without materialising an H x W x C tensor. (2D3D-MATR runs its last
  two 3x3 convolutions after upsampling to full resolution; here they run at 1/2, which costs 1/4.)
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ca_i2p_core.model.layers import group_norm
from ca_i2p_core.model.pretrained_encoders import ENCODERS


class ConvNormAct(nn.Sequential):
    def __init__(self, cfg, in_dim, out_dim, kernel, stride=1, act=True):
        layers = [
            nn.Conv2d(in_dim, out_dim, kernel, stride, kernel // 2, bias=False),
            group_norm(out_dim, cfg.norm_groups, cfg.min_group_channels),
        ]
        if act:
            layers.append(nn.LeakyReLU(cfg.leaky_slope))
        super().__init__(*layers)


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with a residual; the shortcut is a strided 3x3 convolution when strided."""

    def __init__(self, cfg, in_dim, out_dim, stride):
        super().__init__()
        self.conv1 = ConvNormAct(cfg, in_dim, out_dim, 3, stride)
        self.conv2 = ConvNormAct(cfg, out_dim, out_dim, 3, act=False)
        self.shortcut = (
            nn.Identity()
            if stride == 1 and in_dim == out_dim
            else ConvNormAct(cfg, in_dim, out_dim, 3, stride, act=False)
        )
        self.act = nn.LeakyReLU(cfg.leaky_slope)

    def forward(self, x):
        return self.act(self.conv2(self.conv1(x)) + self.shortcut(x))


def _stage(cfg, in_dim, out_dim, blocks, stride):
    return nn.Sequential(
        *[BasicBlock(cfg, in_dim if i == 0 else out_dim, out_dim, stride if i == 0 else 1) for i in range(blocks)]
    )


def _smooth(cfg, in_dim, out_dim):
    """Decoder head of one level: ``decoder_convs`` 3x3 convolutions (the last plain), or one 1x1."""
    if cfg.decoder_convs == 0:
        return nn.Conv2d(in_dim, out_dim, 1)
    layers = [ConvNormAct(cfg, in_dim, in_dim, 3) for _ in range(cfg.decoder_convs - 1)]
    return nn.Sequential(*layers, nn.Conv2d(in_dim, out_dim, 3, padding=1))


def _up(x, like):
    return F.interpolate(x, size=like.shape[-2:], mode="bilinear", align_corners=True)


class ImageBackbone(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        b, c = cfg.base_width, cfg.coarse_dim
        self.encoder_name = cfg.encoder
        if cfg.encoder == "resnet":
            # on the module itself, not in a submodule: the parameter names of the resnet checkpoints
            self.stem = ConvNormAct(cfg, cfg.in_channels, b, 7, stride=2)
            self.layer1 = _stage(cfg, b, b, cfg.num_blocks[0], 1)
            self.layer2 = _stage(cfg, b, 2 * b, cfg.num_blocks[1], 2)
            self.layer3 = _stage(cfg, 2 * b, 4 * b, cfg.num_blocks[2], 2)
            channels: tuple[int, ...] = (b, 2 * b, 4 * b)
        elif cfg.encoder in ENCODERS:
            encoder = ENCODERS[cfg.encoder](cfg.in_channels)
            self.encoder = encoder
            channels = encoder.channels
        else:
            raise ValueError(f"unknown image.encoder {cfg.encoder!r}; expected one of {['resnet', *ENCODERS]}")
        self.lateral3 = nn.Conv2d(channels[2], c, 1)
        self.lateral2 = nn.Conv2d(channels[1], c, 1)
        self.smooth2 = _smooth(cfg, c, 2 * b)
        self.lateral1 = nn.Conv2d(channels[0], 2 * b, 1)
        self.smooth1 = _smooth(cfg, 2 * b, b)
        self.fine = nn.Conv2d(b, cfg.fine_dim, 1)
        self.lateral_deep = nn.ModuleList([nn.Conv2d(ch, c, 1) for ch in channels[3:]])  # 1/16, 1/32, ...

    def _encode(self, image: torch.Tensor) -> list[torch.Tensor]:
        """Encoder maps at 1/2, 1/4, 1/8 (and deeper)."""
        if self.encoder_name != "resnet":
            return self.encoder(image)
        x1 = self.layer1(self.stem(image))
        x2 = self.layer2(x1)
        return [x1, x2, self.layer3(x2)]

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x1, x2, x3, *deep = self._encode(image)
        coarse = self.lateral3(x3)
        if deep:
            top = self.lateral_deep[-1](deep[-1])
            for lateral, x in zip(reversed(self.lateral_deep[:-1]), reversed(deep[:-1]), strict=True):
                top = lateral(x) + _up(top, x)
            coarse = coarse + _up(top, x3)
        y2 = self.smooth2(self.lateral2(x2) + _up(coarse, x2))
        y1 = self.smooth1(self.lateral1(x1) + _up(y2, x1))
        return coarse, self.fine(y1)


class FeaturePyramid(nn.Module):
    """Image patch features of every pyramid level from the (1, d, gh, gw) fused tokens: level l + 1
    is a strided basic block of level l; each level has its own 1x1 output projection."""

    def __init__(self, cfg_image, d_model: int, levels: int):
        super().__init__()
        self.down = nn.ModuleList([BasicBlock(cfg_image, d_model, d_model, 2) for _ in range(levels - 1)])
        self.out = nn.ModuleList([nn.Conv2d(d_model, d_model, 1) for _ in range(levels)])

    def forward(self, grid: torch.Tensor) -> list[torch.Tensor]:
        maps = [grid]
        for down in self.down:
            maps.append(down(maps[-1]))
        return [proj(m) for proj, m in zip(self.out, maps, strict=True)]
