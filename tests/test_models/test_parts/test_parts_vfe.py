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
