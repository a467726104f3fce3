import pytest
import torch

from opencood_radar.models.bev import DownsampleConv, PointPillarScatter, build_bev_backbone
from opencood_radar.errors import ModelConfigError


def test_scatter_places_features_nz1():
    sc = PointPillarScatter.from_config({"num_features": 3, "grid_size": [5, 4, 1]})
    feats = torch.arange(6.0).view(2, 3)
    coords = torch.tensor([[0, 0, 1, 2], [1, 0, 3, 4]])
    out = sc(feats, coords, batch_size=2)
    assert out.shape == (2, 3, 4, 5) and sc.out_channels == 3
    assert torch.equal(out[0, :, 1, 2], feats[0]) and torch.equal(out[1, :, 3, 4], feats[1])
    assert out.abs().sum() == feats.abs().sum()


def test_scatter_nz2_stacks_z_slices_into_channels():
    sc = PointPillarScatter(2, (3, 3, 2))
    assert sc.out_channels == 4
    feats = torch.tensor([[1.0, 2.0], [3.0, 4.0]])
    coords = torch.tensor([[0, 0, 1, 1], [0, 1, 1, 1]])  # same (y, x), z = 0 and 1
    out = sc(feats, coords, 1)
    assert out.shape == (1, 4, 3, 3)
    # channel c * nz + z
    assert out[0, :, 1, 1].tolist() == [1.0, 3.0, 2.0, 4.0]
    feats.requires_grad_(True)
    sc(feats, coords, 1).sum().backward()
    assert torch.equal(feats.grad, torch.ones_like(feats))


def test_scatter_errors(monkeypatch):
    sc = PointPillarScatter(2, (3, 3, 1))
    monkeypatch.setenv("OPENCOOD_RADAR_DEBUG", "1")  # the coordinate check reads the device: debug mode only
    with pytest.raises(ValueError, match="out of the grid"):
        sc(torch.ones(1, 2), torch.tensor([[0, 0, 3, 0]]), 1)
    with pytest.raises(ValueError, match=r"\(M, 2\)"):
        sc(torch.ones(1, 3), torch.tensor([[0, 0, 0, 0]]), 1)
    with pytest.raises(ModelConfigError, match="grid_size"):
        PointPillarScatter.from_config({"num_features": 2})


def _bb(**kw):
    cfg = {"layer_nums": [1, 1, 1], "layer_strides": [2, 2, 2], "num_filters": [8, 16, 32],
           "upsample_strides": [1, 2, 4], "num_upsample_filter": [8, 8, 8]}
    cfg.update(kw)
    return build_bev_backbone(cfg, 6)


def test_backbone_shapes_and_levels():
    bb = _bb()
    x = torch.randn(2, 6, 32, 32)
    out = bb(x)
    assert out.shape == (2, 24, 16, 16) and bb.out_channels == 24 and bb.stride == 2
    levels = bb.forward_levels(x)
    assert [tuple(f.shape) for f in levels] == [(2, 8, 16, 16), (2, 16, 8, 8), (2, 32, 4, 4)]
    assert isinstance(bb.blocks, torch.nn.ModuleList) and isinstance(bb.deblocks, torch.nn.ModuleList)
    bb.eval()
    assert torch.allclose(bb.upsample_and_concat(bb.forward_levels(x)), bb(x))


def test_backbone_fractional_upsample_and_extra_deblock():
    bb = _bb(upsample_strides=[0.5, 1, 2], num_upsample_filter=[4, 4, 4])
    assert bb(torch.randn(1, 6, 32, 32)).shape == (1, 12, 8, 8) and bb.stride == 4
    bb = _bb(upsample_strides=[1, 2, 4, 2], num_upsample_filter=[8, 8, 8, 5])
    assert bb(torch.randn(1, 6, 32, 32)).shape == (1, 5, 32, 32) and bb.out_channels == 5


def test_backbone_config_errors():
    with pytest.raises(ModelConfigError, match="layer_num"):
        build_bev_backbone({"layer_num": [1]}, 4)
    with pytest.raises(ModelConfigError, match="num_filters"):
        _bb(num_filters=[8, 16])
    with pytest.raises(ValueError, match="expected \\(N, 6"):
        _bb()(torch.randn(1, 5, 8, 8))


def test_downsample_conv():
    dc = DownsampleConv.from_config({"kernal_size": [3], "stride": [2], "padding": [1], "dim": [10], "input_dim": 24}, 24)
    assert dc(torch.randn(1, 24, 16, 16)).shape == (1, 10, 8, 8) and dc.out_channels == 10
    dc2 = DownsampleConv(8, [6, 4], [3, 3], [1, 1], [1, 1])
    assert dc2(torch.randn(2, 8, 5, 5)).shape == (2, 4, 5, 5)
    with pytest.raises(ModelConfigError, match="disagrees"):
        DownsampleConv.from_config({"kernal_size": [3], "stride": [1], "padding": [1], "dim": [4], "input_dim": 7}, 8)
    with pytest.raises(ModelConfigError, match="kernel_size"):
        DownsampleConv.from_config({"kernel_size": [3], "stride": [1], "padding": [1], "dim": [4]}, 8)


@pytest.mark.parametrize("stride", [1, 2])
def test_first_conv_padding_equals_zeropad_then_conv(stride):
    """Each level's first convolution pads itself (padding=1) instead of OpenCOOD's ZeroPad2d(1) + padding=0:
    the same values and gradients, and an Identity keeps the layer indices (official checkpoint names)."""
    import torch.nn.functional as F
    torch.manual_seed(0)
    x = torch.randn(2, 8, 13, 18, requires_grad=True)
    conv = torch.nn.Conv2d(8, 6, 3, stride=stride, padding=0, bias=False)
    a = conv(F.pad(x, (1, 1, 1, 1)))
    b = F.conv2d(x, conv.weight, stride=stride, padding=1)
    g = torch.randn_like(a)
    ga, gb = torch.autograd.grad(a, (x, conv.weight), g), torch.autograd.grad(b, (x, conv.weight), g)
    assert torch.equal(a, b) and all(torch.equal(u, v) for u, v in zip(ga, gb))
