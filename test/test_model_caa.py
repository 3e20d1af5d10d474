"""CAA: ICE, PCE (both modes), fusion scalars and CMCF (mask, L_f, fusion)."""

from __future__ import annotations

import pytest
import torch

from ca_i2p_core.config import get_config
from ca_i2p_core.model.caa import CMCF, ICE, PCE, kmeans_1d, sensitive_mask


def _count(m):
    return sum(p.numel() for p in m.parameters())


def test_ice_parameter_count_and_shapes():
    k = 7
    ice = ICE(k)
    # three branches, each a 2->1 k x k conv without bias and a BatchNorm (weight, bias)
    assert _count(ice) == 3 * (2 * k * k + 2) == 300
    x = torch.randn(1, 16, 6, 8, requires_grad=True)
    y = ice(x)
    assert y.shape == x.shape
    y.square().sum().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in ice.parameters())


def test_ice_branches_attend_to_their_axes():
    torch.manual_seed(0)
    ice = ICE(7).eval()
    x = torch.randn(1, 8, 6, 10)
    spatial = ice.spatial(x) / x  # gate of branch 1 depends on (h, w) only
    assert torch.allclose(spatial, spatial[:, :1].expand_as(spatial), atol=1e-5)
    ch = ice.channel_height(x.permute(0, 3, 1, 2)).permute(0, 2, 3, 1) / x  # gate on (c, h)
    assert torch.allclose(ch, ch[..., :1].expand_as(ch), atol=1e-5)
    cw = ice.channel_width(x.permute(0, 2, 1, 3)).permute(0, 2, 1, 3) / x  # gate on (c, w)
    assert torch.allclose(cw, cw[:, :, :1].expand_as(cw), atol=1e-5)


@pytest.mark.parametrize("mode", ["channel", "point"])
def test_pce_parameter_count_modes_and_gradients(mode):
    c = 32
    pce = PCE(c, mode)
    assert _count(pce) == 3 * c * c  # three bias-free C x C maps
    x = torch.randn(50, c, requires_grad=True)
    y = pce(x)
    assert y.shape == x.shape
    y.square().sum().backward()
    assert all(p.grad.abs().sum() > 0 for p in pce.parameters())


def test_pce_modes_differ_and_bad_mode_is_rejected():
    torch.manual_seed(0)
    a, b = PCE(16, "channel"), PCE(16, "point")
    b.load_state_dict(a.state_dict())
    x = torch.randn(30, 16)
    assert not torch.allclose(a(x), b(x))
    # point attention mixes points: permuting the points permutes the output; channel attention too
    perm = torch.randperm(30)
    torch.testing.assert_close(b(x[perm]), b(x)[perm], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(a(x[perm]), a(x)[perm], atol=1e-5, rtol=1e-5)
    with pytest.raises(ValueError, match="pce_mode"):
        PCE(16, "pixel")


def test_kmeans_orders_groups_by_centre():
    values = torch.tensor([0.0, 0.1, 0.05, 5.0, 5.2, 10.0, 10.5, 9.8])
    labels = kmeans_1d(values, 3, 10)
    assert labels.tolist() == [0, 0, 0, 1, 1, 2, 2, 2]


def test_sensitive_mask_is_strict_upper_top_variance_group():
    torch.manual_seed(0)
    c = 12
    cov_i, cov_p = torch.eye(c), torch.eye(c)
    cov_i[2, 5] = cov_i[5, 2] = 3.0  # image and point disagree strongly on (2, 5) and (1, 7)
    cov_i[1, 7] = cov_i[7, 1] = -2.5
    mask = sensitive_mask(cov_i, cov_p, 3, 10)
    assert torch.equal(mask, torch.triu(mask, diagonal=1))  # strict upper triangle
    assert mask[2, 5] == 1 and mask[1, 7] == 1 and mask.sum() == 2


def test_cmcf_loss_fusion_and_gradients():
    torch.manual_seed(0)
    cfg = get_config("compact").caa
    cmcf = CMCF(cfg)
    image = torch.randn(100, 16, requires_grad=True)
    points = (torch.randn(40, 16) @ torch.randn(16, 16)).requires_grad_()  # correlated channels
    fi, fp, loss = cmcf(image, points)
    assert fi.shape == image.shape and fp.shape == points.shape
    assert loss > 0 and torch.isfinite(loss)
    loss.backward(retain_graph=True)
    assert image.grad.abs().sum() > 0 and points.grad.abs().sum() > 0
    (fi.sum() + fp.sum()).backward()
    assert all(p.grad is not None for p in cmcf.parameters())
    # with identical modalities nothing is cross-modally sensitive in particular: the loss stays small
    same, _, loss_same = cmcf(points.detach(), points.detach())
    assert loss_same < loss


def test_cmcf_iterations_average_the_loss():
    cfg = get_config("compact").caa
    cfg.cmcf_iterations = 3
    cmcf = CMCF(cfg)
    assert len(cmcf.image_fusion) == 3 and _count(cmcf) == 3 * 2 * 2
    _, _, loss = cmcf(torch.randn(64, 8), torch.randn(30, 8))
    assert torch.isfinite(loss)
