"""preprocess.args.voxelize_on: device -- the batched torch voxeliser and the deferred-points route give the
voxels of the dataset route, and a model gives the same outputs and gradients from either batch."""
import copy

import numpy as np
import pytest
import torch

from data_synth import build_ds, tiny_hypes

from opencood_radar.ops.collate import collate_voxels
from opencood_radar.ops.device_voxelize import (collate_points, deferred_points, is_deferred, voxelize_args,
                                                 voxelize_batch_entry, voxelize_batch_inputs, voxelize_item)
from opencood_radar.data.voxel_preprocessor import RadarVoxelPreprocessor
from opencood_radar.ops.voxelize import voxelize_numpy, voxelize_torch, voxelize_torch_ops

VOX = [0.4, 0.4, 4.0]
RANGE = [-8.0, -4.0, -3.0, 8.0, 4.0, 1.0]


def _cloud(rng, n, c=5, snap=True):
    """A third of the points spread a little beyond the range, the rest in a 2 m x 2 m cluster (many points
    per voxel: the per-voxel cap is reached)."""
    lo, hi = np.array([-8.5, -4.5, -3.5]), np.array([8.5, 4.5, 1.5])
    p = rng.uniform(-1, 1, (n, c)).astype(np.float32)
    spread = rng.random(n) < 1 / 3
    p[spread, :3] = rng.uniform(lo, hi, (int(spread.sum()), 3))
    if snap and n:  # many points exactly on cell borders
        p[:, :3] = np.round(p[:, :3] * 2.5) / 2.5
    return p


def _reference(parts, P, M):
    """Per-CAV numpy voxels, CAV index prepended, concatenated: what the dataset route's collate gives."""
    return collate_voxels([voxelize_numpy(p, VOX, RANGE, P, M) for p in parts])


def _assert_same(a, b):
    assert set(a) == set(b)
    for k in a:
        x, y = np.asarray(a[k]), np.asarray(b[k])
        assert x.dtype == y.dtype and x.shape == y.shape, k
        np.testing.assert_array_equal(x, y, err_msg=k)


@pytest.mark.parametrize("seed", range(12))
def test_batched_torch_ops_equal_per_cav_numpy(seed):
    rng = np.random.default_rng(seed)
    n_cav = int(rng.integers(1, 5))
    parts = [_cloud(rng, int(rng.integers(0, 300)), snap=seed % 2 == 0) for _ in range(n_cav)]
    for p in parts:  # NaN / inf rows are dropped, as in the numpy path
        if len(p) > 3:
            p[0, 0], p[1, 1], p[2, 2] = np.nan, np.inf, -np.inf
    P, M = int(rng.integers(1, 5)), int(rng.integers(1, 80))  # small caps: both caps are hit
    cav = np.concatenate([np.full(len(p), i, np.int32) for i, p in enumerate(parts)])
    f, c, n = voxelize_torch_ops(torch.from_numpy(np.concatenate(parts)), torch.from_numpy(cav), n_cav, VOX, RANGE, P, M)
    ref = _reference(parts, P, M)
    _assert_same({"voxel_features": f, "voxel_coords": c, "voxel_num_points": n}, ref)
    assert (n <= P).all() and all(int((c[:, 0] == i).sum()) <= M for i in range(n_cav))


def test_both_caps_are_hit_and_kept_equal():
    rng = np.random.default_rng(11)
    parts = [_cloud(rng, 500), _cloud(rng, 500)]
    full = _reference(parts, 100, 10 ** 6)  # no cap reached
    assert int(full["voxel_num_points"].max()) > 3 and all(int((full["voxel_coords"][:, 0] == i).sum()) > 40 for i in (0, 1))
    cav = np.concatenate([np.full(500, i, np.int32) for i in (0, 1)])
    f, c, n = voxelize_torch_ops(torch.from_numpy(np.concatenate(parts)), torch.from_numpy(cav), 2, VOX, RANGE, 3, 40)
    _assert_same({"voxel_features": f, "voxel_coords": c, "voxel_num_points": n}, _reference(parts, 3, 40))
    assert int(n.max()) == 3 and [int((c[:, 0] == i).sum()) for i in (0, 1)] == [40, 40]


def test_interleaved_cav_order_keeps_each_cavs_own_point_order():
    rng = np.random.default_rng(3)
    parts = [_cloud(rng, 200), _cloud(rng, 150), _cloud(rng, 0), _cloud(rng, 90)]
    pts = np.concatenate(parts)
    cav = np.concatenate([np.full(len(p), i, np.int32) for i, p in enumerate(parts)])
    shuffle = rng.permutation(len(pts))
    # the points of each CAV keep their relative order under a stable sort of the shuffled CAV labels
    order = np.argsort(cav[shuffle], kind="stable")
    parts_seen = [pts[shuffle][order][cav[shuffle][order] == i] for i in range(len(parts))]
    ref = _reference(parts_seen, 3, 40)
    f, c, n = voxelize_torch_ops(torch.from_numpy(pts[shuffle]), torch.from_numpy(cav[shuffle]), 4, VOX, RANGE, 3, 40)
    _assert_same({"voxel_features": f, "voxel_coords": c, "voxel_num_points": n}, ref)
    entry = {"points": torch.from_numpy(pts[shuffle]), "points_cav": torch.from_numpy(cav[shuffle]), "n_cav": 4,
             "voxelize": voxelize_args(VOX, RANGE, 3, 40), "dynamic_column": False}
    _assert_same(voxelize_batch_entry(entry), ref)  # the CPU (numpy) route sorts the same way


def test_empty_and_all_outside_inputs():
    for pts in (np.zeros((0, 4), np.float32), np.full((5, 4), 50.0, np.float32)):
        f, c, n = voxelize_torch_ops(torch.from_numpy(pts), torch.zeros(len(pts), dtype=torch.int32), 2, VOX, RANGE, 4, 10)
        assert f.shape == (0, 4, 4) and c.shape == (0, 4) and n.shape == (0,)
        assert c.dtype == torch.int32 and n.dtype == torch.int32


def test_voxelize_torch_single_cloud_is_the_batched_path():
    rng = np.random.default_rng(5)
    pts = torch.from_numpy(_cloud(rng, 400, c=8))
    f, c, n = voxelize_torch_ops(pts, torch.zeros(400, dtype=torch.int32), 1, VOX, RANGE, 4, 60)
    ref = voxelize_torch(pts, VOX, RANGE, 4, 60)  # numpy on CPU
    _assert_same({"voxel_features": f, "voxel_coords": c[:, 1:], "voxel_num_points": n}, ref)


def test_preprocessor_prepare_and_config_errors():
    params = {"core_method": "RadarVoxelPreprocessor", "cav_lidar_range": RANGE,
              "args": {"voxel_size": VOX, "max_points_per_voxel": 4, "max_voxel_train": 30, "max_voxel_test": 50}}
    pts = _cloud(np.random.default_rng(0), 200, c=4)
    on_ds = RadarVoxelPreprocessor(params, train=True)
    assert on_ds.voxelize_on == "dataset"
    _assert_same(on_ds.prepare(pts), on_ds.preprocess(pts))
    dev = copy.deepcopy(params)
    dev["args"]["voxelize_on"] = "device"
    item = RadarVoxelPreprocessor(dev, train=False).prepare(pts)
    assert is_deferred(item) and item["voxelize"]["max_voxels"] == 50  # the test cap travels with the points
    np.testing.assert_array_equal(item["points"], pts)
    _assert_same(voxelize_item(item), RadarVoxelPreprocessor(params, train=False).preprocess(pts))
    bad = copy.deepcopy(params)
    bad["args"]["voxelize_on"] = "gpu"
    with pytest.raises(ValueError, match=r"preprocess.args.voxelize_on: expected 'dataset'.*'device'.*got 'gpu'"):
        RadarVoxelPreprocessor(bad, train=True)
    bad["args"].update(voxelize_on="device", backend="spconv")
    with pytest.raises((ValueError, ImportError), match="backend"):
        RadarVoxelPreprocessor(bad, train=True)


def test_collate_points_refuses_mixed_inputs():
    a = deferred_points(np.zeros((3, 4)), voxelize_args(VOX, RANGE, 4, 10))
    b = deferred_points(np.zeros((3, 4)), voxelize_args(VOX, RANGE, 4, 20))
    with pytest.raises(ValueError, match="processed_lidar: agent 1 was prepared with voxelise arguments"):
        collate_points([a, b], "processed_lidar")
    with pytest.raises(ValueError, match="mix voxels and points"):
        collate_points([a, voxelize_item(a)], "processed_lidar")
    with pytest.raises(ValueError, match="point widths"):
        collate_points([a, deferred_points(np.zeros((2, 8)), a["voxelize"])])
    with pytest.raises(KeyError, match="points_cav"):
        voxelize_batch_inputs({"processed_lidar": {"points": torch.zeros((1, 4)), "voxelize": a["voxelize"]}})


def _device_hypes(h):
    h = copy.deepcopy(h)
    h["preprocess"]["args"]["voxelize_on"] = "device"
    return h


@pytest.mark.parametrize("proj_first", [False, True])
def test_dataset_batches_voxelised_on_device_equal_the_dataset_route(synth_root, proj_first):
    h = tiny_hypes(synth_root["split_dir"], modality=(True, True, False), proj_first=proj_first)
    ds, dd = build_ds(h), build_ds(_device_hypes(h))
    ref = ds.collate_batch_train([ds[1], ds[3]])["ego"]
    got = dd.collate_batch_train([dd[1], dd[3]])["ego"]
    for key in ("processed_lidar", "processed_radar"):
        assert is_deferred(got[key]) and got[key]["n_cav"] == int(ref["record_len"].sum())
    voxelize_batch_inputs(got)
    for key in ("processed_lidar", "processed_radar"):
        _assert_same(got[key], ref[key])
    for key in ("object_bbx_center", "pairwise_t_matrix", "lidar_pose"):
        torch.testing.assert_close(got[key], ref[key], rtol=0, atol=0)


def test_a_model_gives_the_same_outputs_and_gradients_from_either_route(synth_root):
    """Where2comm-LRA (tiny preset) on the same batch, voxelised in __getitem__ or in its forward."""
    from opencood_radar.config.hypes_files import resolve_hypes_path
    from opencood_radar.config import load_hypes
    from opencood_radar.registry import create_loss, create_model

    model_hypes = load_hypes(resolve_hypes_path("tiny/where2comm_lra.yaml"))
    h = tiny_hypes(synth_root["split_dir"], modality=(True, True, False))
    # the data geometry of the shipped tiny model, on the test frames
    for k in ("preprocess", "postprocess", "radar"):
        h[k] = copy.deepcopy(model_hypes[k])
    h["radar"]["format"] = "npy_multi"
    h["train_params"] = dict(model_hypes["train_params"], max_cav=5)
    h["fusion"] = copy.deepcopy(model_hypes["fusion"])
    ds, dd = build_ds(h), build_ds(_device_hypes(h))
    b_ref = ds.collate_batch_train([ds[0], ds[2]])["ego"]
    b_dev = dd.collate_batch_train([dd[0], dd[2]])["ego"]
    torch.manual_seed(0)
    model = create_model(model_hypes)
    loss_fn = create_loss(model_hypes)
    model.train()
    grads, outs = [], []
    for batch in (b_ref, b_dev):
        torch.manual_seed(1)  # Where2comm's random top-K in training
        model.zero_grad()
        out = model(batch)
        loss = loss_fn(out, batch["label_dict"])
        loss.backward()
        outs.append((out["psm"].detach(), out["rm"].detach(), loss.detach()))
        grads.append([p.grad.clone() for p in model.parameters() if p.grad is not None])
    assert not is_deferred(b_dev["processed_radar"])  # voxelised in place by the forward
    for a, b in zip(*outs):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert len(grads[0]) == len(grads[1]) > 0
    for a, b in zip(*grads):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
