import pytest
import torch

from opencood_radar.config.radar_schema import RADAR_FEATURES
from opencood_radar.models.vfe import PillarVFE, RadarPillarVFE
from opencood_radar.errors import ModelConfigError
from opencood_radar.models.vfe.radar_pillar_vfe import assemble_radar_features

from pp_parts_tiny_inputs import RANGE, VOXEL, make_voxels


def _pad_more(feats, extra, value):
    M, P, C = feats.shape
    pad = torch.full((M, extra, C), value)
    return torch.cat([feats, pad], dim=1)


def _garbage_padding(feats, num, value):
    out = feats.clone()
    for m in range(len(num)):
        out[m, num[m]:] = value
    return out


@pytest.mark.parametrize("filters", [[8], [8, 6]])
def test_pillar_vfe_shape_and_padding_invariance(filters):
    torch.manual_seed(0)
    feats, num, coords = make_voxels(C=4)
    vfe = PillarVFE.from_config({"use_norm": True, "with_distance": True, "use_absolute_xyz": True,
                                 "num_filters": filters}, 4, VOXEL, RANGE)
    assert vfe.in_channels == 4 + 6 + 1
    vfe.train()
    out = vfe(feats, num, coords)
    assert out.shape == (feats.shape[0], vfe.out_channels) and vfe.out_channels == filters[-1]
    # more padding rows, and garbage values in the padded rows: identical output (train mode too)
    out2 = vfe(_pad_more(_garbage_padding(feats, num, 7.0), 3, -5.0), num, coords)
    assert torch.allclose(out, out2, atol=1e-6)
    vfe.eval()
    o3 = vfe(feats, num, coords)
    o4 = vfe(_garbage_padding(feats, num, 100.0), num, coords)
    assert torch.allclose(o3, o4, atol=1e-6)


def test_pillar_vfe_rejects_unknown_key_and_bad_shape():
    with pytest.raises(ModelConfigError, match="num_filter"):
        PillarVFE.from_config({"num_filter": [64]}, 4, VOXEL, RANGE)
    vfe = PillarVFE(4, VOXEL, RANGE, num_filters=[8])
    feats, num, coords = make_voxels(C=5)
    with pytest.raises(ValueError, match=r"\(M, P, 4\)"):
        vfe(feats, num, coords)


def test_pillar_vfe_offsets_hand_case():
    # one pillar, 2 points: check the augmentation columns the PFN sees
    vfe = PillarVFE(4, VOXEL, RANGE, num_filters=[4], use_norm=False)
    from opencood_radar.models.vfe.pfn_layer import pillar_offsets, point_mask
    coords = torch.tensor([[0, 0, 8, 8]])  # pillar x, y index 8 -> centre (0.2, 0.2, -1.0)
    xyz = torch.tensor([[[0.1, 0.3, 0.0], [0.3, 0.1, -2.0], [9.0, 9.0, 9.0]]])
    mask = point_mask(torch.tensor([2]), 3)
    fc, fz = pillar_offsets(xyz, mask, coords, VOXEL, RANGE)
    assert torch.allclose(fc[0, :2], torch.tensor([[-0.1, 0.1, 1.0], [0.1, -0.1, -1.0]]), atol=1e-6)
    assert torch.allclose(fz[0, :2], torch.tensor([[-0.1, 0.1, 1.0], [0.1, -0.1, -1.0]]), atol=1e-6)
    assert torch.all(fc[0, 2] == 0) and torch.all(fz[0, 2] == 0)
    assert vfe(torch.cat([xyz, torch.ones(1, 3, 1)], -1), torch.tensor([2]), coords).shape == (1, 4)


def _radar_voxels():
    feats, num, coords = make_voxels(C=8, seed=3)
    feats[..., 3:7] *= 10.0
    feats[..., 7] = 0.1
    return feats, num, coords


@pytest.mark.parametrize("mlp,lag,expect_in", [(True, True, 3 + 6 + 3 + 3 + 1), (False, False, 3 + 4 + 3 + 3)])
def test_radar_vfe_shapes_switches_and_padding(mlp, lag, expect_in):
    assert RADAR_FEATURES == ("x", "y", "z", "v_rel", "v_r", "v_rx", "v_ry", "dt")
    feats, num, coords = _radar_voxels()
    vfe = RadarPillarVFE.from_config({"num_filters": [8], "use_velocity_mlp": mlp, "use_time_lag": lag,
                                      "velocity_embed_dim": 6, "velocity_scale": 5.0}, 8, VOXEL, RANGE)
    assert vfe.in_channels == expect_in
    vfe.train()
    out = vfe(feats, num, coords)
    assert out.shape == (feats.shape[0], 8) and vfe.out_channels == 8
    out2 = vfe(_pad_more(_garbage_padding(feats, num, 3.0), 2, 9.0), num, coords)
    assert torch.allclose(out, out2, atol=1e-6)


def test_radar_vfe_time_lag_matters_only_when_enabled():
    feats, num, coords = _radar_voxels()
    shifted = feats.clone()
    for m in range(len(num)):
        shifted[m, : num[m], 7] = 0.5
    for lag in (False, True):
        torch.manual_seed(1)
        vfe = RadarPillarVFE(8, VOXEL, RANGE, num_filters=[8], use_time_lag=lag).eval()
        diff = (vfe(feats, num, coords) - vfe(shifted, num, coords)).abs().max()
        assert (diff > 1e-6) == lag


def test_velocity_normalisation_preserves_sign_and_scale():
    feats = torch.zeros(1, 1, 8)
    feats[0, 0, 3:7] = torch.tensor([-5.0, 10.0, -6.0, 8.0])
    _, v, _ = assemble_radar_features(feats, 10.0)
    assert torch.allclose(v[0, 0], torch.tensor([-0.5, 1.0, -0.6, 0.8]))


def test_radar_vfe_errors():
    with pytest.raises(ModelConfigError, match="num_point_features must be 8"):
        RadarPillarVFE(7, VOXEL, RANGE)
    with pytest.raises(ModelConfigError, match="velocity_scale"):
        RadarPillarVFE(8, VOXEL, RANGE, velocity_scale=0)
    with pytest.raises(ModelConfigError, match="use_velocty"):  # a misspelt key is named
        RadarPillarVFE.from_config({"use_velocty": True}, 8, VOXEL, RANGE)
    with pytest.raises(ModelConfigError, match="use_velocity: true"):
        RadarPillarVFE.from_config({"use_velocity": False, "use_velocity_mlp": True}, 8, VOXEL, RANGE)


def test_no_vel_drops_the_velocity_channels():
    """'No Vel' (use_velocity: false): the PFN input has no velocity channel, so velocities change nothing;
    with use_velocity they do (the check can fail)."""
    feats, num, coords = _radar_voxels()
    faster = feats.clone()
    faster[..., 3:7] *= 3.0
    for use_v in (False, True):
        torch.manual_seed(1)
        vfe = RadarPillarVFE(8, VOXEL, RANGE, num_filters=[8], use_velocity=use_v, use_velocity_mlp=False).eval()
        assert vfe.in_channels == 3 + 3 + 3 + (4 if use_v else 0)
        diff = (vfe(feats, num, coords) - vfe(faster, num, coords)).abs().max()
        assert (diff > 1e-6) == use_v


def test_radar_vfe_gradients_reach_velocity_mlp():
    feats, num, coords = _radar_voxels()
    vfe = RadarPillarVFE(8, VOXEL, RANGE, num_filters=[8])
    vfe(feats, num, coords).square().sum().backward()
    assert vfe.velocity_mlp.net[0].weight.grad.abs().sum() > 0


def _padded_vfe_forward(vfe, feats, num, coords):
    """The padded statement of both VFEs (every stage on the (M, P, C) tensor, the form the point-list forward
    replaced): reference for the point-list path."""
    from opencood_radar.models.vfe.pfn_layer import apply_on_points, pillar_offsets, point_mask, run_pfn
    mask = point_mask(num, feats.shape[1])
    if isinstance(vfe, RadarPillarVFE):
        xyz, v, dt = assemble_radar_features(feats, vfe.velocity_scale, vfe.columns)
        v_hat = apply_on_points(vfe.velocity_mlp.net, v, mask) if vfe.velocity_mlp is not None else v
        fc, fz = pillar_offsets(xyz, mask, coords, vfe.voxel_size, vfe.point_cloud_range)
        parts = [xyz, v_hat, fc, fz] if vfe.use_velocity else [xyz, fc, fz]
        if vfe.use_time_lag:
            parts.append(dt)
    else:
        xyz = feats[..., :3]
        fc, fz = pillar_offsets(xyz, mask, coords, vfe.voxel_size, vfe.point_cloud_range)
        parts = [feats if vfe.use_absolute_xyz else feats[..., 3:], fc, fz]
        if vfe.with_distance:
            parts.append(torch.linalg.norm(xyz, dim=-1, keepdim=True))
    x = torch.cat(parts, dim=-1) * mask.unsqueeze(-1).to(feats.dtype)
    return run_pfn(vfe.pfn_layers, x, mask)


@pytest.mark.parametrize("kind", ["lidar", "lidar_distance", "radar_mlp_lag", "radar_no_mlp", "radar_no_vel"])
@pytest.mark.parametrize("train", [False, True])
def test_point_list_vfe_equals_padded_statement(kind, train):
    """The VFEs run every per-point stage on the K real points (scatter-max per pillar); the values and the
    gradients are those of the padded statement, with empty pillars and a two-layer PFN in the batch."""
    import copy
    torch.manual_seed(3)
    C = 4 if kind.startswith("lidar") else len(RADAR_FEATURES)
    feats, num, coords = make_voxels(C=C)
    num = num.clone()
    num[1] = 0  # an empty pillar: 0 in both forms
    if kind.startswith("lidar"):
        vfe = PillarVFE(4, VOXEL, RANGE, num_filters=[8, 6], with_distance=kind == "lidar_distance")
    else:
        vfe = RadarPillarVFE(C, VOXEL, RANGE, num_filters=[8, 6], use_velocity_mlp=kind == "radar_mlp_lag",
                             use_time_lag=kind == "radar_mlp_lag", use_velocity=kind != "radar_no_vel")
    ref = copy.deepcopy(vfe)
    vfe.train(train), ref.train(train)
    x1 = feats.clone().requires_grad_(True)
    x2 = feats.clone().requires_grad_(True)
    got, want = vfe(x1, num, coords), _padded_vfe_forward(ref, x2, num, coords)
    assert got.shape == want.shape and torch.allclose(got, want, atol=1e-6, rtol=1e-5)
    assert bool((got[1] == 0).all())
    w = torch.randn_like(got)
    (got * w).sum().backward()
    (want * w).sum().backward()
    assert torch.allclose(x1.grad, x2.grad, atol=1e-5, rtol=1e-4)
    for (n, p), (_, q) in zip(vfe.named_parameters(), ref.named_parameters()):
        assert torch.allclose(p.grad, q.grad, atol=1e-5, rtol=1e-4), n


def test_point_list_pillar_max_gives_ties_gradient_like_the_padded_max():
    """Tied points (a duplicate in a pillar): the gradient goes to the first one, exactly as the padded masked max
    gives it (an even split would change training numerics); values and gradients bit-equal."""
    from opencood_radar.models.vfe.pfn_layer import RealPoints, masked_max, point_mask
    torch.manual_seed(0)
    num = torch.tensor([3, 0, 2, 4])
    h_pad = torch.rand(4, 5, 6)
    h_pad[0, 2] = h_pad[0, 0]  # a tie in pillar 0 (slots 0 and 2)
    h_pad[3, 1, 2] = h_pad[3, 3, 2] = 5.0  # a tie in one channel of pillar 3
    pts = RealPoints(num, 5)
    h1 = pts.gather(h_pad).detach().requires_grad_(True)
    h2 = h_pad.clone().requires_grad_(True)
    got, want = pts.pillar_max(h1), masked_max(h2, point_mask(num, 5))
    assert torch.equal(got, want) and bool((got[1] == 0).all())
    w = torch.rand_like(got)
    (got * w).sum().backward()
    (want * w).sum().backward()
    assert torch.equal(h1.grad, pts.gather(h2.grad))


def test_take_columns_is_a_view_for_adjacent_columns_and_the_same_values_otherwise():
    from opencood_radar.models.vfe.radar_pillar_vfe import take_columns
    x = torch.arange(24.0).reshape(3, 8)
    v = take_columns(x, [3, 4, 5, 6])
    assert v.data_ptr() == x[:, 3].data_ptr() and torch.equal(v, x[:, [3, 4, 5, 6]])  # a view: no copy
    g = take_columns(x, [2, 0, 1])
    assert torch.equal(g, x[:, [2, 0, 1]]) and g.data_ptr() != x.data_ptr()
