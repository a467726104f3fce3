"""The fused Doppler mask and gates equal the plain statements of §3.3-3.4 (allclose 1e-6) on a fixed batch, with
and without autograd, gradients included; parameter names unchanged."""
from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from opencood_radar.models.doppler import ChannelGate, DopplerMask, MaskSpatialAttention, PreFusionGate

ATOL = 1e-6


def plain_gain(raw):
    return raw - (raw - raw.clamp(min=0.0)).detach()


def plain_voxel_scores(dm: DopplerMask, feats, num):
    mask = torch.arange(feats.shape[1]).unsqueeze(0) < num.long().unsqueeze(1)
    v = feats[..., dm.v_r_index]
    s = torch.sigmoid(dm.tau * (v.abs() - dm.eps)) if dm.mode == "soft" else (v.abs() > dm.eps).to(v.dtype)
    if dm.reduce == "max":
        return s.masked_fill(~mask, 0.0).max(dim=1).values
    m = mask.to(s.dtype)
    return (s * m).sum(dim=1) / m.sum(dim=1).clamp(min=1.0)


def plain_channel(g: ChannelGate, x):
    w = torch.sigmoid(g.mlp(x.mean(dim=(2, 3))) + g.mlp(x.amax(dim=(2, 3))))[..., None, None]
    return x * (1.0 + plain_gain(g.gamma_raw) * w)


def plain_spatial(g: MaskSpatialAttention, x, M):
    a = torch.sigmoid(g.norm(g.conv(torch.cat([x.mean(1, keepdim=True), x.amax(1, keepdim=True), M], 1))))
    return x * (1.0 + plain_gain(g.gamma_raw) * a)


def plain_pre(g: PreFusionGate, S, M):
    return S * (1.0 + plain_gain(g.gamma_raw) * M)


def _batch(seed=0, n_vox=300, P=8, C=8, ny=20, nx=30, B=3):
    gen = torch.Generator().manual_seed(seed)
    feats = torch.randn(n_vox, P, C, generator=gen) * 2.0
    num = torch.randint(0, P + 1, (n_vox,), generator=gen)  # some voxels empty
    num[:5] = P
    cells = torch.randperm(B * ny * nx, generator=gen)[:n_vox]
    coords = torch.stack([cells // (ny * nx), torch.zeros_like(cells), (cells // nx) % ny, cells % nx], 1).int()
    return feats, num, coords, B, ny, nx


@pytest.mark.parametrize("mode", ["soft", "hard"])
@pytest.mark.parametrize("reduce", ["max", "mean"])
@pytest.mark.parametrize("dilation", [0, 3])
def test_doppler_mask_equals_plain(mode, reduce, dilation):
    feats, num, coords, B, ny, nx = _batch()
    dm = DopplerMask([nx, ny, 1], mode=mode, reduce=reduce, dilation=dilation, v_r_index=4)
    got = dm.voxel_scores(feats, num)
    want = plain_voxel_scores(dm, feats, num)
    assert torch.allclose(got, want, atol=ATOL, rtol=0)
    assert bool((got[num == 0] == 0).all()) and bool((got > 0.5).any())
    canvas = torch.zeros(B * ny * nx).scatter_reduce(
        0, coords[:, 0].long() * ny * nx + coords[:, 2].long() * nx + coords[:, 3].long(), want, "amax")
    ref = canvas.view(B, 1, ny, nx)
    if dilation > 1:
        ref = F.max_pool2d(ref, dilation, stride=1, padding=dilation // 2)
    assert torch.allclose(dm(feats, num, coords, B), ref, atol=ATOL, rtol=0)


@pytest.mark.parametrize("grad", [False, True])
@pytest.mark.parametrize("init", [0.0, 0.7])
def test_gates_equal_plain(grad, init):
    torch.manual_seed(1)
    x = torch.randn(3, 16, 12, 20)
    M = torch.rand(3, 1, 12, 20)
    pre, ch, sp = PreFusionGate(init), ChannelGate(16, 4, init), MaskSpatialAttention(7, "bn", init)
    with torch.no_grad():
        sp.norm.running_mean.fill_(0.1)
        sp.norm.running_var.fill_(1.7)
    if init == 0.0:  # a gain below zero: the clamp must read 0, the gradient still reaches raw
        ch.gamma_raw.data.fill_(-0.3)
    for train in (False, True):
        for m in (pre, ch, sp):
            m.train(train)
        pairs = [(lambda: pre(x, M), lambda: plain_pre(pre, x, M), pre),
                 (lambda: ch(x), lambda: plain_channel(ch, x), ch),
                 (lambda: sp(x, M), lambda: plain_spatial(sp, x, M), sp)]
        for fast, plain, mod in pairs:
            with torch.set_grad_enabled(grad):
                state = {k: v.clone() for k, v in mod.state_dict().items()}
                a = fast()
                mod.load_state_dict(state)  # BN running stats: the plain form sees the same ones
                b = plain()
            assert torch.allclose(a, b, atol=ATOL, rtol=0)
            if grad:
                ga = torch.autograd.grad(a.square().sum(), mod.gamma_raw)[0]
                gb = torch.autograd.grad(b.square().sum(), mod.gamma_raw)[0]
                assert torch.allclose(ga, gb, rtol=1e-5) and float(ga.abs()) > 0


def test_forward_pillars_equals_gather():
    feats, num, coords, B, ny, nx = _batch(seed=2)
    pf = torch.randn(coords.shape[0], 16)
    M = torch.rand(B, 1, ny, nx)
    g = PreFusionGate(0.4)
    m = M[coords[:, 0].long(), 0, coords[:, 2].long(), coords[:, 3].long()]
    assert torch.allclose(g.forward_pillars(pf, coords, M), pf * (1.0 + 0.4 * m[:, None]), atol=ATOL, rtol=0)


def test_parameter_names_unchanged():
    names = sorted(n for n, _ in ChannelGate(16, 4).named_parameters())
    assert names == ["gamma_raw", "mlp.0.bias", "mlp.0.weight", "mlp.2.bias", "mlp.2.weight"]
    assert sorted(n for n, _ in MaskSpatialAttention().named_parameters()) == \
        ["conv.weight", "gamma_raw", "norm.bias", "norm.weight"]
    assert [n for n, _ in PreFusionGate().named_parameters()] == ["gamma_raw"]


@pytest.mark.parametrize("train", [False, True])
def test_apply_on_points_equals_boolean_indexing(train):
    """The radar VFE's per-point stages (Eq. 5 MLP, PFN) on the real points: one index list == ``x[mask]``."""
    from torch import nn

    from opencood_radar.models.vfe.pfn_layer import apply_on_points

    torch.manual_seed(4)
    x = torch.randn(50, 6, 5, requires_grad=True)
    mask = torch.arange(6)[None] < torch.randint(0, 7, (50,))[:, None]
    net = nn.Sequential(nn.Linear(5, 8), nn.BatchNorm1d(8), nn.PReLU(8)).train(train)
    import copy

    net2 = copy.deepcopy(net)  # the same parameters and BN statistics
    got = apply_on_points(net, x, mask)
    flat = net2(x[mask])
    want = flat.new_zeros(50, 6, 8)
    want[mask] = flat
    assert torch.equal(got, want) and bool((got[~mask] == 0).all())
    g1 = torch.autograd.grad(got.square().sum(), x)[0]
    g2 = torch.autograd.grad(want.square().sum(), x)[0]
    assert torch.equal(g1, g2)
