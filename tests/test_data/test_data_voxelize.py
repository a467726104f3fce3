"""Pure-torch voxeliser: spconv PointToVoxel policy (first-come points, voxels by first appearance)."""
import importlib.util

import numpy as np
import pytest
import torch

from opencood_radar.data.voxel_preprocessor import RadarVoxelPreprocessor
from opencood_radar.ops.voxelize import grid_size_of, voxelize_torch
from opencood_radar.registry import RegistryError, build_preprocessor

RANGE = [0.0, 0.0, -4.0, 4.0, 4.0, 4.0]
VOX = [1.0, 1.0, 4.0]


def test_hand_case_order_overflow_and_range():
    pts = torch.tensor([
        [2.5, 0.5, 0.0, 1.0],   # voxel A (x=2, y=0, z=1)
        [0.5, 3.5, -1.0, 2.0],  # voxel B (x=0, y=3, z=0)
        [2.6, 0.4, 0.5, 3.0],   # A
        [9.0, 0.5, 0.0, 4.0],   # out of range -> dropped
        [2.7, 0.3, 0.6, 5.0],   # A, 3rd point -> overflow with P = 2
        [0.1, 3.9, -3.0, 6.0],  # B
        [1.5, 1.5, 3.0, 7.0],   # voxel C: beyond max_voxels = 2 -> dropped
    ])
    out = voxelize_torch(pts, VOX, RANGE, max_points_per_voxel=2, max_voxels=2)
    assert out["voxel_coords"].tolist() == [[1, 0, 2], [0, 3, 0]]  # (z, y, x), first appearance order
    assert out["voxel_num_points"].tolist() == [2, 2]
    assert out["voxel_features"][0, :, 3].tolist() == [1.0, 3.0]
    assert out["voxel_features"][1, :, 3].tolist() == [2.0, 6.0]
    assert out["voxel_features"].shape == (2, 2, 4)


def test_grid_size_and_padding_zero():
    assert grid_size_of([-140, -40, -4, 140, 40, 4], [0.4, 0.4, 4]).tolist() == [700, 200, 2]
    out = voxelize_torch(torch.tensor([[0.5, 0.5, 0.0, 9.0]]), VOX, RANGE, 4, 10)
    assert out["voxel_features"][0, 1:].abs().sum() == 0 and out["voxel_num_points"].tolist() == [1]
    empty = voxelize_torch(torch.zeros((0, 8)), VOX, RANGE, 4, 10)
    assert empty["voxel_features"].shape == (0, 4, 8) and empty["voxel_coords"].shape == (0, 3)


def test_preprocessor_registry_and_errors():
    params = {"core_method": "RadarVoxelPreprocessor", "cav_lidar_range": RANGE,
              "args": {"voxel_size": VOX, "max_points_per_voxel": 3, "max_voxel_train": 5, "max_voxel_test": 7}}
    pre = build_preprocessor(params, train=False)
    assert isinstance(pre, RadarVoxelPreprocessor) and pre.max_voxels == 7
    out = pre.preprocess(np.random.default_rng(0).uniform(0, 4, (50, 8)).astype(np.float32))
    assert set(out) == {"voxel_features", "voxel_coords", "voxel_num_points"} and out["voxel_features"].shape[2] == 8
    bad = dict(params, args=dict(params["args"], max_point_per_voxel=3))
    with pytest.raises(ValueError, match="max_point_per_voxel"):
        build_preprocessor(bad, train=True)
    with pytest.raises(RegistryError, match="RadarVoxelPreprocessor"):
        build_preprocessor(dict(params, core_method="Nope"), train=True)


@pytest.mark.skipif(importlib.util.find_spec("spconv") is not None, reason="spconv installed")
def test_spconv_backend_missing_gives_clear_error():
    params = {"core_method": "RadarVoxelPreprocessor", "cav_lidar_range": RANGE,
              "args": {"voxel_size": VOX, "max_points_per_voxel": 3, "max_voxel_train": 5, "max_voxel_test": 7,
                       "backend": "spconv"}}
    with pytest.raises(ImportError, match="pip install spconv"):
        RadarVoxelPreprocessor(params, True)


@pytest.mark.parametrize("seed,c,maxv,p", [(0, 4, 20000, 5), (1, 8, 300, 3), (2, 4, 50000, 32)])
def test_torch_equals_spconv_on_random_clouds(seed, c, maxv, p):
    pytest.importorskip("spconv.pytorch", reason="needs the optional package spconv: pip install 'opencood-radar[spconv]'")
    from opencood_radar.ops.voxelize import voxelize_spconv

    rng = np.random.default_rng(seed)
    lr = [-20.0, -10.0, -4.0, 20.0, 10.0, 4.0]
    pts = rng.uniform([-22, -11, -5] + [0] * (c - 3), [22, 11, 5] + [1] * (c - 3), (20000, c)).astype(np.float32)
    pts[:5000, :3] = np.round(pts[:5000, :3] / 0.4) * 0.4  # points on voxel borders
    a = voxelize_torch(torch.from_numpy(pts), [0.4, 0.4, 4.0], lr, p, maxv)
    b = voxelize_spconv(torch.from_numpy(pts), [0.4, 0.4, 4.0], lr, p, maxv)
    for k in ("voxel_features", "voxel_coords", "voxel_num_points"):
        assert a[k].shape == b[k].shape, k
        assert torch.equal(a[k].to(b[k].dtype), b[k]), k


def _reference_policy(pts, vox, rng, P, maxv):
    """Plain-Python spconv policy (voxels by first appearance, first-come points), for small clouds."""
    grid = grid_size_of(rng, vox)
    vmin, vsz = np.asarray(rng, np.float32)[:3], np.asarray(vox, np.float32)
    ids, rows, coords = {}, [], []
    for p in pts:
        f = np.floor((p[:3].astype(np.float32) - vmin) / vsz)
        if not np.all((f >= 0) & (f < grid)):
            continue
        k = (int(f[2]), int(f[1]), int(f[0]))
        if k not in ids:
            if len(ids) >= maxv:
                continue
            ids[k] = len(ids)
            rows.append([])
            coords.append(k)
        if len(rows[ids[k]]) < P:
            rows[ids[k]].append(p)
    feats = np.zeros((len(rows), P, pts.shape[1]), pts.dtype)
    for i, r in enumerate(rows):
        if r:
            feats[i, :len(r)] = r
    return feats, np.asarray(coords, np.int32).reshape(-1, 3), np.asarray([len(r) for r in rows], np.int32)


@pytest.mark.parametrize("seed,c,maxv,p,dtype", [(0, 4, 50, 3, np.float32), (1, 8, 10_000, 2, np.float64),
                                                 (2, 4, 7, 40, np.float32), (3, 5, 70_000, 1, np.float32)])
def test_table_path_equals_sort_path_and_reference(monkeypatch, seed, c, maxv, p, dtype):
    """The grid-table grouping (small grids) and the composite-key sort (large grids) give identical arrays,
    with NaN / inf / out-of-range points, truncation at max_voxels and crowded voxels; on a small cloud both
    equal a plain-Python implementation of the policy."""
    from opencood_radar.ops import voxelize as V

    g = np.random.default_rng(seed)
    rng = [-20.0, -10.0, -4.0, 20.0, 10.0, 4.0]
    vox = [0.4, 0.4, 4.0] if maxv != 70_000 else [0.1, 0.1, 0.5]  # 70_000: > 65536 voxels (int32 sort branch)
    n = 400 if maxv < 100 else (140_000 if maxv == 70_000 else 90_000)
    pts = g.uniform([-22, -11, -5] + [0] * (c - 3), [22, 11, 5] + [1] * (c - 3), (n, c)).astype(dtype)
    pts[: n // 4, :3] = g.uniform(-1.0, 1.0, (n // 4, 3))  # crowded voxels near the origin
    pts[5, 0], pts[6, 1], pts[7, 2] = np.nan, np.inf, -np.inf
    a = V.voxelize_numpy(pts, vox, rng, p, maxv)
    monkeypatch.setattr(V, "_TABLE_MAX_CELLS", 0)
    b = V.voxelize_numpy(pts, vox, rng, p, maxv)
    for k in ("voxel_features", "voxel_coords", "voxel_num_points"):
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape and np.array_equal(a[k], b[k]), k
    assert a["voxel_features"].dtype == dtype and len(a["voxel_num_points"]) <= maxv
    if maxv in (7, 50):  # these clouds occupy more voxels than max_voxels: truncation is exercised
        assert len(a["voxel_num_points"]) == maxv
    if maxv == 70_000:  # more than 65536 voxels: the int32 (not 16-bit radix) sort branch
        assert len(a["voxel_num_points"]) > 65536
    if p in (2, 3):  # crowded voxels: the per-voxel cap is exercised
        assert a["voxel_num_points"].max() == p
    if n <= 400:
        f, co, nu = _reference_policy(pts, vox, rng, p, maxv)
        assert np.array_equal(a["voxel_features"], f) and np.array_equal(a["voxel_coords"], co)
        assert np.array_equal(a["voxel_num_points"], nu)
