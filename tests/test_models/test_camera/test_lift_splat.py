"""Lift-splat with point-cloud-guided depth (camera/lift_splat.py, image_trunk.py); the released BM2CP rules of
``img_params.lift_splat`` (defaults) and our former ones (options) on hand-made cases."""
import bisect
import importlib.util

import pytest
import torch

from opencood_radar.models.camera import (LIFT_SPLAT_OPTIONS, LiftSplat, TimmImageTrunk, check_voxel_grid,
                                          guide_depth_distribution, sparse_depth_to_cells)
from opencood_radar.models.camera.depth_bins import depth_to_bin, depth_to_level
from opencood_radar.errors import ModelConfigError

GRID = {"xbound": [-32.0, 32.0, 0.8], "ybound": [-16.0, 16.0, 0.8], "zbound": [-10.0, 10.0, 20.0],
        "ddiscr": [2.0, 50.0, 48], "mode": "LID"}
#: our rules before the released ones became the defaults
OURS = {"depth_samples": "bin_centre", "pixel_samples": "cell_centre", "index": "floor", "depth_guidance": "nearest_bin"}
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
    """Default (released): depth samples at the bin starts; ``depth_samples: bin_centre``: the centres. Both pixel
    rules put the 8 x 4 samples of a 64 x 32 image symmetrically, so the central four straddle the image centre."""
    for opts, depths in ((None, "depth_starts"), (OURS, "depth_centres")):
        ls = LiftSplat(GRID, 8, 8, trunk_channels=8, options=opts)
        K, E = _front_camera(32, 64)
        pts = ls.frustum_points(K[None], E[None], 4, 8, 32, 64)  # (1, D, 4, 8, 3)
        c = pts[0, :, 1:3, 3:5].mean(dim=(1, 2))
        assert torch.allclose(c[:, 0], getattr(ls, depths), rtol=1e-4)
        assert torch.allclose(c[:, 1:], torch.tensor([0.0, 1.5]).expand(48, 2), atol=1e-4)


UD4 = {"xbound": [-8.0, 8.0, 1.0], "ybound": [-4.0, 4.0, 1.0], "zbound": [-2.0, 2.0, 4.0], "ddiscr": [2.0, 10.0, 4],
       "mode": "UD"}


def test_frustum_samples_are_the_bin_starts_and_linspace_pixels():
    """BM2CP's ``create_frustum``: depths ``depth_discretization`` (the bin starts: 2, 4, 6, 8 m for 4 UD bins over
    [2, 10]); pixels ``linspace(0, W - 1, fW)`` x ``linspace(0, H - 1, fH)``. Options: bin centres, cell centres."""
    fr = LiftSplat(UD4, 4, 8, trunk_channels=8).pixel_frustum(2, 3, 16, 24, "cpu")  # (D, fH, fW, (u d, v d, d))
    d = fr[..., 2]
    assert d[:, 0, 0].tolist() == [2.0, 4.0, 6.0, 8.0]
    assert torch.allclose(fr[..., 0] / d, torch.tensor([0.0, 11.5, 23.0]).expand(4, 2, 3))
    assert torch.allclose(fr[..., 1] / d, torch.tensor([[0.0], [15.0]]).expand(4, 2, 3))
    old = LiftSplat(UD4, 4, 8, trunk_channels=8, options=OURS).pixel_frustum(2, 3, 16, 24, "cpu")
    assert old[:, 0, 0, 2].tolist() == [3.0, 5.0, 7.0, 9.0]
    assert torch.allclose(old[..., 0] / old[..., 2], torch.tensor([3.5, 11.5, 19.5]).expand(4, 2, 3))
    assert torch.allclose(old[..., 1] / old[..., 2], torch.tensor([[3.5], [11.5]]).expand(4, 2, 3))
    lid = LiftSplat(GRID, 4, 8, trunk_channels=8)
    delta = 2 * 48.0 / (48 * 49)
    assert torch.allclose(lid.frustum_depths(), torch.tensor([2.0 + delta * i * (i + 1) / 2 for i in range(48)]))


def test_trunc_index_keeps_points_up_to_one_cell_below_the_grid():
    """BM2CP's ``voxel_pooling``: ``((p - lower) / step).long()`` truncates toward zero, so a point 0.3 cells
    below / left of the grid lands in cell 0; 1.3 cells below (x, y or z) is dropped. ``index: floor`` drops both."""
    pts = torch.tensor([[-8.3, -4.3, -2.3], [-9.3, 0.0, 0.0], [0.5, -5.3, 0.0], [0.5, 0.5, -7.3]]).view(1, 4, 1, 1, 3)
    feats = torch.tensor([1.0, 10.0, 100.0, 1000.0]).view(1, 4, 1, 1, 1)
    vox = LiftSplat(UD4, 1, 8, trunk_channels=8, voxel_output=True).voxel_pool(feats, pts, 1, 1)  # (1, 1, 1, 8, 16)
    assert float(vox[0, 0, 0, 0, 0]) == 1.0 and float(vox.sum()) == 1.0
    old = LiftSplat(UD4, 1, 8, trunk_channels=8, voxel_output=True, options={"index": "floor"})
    assert float(old.voxel_pool(feats, pts, 1, 1).sum()) == 0.0


def _levels(d, starts):
    """The released dataset's per-pixel level and the model's cell rule, written out with bisect."""
    return bisect.bisect_left(starts, d) - 1


def test_depth_guidance_follows_the_released_dataset_and_model():
    """Cells (2 x 3 of a 4 x 6 map, 4 UD bins over [2, 10] m, starts 2, 4, 6, 8): per cell the nearest point beyond
    d_min (nearer ones dropped, as the released dataset does), its level ``bisect_left(starts, d) - 1``, guiding only
    where ``depth_map > 0`` (level 0 never guides; beyond d_max: the last bin). ``nearest_bin`` (ours before): the
    nearest point whatever its depth, floored bin, -1 outside [d_min, d_max)."""
    d = torch.zeros(1, 1, 1, 4, 6)
    d[..., 0, 0], d[..., 1, 1] = 1.5, 5.0   # cell (0, 0): a point nearer than d_min and one at 5 m
    d[..., 0, 2] = 3.0                      # cell (0, 1): bin 0
    d[..., 2, 0] = 12.0                     # cell (1, 0): beyond d_max
    d[..., 3, 4], d[..., 2, 5] = 6.0, 9.0   # cell (1, 2): nearest on a bin start
    starts = [2.0, 4.0, 6.0, 8.0]           # cells (0, 2), (1, 1) have no point
    new = LiftSplat(UD4, 4, 8, trunk_channels=8).depth_targets(d, 1, 4, 6, 2, 3)
    lv = [_levels(v, starts) for v in (5.0, 3.0, 12.0, 6.0)]
    assert lv == [1, 0, 3, 1]
    assert new[0].tolist() == [[1, -1, -1], [3, -1, 1]]
    old = LiftSplat(UD4, 4, 8, trunk_channels=8, options={"depth_guidance": "nearest_bin"}).depth_targets(d, 1, 4, 6, 2, 3)
    assert old[0].tolist() == [[-1, 0, -1], [-1, -1, 2]]
    v = torch.tensor([0.0, 1.0, 2.0, 2.5, 4.0, 4.001, 9.9, 10.0, 50.0])
    assert depth_to_level(v, 2.0, 10.0, 4, "UD").tolist() == [_levels(float(x), starts) for x in v.tolist()]


def test_bad_lift_splat_options_name_the_key():
    assert set(LIFT_SPLAT_OPTIONS) == {"depth_samples", "pixel_samples", "index", "depth_guidance"}
    for key, bad in (("depth_samples", "middle"), ("pixel_samples", "corners"), ("index", "round"),
                     ("depth_guidance", "all")):
        with pytest.raises(ModelConfigError, match=rf"model\.args\.img_params\.lift_splat\.{key}: expected one of"):
            LiftSplat(GRID, 8, 8, trunk_channels=8, options={key: bad})
    with pytest.raises(ModelConfigError, match=r"lift_splat: unknown key\(s\) depth_bins"):
        LiftSplat(GRID, 8, 8, trunk_channels=8, options={"depth_bins": "start"})


def test_camera_grid_check_allows_another_height_with_the_same_slice_count():
    """Voxel-level fusion: x / y must be the point-cloud grid, z may span another height (BM2CP's OPV2V YAML: one
    [-10, 10] m slab over one 4 m pillar slice over [-3, 1]) but must have as many slices."""
    rng, vox = [-12.8, -6.4, -3.0, 12.8, 6.4, 1.0], [0.4, 0.4, 4.0]
    g = {"xbound": [-12.8, 12.8, 0.4], "ybound": [-6.4, 6.4, 0.4], "zbound": [-10.0, 10.0, 20.0]}
    check_voxel_grid(g, rng, vox)
    check_voxel_grid(dict(g, zbound=[-3.0, 1.0, 4.0]), rng, vox)
    with pytest.raises(ModelConfigError, match=r"grid_conf\.zbound: .* gives 2 height slice\(s\), the point-cloud voxel grid has 1"):
        check_voxel_grid(dict(g, zbound=[-10.0, 10.0, 10.0]), rng, vox)
    with pytest.raises(ModelConfigError, match=r"grid_conf\.xbound: expected \[-12\.8, 12\.8, 0\.4\]"):
        check_voxel_grid(dict(g, xbound=[-12.8, 12.8, 0.8]), rng, vox)
    with pytest.raises(ModelConfigError, match=r"grid_conf\.ybound: expected"):
        check_voxel_grid(dict(g, ybound=[-6.0, 6.4, 0.4]), rng, vox)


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
    b = int(depth_to_level(torch.tensor(12.0), 2.0, 50.0, 48, "LID"))  # the released level (= the floored bin here)
    assert b == int(depth_to_bin(torch.tensor(12.0), 2.0, 50.0, 48, "LID")) and b >= 1
    assert float(out["depth_prob"][0, b, 2, 4]) == 1.0 and int(out["depth_target"][0, 2, 4]) == b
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
    """The point 0.5 m below zbound (1/8 of a 4 m slice) lands in slice 0 with the released ``index: trunc``
    (BM2CP's ``.long()``); it was dropped before, as it still is with ``index: floor``."""
    g = dict(GRID, zbound=[-4.0, 4.0, 4.0])
    pts = torch.tensor([[[[[0.4, 0.4, -1.0]], [[0.4, 0.4, 1.0]]], [[[0.4, 0.4, 5.0]], [[0.4, 0.4, -4.5]]]]])
    feats = torch.arange(8, dtype=torch.float32).reshape(1, 2, 2, 1, 2) + 1
    ls = LiftSplat(g, 2, 8, trunk_channels=8, voxel_output=True)
    vox = ls.voxel_pool(feats, pts, 1, 1)
    assert vox.shape == (1, 2, 2, 40, 80)
    assert vox[0, :, 0, 20, 40].tolist() == [1.0 + 7.0, 2.0 + 8.0] and vox[0, :, 1, 20, 40].tolist() == [3.0, 4.0]
    assert float(vox.sum()) == 1 + 2 + 3 + 4 + 7 + 8  # 1 m above zbound dropped, 0.5 m below kept
    ls = LiftSplat(g, 2, 8, trunk_channels=8, voxel_output=True, options={"index": "floor"})
    vox = ls.voxel_pool(feats, pts, 1, 1)
    assert vox[0, :, 0, 20, 40].tolist() == [1.0, 2.0] and vox[0, :, 1, 20, 40].tolist() == [3.0, 4.0]
    assert float(vox.sum()) == 1 + 2 + 3 + 4  # above / below zbound dropped
    assert torch.equal(ls.voxel_pool(feats, pts, 1, 1, keep_z=False)[0, :, 20, 40], torch.tensor([4.0, 6.0]))
