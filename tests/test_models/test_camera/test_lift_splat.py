"""Lift-splat with point-cloud-guided depth (camera/lift_splat.py, image_trunk.py)."""
import importlib.util

import pytest
import torch

from opencood_radar.models.camera import LiftSplat, TimmImageTrunk, guide_depth_distribution, sparse_depth_to_cells
from opencood_radar.models.camera.depth_bins import depth_to_bin
from opencood_radar.errors import ModelConfigError

GRID = {"xbound": [-32.0, 32.0, 0.8], "ybound": [-16.0, 16.0, 0.8], "zbound": [-10.0, 10.0, 20.0],
        "ddiscr": [2.0, 50.0, 48], "mode": "LID"}
BODY_FROM_OPT = torch.tensor([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])


def _front_camera(Hi=32, Wi=64, height=1.5):
    K = torch.tensor([[Wi / 2.0, 0, (Wi - 1) / 2.0], [0, Wi / 2.0, (Hi - 1) / 2.0], [0, 0, 1.0]])
    E = torch.eye(4)
    E[:3, :3] = BODY_FROM_OPT
    E[2, 3] = height
    return K, E


def test_sparse_depth_takes_nearest_return_per_cell():
    d = torch.zeros(1, 1, 4, 4)
    d[0, 0, 0, 0], d[0, 0, 1, 1], d[0, 0, 3, 3] = 10.0, 7.0, 20.0
    cells = sparse_depth_to_cells(d, (2, 2))
    assert cells[0, 0].tolist() == [[7.0, 0.0], [0.0, 20.0]]


def test_guidance_replaces_distribution_only_where_depth_exists():
    prob = torch.softmax(torch.randn(2, 48, 3, 4), 1)
    idx = torch.full((2, 3, 4), -1, dtype=torch.long)
    idx[0, 1, 2] = 17
    out = guide_depth_distribution(prob, idx)
    assert torch.equal(out[0, :, 1, 2], torch.nn.functional.one_hot(torch.tensor(17), 48).float())
    keep = idx < 0
    assert torch.equal(out.permute(0, 2, 3, 1)[keep], prob.permute(0, 2, 3, 1)[keep])


def test_frustum_centre_ray_points_forward():
    ls = LiftSplat(GRID, 8, 8, trunk_channels=8)
    K, E = _front_camera(32, 64)
    pts = ls.frustum_points(K[None], E[None], 4, 8, 32, 64)  # (1, D, 4, 8, 3)
    # the image centre lies between feature cells (1.5, 3.5) -> mean of the four central cells
    c = pts[0, :, 1:3, 3:5].mean(dim=(1, 2))
    assert torch.allclose(c[:, 0], ls.depth_centres, rtol=1e-4)
    assert torch.allclose(c[:, 1:], torch.tensor([0.0, 1.5]).expand(48, 2), atol=1e-4)


def test_voxel_pool_puts_features_in_the_right_cell_and_conserves_mass():
    ls = LiftSplat(GRID, 3, 8, trunk_channels=8)
    pts = torch.tensor([[[[[0.4, 0.4, 0.0]], [[10.1, -5.1, 0.0]]], [[[100.0, 0.0, 0.0]], [[0.0, 0.0, 15.0]]]]])  # (1, 2, 2, 1, 3)
    feats = torch.arange(12, dtype=torch.float32).reshape(1, 2, 2, 1, 3) + 1
    bev = ls.voxel_pool(feats, pts, 1, 1)
    assert bev.shape == (1, 3, 40, 80)
    assert bev[0, :, 20, 40].tolist() == [1.0, 2.0, 3.0]  # (0.4, 0.4) -> ix 40, iy 20
    assert bev[0, :, int((-5.1 + 16) // 0.8), int((10.1 + 32) // 0.8)].tolist() == [4.0, 5.0, 6.0]
    assert float(bev.sum()) == pytest.approx(1 + 2 + 3 + 4 + 5 + 6)  # out-of-range x and z dropped


def test_forward_with_and_without_depth_map():
    torch.manual_seed(0)
    ls = LiftSplat(GRID, 8, 8, trunk_channels=8).eval()
    K, E = _front_camera(32, 64)
    inp = {"imgs": torch.randn(2, 1, 3, 32, 64), "intrins": K.expand(2, 1, 3, 3), "extrinsics": E.expand(2, 1, 4, 4)}
    d = torch.zeros(2, 1, 1, 32, 64)
    d[0, 0, 0, 16, 32] = 12.0
    with torch.no_grad():
        out = ls(dict(inp, depth_map=d))
        plain = ls(inp)
    assert out["camera_bev"].shape == (2, 8, 40, 80) and out["depth_prob"].shape == (2, 48, 4, 8)
    b = int(depth_to_bin(torch.tensor(12.0), 2.0, 50.0, 48, "LID"))
    assert float(out["depth_prob"][0, b, 2, 4]) == 1.0
    assert float(plain["depth_prob"][0, b, 2, 4]) < 1.0
    assert torch.allclose(out["depth_prob"][1], plain["depth_prob"][1])


def test_missing_image_key_and_bad_downsample():
    ls = LiftSplat(GRID, 8, 8, trunk_channels=8)
    with pytest.raises(KeyError, match="intrins"):
        ls({"imgs": torch.randn(1, 1, 3, 32, 64)})
    with pytest.raises(ModelConfigError, match="img_downsample"):
        LiftSplat(GRID, 8, 6)


@pytest.mark.skipif(importlib.util.find_spec("timm") is not None, reason="timm installed")
def test_timm_backbone_without_timm_is_a_clear_error():
    with pytest.raises(ModelConfigError, match="timm"):
        TimmImageTrunk("efficientnet_b0", 16, 8)


def test_pixel_frustum_is_built_once_and_reused():
    ls = LiftSplat(GRID, 8, 8, trunk_channels=8).eval()
    K, E = _front_camera(32, 64)
    inp = {"imgs": torch.randn(2, 1, 3, 32, 64), "intrins": K.expand(2, 1, 3, 3), "extrinsics": E.expand(2, 1, 4, 4)}
    with torch.no_grad():
        ls(inp)
        first = ls.pixel_frustum(4, 8, 32, 64, torch.device("cpu"))
        ls(inp)
    assert ls.geometry_cache_size() == 1
    assert ls.pixel_frustum(4, 8, 32, 64, torch.device("cpu")) is first and first.dtype == torch.float32


def test_camera_geometry_stays_fp32_under_autocast():
    """bf16 autocast (the CPU stand-in for fp16): the frustum and its transforms run in fp32, so every frustum
    point lands in the same cell as in an fp32 run (computed in bf16 / fp16 the points of a 300 x 400 image move
    by up to ~0.5 m at 50 m)."""
    torch.manual_seed(0)
    ls = LiftSplat(GRID, 8, 8, trunk_channels=8).eval()
    K, E = _front_camera(32, 64)
    ref = ls.frustum_points(K[None], E[None], 4, 8, 32, 64)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        pts = ls.frustum_points(K[None].bfloat16(), E[None].bfloat16(), 4, 8, 32, 64)
    assert pts.dtype == torch.float32
    K16, E16 = K.bfloat16().float(), E.bfloat16().float()  # the inputs' own rounding is all that may differ
    assert torch.allclose(pts, ls.frustum_points(K16[None], E16[None], 4, 8, 32, 64), atol=1e-5)
    assert torch.allclose(ref, pts, atol=0.5)
    inp = {"imgs": torch.randn(1, 1, 3, 32, 64), "intrins": K[None, None], "extrinsics": E[None, None]}
    with torch.no_grad():
        full = ls(inp)["camera_bev"]
        with torch.autocast("cpu", dtype=torch.bfloat16):
            half = ls(inp)["camera_bev"]
    assert torch.equal(full.abs().sum(1) > 0, half.float().abs().sum(1) > 0)


def test_voxel_output_keeps_the_height_slices():
    g = dict(GRID, zbound=[-4.0, 4.0, 4.0])
    ls = LiftSplat(g, 2, 8, trunk_channels=8, voxel_output=True)
    pts = torch.tensor([[[[[0.4, 0.4, -1.0]], [[0.4, 0.4, 1.0]]], [[[0.4, 0.4, 5.0]], [[0.4, 0.4, -4.5]]]]])
    feats = torch.arange(8, dtype=torch.float32).reshape(1, 2, 2, 1, 2) + 1
    vox = ls.voxel_pool(feats, pts, 1, 1)
    assert vox.shape == (1, 2, 2, 40, 80)
    assert vox[0, :, 0, 20, 40].tolist() == [1.0, 2.0] and vox[0, :, 1, 20, 40].tolist() == [3.0, 4.0]
    assert float(vox.sum()) == 1 + 2 + 3 + 4  # above / below zbound dropped
    assert torch.equal(ls.voxel_pool(feats, pts, 1, 1, keep_z=False)[0, :, 20, 40], torch.tensor([4.0, 6.0]))
