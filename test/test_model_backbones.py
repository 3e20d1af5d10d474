"""Image / point backbones, the point pyramid, patches, Fourier embedding and the fusion transformer."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _model_pair import real_pair

from ca_i2p_core.config import get_config
from ca_i2p_core.model.image_backbone import ImageBackbone
from ca_i2p_core.model.inputs import prepare_inputs
from ca_i2p_core.model.point_backbone import PointBackbone
from ca_i2p_core.model.transformer import FourierPosition, FusionTransformer, fourier_embed
from ca_i2p_core.ops.kpconv import build_pyramid, kernel_disposition
from ca_i2p_core.ops.patches import image_patches
from ca_i2p_core.ops.sampling import sample_fine


@pytest.fixture(scope="module")
def cfg():
    return get_config("compact")


@pytest.fixture(scope="module")
def sample(tmp_path_factory, sevenscenes_root, cfg):
    return real_pair(tmp_path_factory, sevenscenes_root, cfg)[2]


def _grads_everywhere(module: torch.nn.Module) -> list[str]:
    return [
        n
        for n, p in module.named_parameters()
        if p.grad is None or not torch.isfinite(p.grad).all() or p.grad.abs().sum() == 0
    ]


def test_image_backbone_shapes_and_gradients(cfg):
    torch.manual_seed(0)
    net = ImageBackbone(cfg.image)
    image = torch.randn(1, 1, 240, 320)
    coarse, fine = net(image)
    assert coarse.shape == (1, cfg.image.coarse_dim, 30, 40)  # 1/8
    assert fine.shape == (1, cfg.image.fine_dim, 120, 160)  # 1/2, read at full resolution
    (coarse.square().mean() + fine.square().mean()).backward()
    assert _grads_everywhere(net) == []


def test_sample_fine_equals_full_resolution_upsampling():
    torch.manual_seed(0)
    fine = torch.randn(1, 4, 12, 16)
    full = torch.nn.functional.interpolate(fine, size=(48, 64), mode="bilinear", align_corners=True)
    pixels = torch.tensor([[0, 0], [63, 47], [10, 20], [33, 5]])
    got = sample_fine(fine, pixels.float(), (48, 64))
    want = full[0, :, pixels[:, 1], pixels[:, 0]].t()
    torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)


def test_pyramid_levels_are_grid_subsampled(sample, cfg):
    pts = sample["points"].numpy()
    pyr = build_pyramid(pts, cfg.point)
    sizes = [len(p) for p in pyr["points"]]
    assert sizes[0] == len(pts) and sizes == sorted(sizes, reverse=True) and sizes[-1] > 50
    for level, voxel in enumerate(cfg.point.voxel_sizes, start=1):
        keys = np.floor(pyr["points"][level] / voxel)  # means of distinct voxels: few collide
        assert len(np.unique(keys, axis=0)) > 0.9 * sizes[level]
    for level, (p, nbr) in enumerate(zip(pyr["points"], pyr["neighbors"], strict=True)):
        assert nbr.shape[1] <= cfg.point.neighbor_limits[level]
        real = nbr < len(p)
        assert real[:, 0].all() and (nbr[:, 0] == np.arange(len(p))).mean() > 0.99  # itself first
        d = np.linalg.norm(p[np.where(real, nbr, 0)] - p[:, None], axis=-1)[real]
        assert d.max() <= cfg.point.kernel_radius * 2**level + 1e-6
    for level, up in enumerate(pyr["upsampling"]):
        assert up.shape == (sizes[level],) and up.max() < sizes[level + 1]


def test_kernel_disposition_is_centre_plus_shell():
    k = kernel_disposition(15, 0.66)
    assert k.shape == (15, 3) and np.allclose(k[0], 0)
    assert np.allclose(np.linalg.norm(k[1:], axis=1), 0.66, atol=1e-6)


def test_point_backbone_shapes_and_gradients(sample, cfg):
    torch.manual_seed(0)
    inputs = prepare_inputs(sample["image"], sample["K"].numpy(), sample["points"].numpy(), cfg)
    net = PointBackbone(cfg.point)
    coarse, fine = net(inputs)
    assert coarse.shape == (len(inputs["points"][-1]), cfg.point.widths[-1])
    assert fine.shape == (len(sample["points"]), cfg.point.fine_dim)
    (coarse.square().mean() + fine.square().mean()).backward()
    assert _grads_everywhere(net) == []


def test_image_patches_partition_the_lattice():
    patches = image_patches((480, 640), (24, 32), 3, 2)
    lattice, table = patches["lattice"], patches["patch_pixels"]
    assert table.shape[0] == 24 * 32 + 12 * 16 + 6 * 8 == 1008
    counts = (table < len(lattice)).sum(1)
    assert set(counts[:768]) == {100} and set(counts[768:960]) == {400} and set(counts[960:]) == {1600}
    for level in range(3):  # every lattice pixel in exactly one patch a level
        rows = table[patches["patch_level"] == level]
        members = rows[rows < len(lattice)]
        assert np.array_equal(np.sort(members), np.arange(len(lattice)))
    u, v = lattice[table[0, :100]].T  # patch 0 = top-left 20x20 pixels
    assert u.max() < 20 and v.max() < 20


def test_fourier_embedding_dimensions_and_values():
    x = torch.tensor([[0.5, -1.0]])
    e = fourier_embed(x, 10)
    assert e.shape == (1, 42)
    torch.testing.assert_close(e[0, :2], x[0])
    torch.testing.assert_close(e[0, 2:4], torch.sin(x[0]))  # 2^0, no pi
    torch.testing.assert_close(e[0, 4:6], torch.cos(x[0]))
    torch.testing.assert_close(e[0, -2:], torch.cos(x[0] * 2**9))
    assert FourierPosition(3, 10, 16).proj.in_features == 63


def test_transformer_shapes_gradients_and_cross_attention(cfg):
    torch.manual_seed(0)
    net = FusionTransformer(cfg.transformer)
    d = cfg.transformer.d_model
    image, points = torch.randn(20, d), torch.randn(7, d)
    out_i, out_p = net(image, points)
    assert out_i.shape == (20, d) and out_p.shape == (7, d)
    (out_i.sum() + out_p.sum()).backward()
    assert _grads_everywhere(net) == []
    with torch.no_grad():  # cross layers: image tokens depend on the points
        changed, _ = net(image, points + 1.0)
    assert not torch.allclose(changed, out_i.detach())
    with pytest.raises(ValueError, match="unknown kinds"):
        bad = get_config("compact").transformer
        bad.blocks = ("self", "sideways")
        FusionTransformer(bad)
