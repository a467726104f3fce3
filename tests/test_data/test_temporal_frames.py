"""The ego's previous frames (hypes ``temporal: {frames: K}``, opencood_radar/data/fusion/temporal_frames.py)."""
from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from data_synth import build_ds, tiny_hypes
from opencood_radar.ops.device_voxelize import is_deferred, voxelize_batch_entry
from opencood_radar.data.fusion.temporal_frames import (HISTORY_FRAMES_KEY, HISTORY_KEY, parse_temporal,
                                                 past_frame_indices, repeat_current_as_history)
from opencood_radar.ops.voxelize import voxelize_numpy
from opencood_radar.errors import ConfigError
from opencood_radar.utils.transforms import x_to_world


def _hypes(synth_root, frames=2, **kw):
    return tiny_hypes(synth_root["split_dir"], modality=(True, False, False), history=0,
                      temporal={"frames": frames}, **kw)


# ----------------------------------------------------------------------------------------------- the rule
def test_past_frames_newest_first_and_scenario_start_repeats_the_first_frame():
    assert past_frame_indices(3, 2) == [2, 1]
    assert past_frame_indices(5, 3) == [4, 3, 2]
    assert past_frame_indices(1, 3) == [0, 0, 0]
    assert past_frame_indices(0, 2) == [0, 0]
    assert past_frame_indices(4, 0) == []
    # a frame the ego lacks is replaced by the next later one it has (never past the current frame)
    assert past_frame_indices(4, 3, available=lambda i: i != 2) == [3, 3, 1]
    assert past_frame_indices(2, 1, available=lambda i: False) == [2]


@pytest.mark.parametrize("cfg, msg", [
    ({}, r"temporal\.frames: missing"),
    ({"frames": 0}, r"temporal\.frames: expected an integer >= 1"),
    ({"frames": -1}, r"temporal\.frames: expected an integer >= 1"),
    ({"frames": 1.5}, r"temporal\.frames: expected an integer >= 1"),
    ({"frames": True}, r"temporal\.frames: expected an integer >= 1"),
    ({"frames": "2"}, r"temporal\.frames: expected an integer >= 1"),
    ({"frames": 1, "frame": 1}, r"temporal: unknown key\(s\) \['frame'\]"),
    (3, r"temporal: expected a mapping"),
])
def test_bad_temporal_section_names_the_key(cfg, msg):
    with pytest.raises(ConfigError, match=msg):
        parse_temporal(cfg, "h.yaml")


def test_absent_section_means_no_history():
    assert parse_temporal(None) == 0


def test_dataset_refuses_bad_combinations(synth_root):
    with pytest.raises(ConfigError, match=r"temporal\.frames: expected an integer >= 1"):
        build_ds(_hypes(synth_root, frames=0))
    h = tiny_hypes(synth_root["split_dir"], modality=(False, True, False), temporal={"frames": 1})
    with pytest.raises(ConfigError, match=r"temporal\.frames: .*modality\.lidar: true"):
        build_ds(h)
    h = _hypes(synth_root, data_augment=[{"NAME": "random_world_flip", "ALONG_AXIS_LIST": ["x"]}])
    with pytest.raises(ConfigError, match=r"temporal\.frames: not supported with data_augment"):
        build_ds(h)


# ----------------------------------------------------------------------------------------------- dataset
def _reference_voxels(ds, synth_root, ts_past, ts_now):
    """Independent path: read the ego's PCD of ts_past, remove the ego body, move it with
    inv(T_world<-now) @ T_world<-past (frame yamls), filter the range, voxelise."""
    import os

    import yaml

    from opencood_radar.data.io.lidar import read_lidar_pcd

    ego = synth_root["cavs"][0]
    d = os.path.join(synth_root["split_dir"], "scene_0000", ego)
    pose = {ts: yaml.safe_load(open(os.path.join(d, f"{ts}.yaml")))["lidar_pose"] for ts in (ts_past, ts_now)}
    pts = read_lidar_pcd(os.path.join(d, f"{ts_past}.pcd")).astype(np.float64)
    body = (np.abs(pts[:, 0]) <= 1.95) & (np.abs(pts[:, 1]) <= 1.1)
    pts = pts[~body]
    T = np.linalg.inv(x_to_world(pose[ts_now])) @ x_to_world(pose[ts_past])
    pts[:, :3] = pts[:, :3] @ T[:3, :3].T + T[:3, 3]
    r = ds.lidar_range
    keep = np.all((pts[:, :3] > np.asarray(r[:3])) & (pts[:, :3] < np.asarray(r[3:6])), axis=1)
    pts = pts[keep].astype(np.float32)
    a = ds.pre_processor
    return voxelize_numpy(pts, a.voxel_size, a.lidar_range, a.max_points_per_voxel, a.max_voxels)


def _same_voxels(a, b):
    for k in ("voxel_features", "voxel_coords", "voxel_num_points"):
        x, y = np.asarray(a[k]), np.asarray(b[k])
        assert x.shape == y.shape, (k, x.shape, y.shape)
        np.testing.assert_allclose(x, y, atol=2e-4, err_msg=k)


def test_history_is_the_right_frames_in_the_right_order(synth_root):
    ds = build_ds(_hypes(synth_root, frames=2))
    tss = synth_root["timestamps"]  # 000000 000002 000004 000006
    expect = {0: [tss[0], tss[0]], 1: [tss[0], tss[0]], 2: [tss[1], tss[0]], 3: [tss[2], tss[1]]}
    for idx, want in expect.items():
        ego = ds[idx]["ego"]
        assert ego["timestamp"] == tss[idx]
        assert ego["history_timestamps"] == want, idx
        assert len(ego[HISTORY_KEY]) == 2
    ego = ds[3]["ego"]
    for k, ts in enumerate(expect[3]):
        _same_voxels(ego[HISTORY_KEY][k], _reference_voxels(ds, synth_root, ts, tss[3]))


def test_static_world_lines_up_with_the_current_frame(synth_root):
    """The synthetic walls are fixed in the world: projected into the current frame, the previous frame's
    occupied pillars are (almost all) the current frame's."""
    ds = build_ds(_hypes(synth_root, frames=1))
    ego = ds[3]["ego"]
    now = {tuple(c) for c in np.asarray(ego["processed_lidar"][0]["voxel_coords"])}
    past = {tuple(c) for c in np.asarray(ego[HISTORY_KEY][0]["voxel_coords"])}
    assert len(past & now) / len(past) > 0.8
    # without the projection (the previous frame in its own LiDAR frame) far fewer would line up: the ego
    # moved 1 m between the two frames (10 m/s, 0.1 s per frame)
    ds0 = build_ds(tiny_hypes(synth_root["split_dir"], modality=(True, False, False), history=0))
    own = {tuple(c) for c in np.asarray(ds0[2]["ego"]["processed_lidar"][0]["voxel_coords"])}
    assert len(own & now) / len(own) < len(past & now) / len(past)


def test_default_dataset_has_no_history_keys(synth_root):
    ds = build_ds(tiny_hypes(synth_root["split_dir"], modality=(True, False, False), history=0))
    ego = ds[2]["ego"]
    assert HISTORY_KEY not in ego and "history_timestamps" not in ego
    batch = ds.collate_batch_train([ds[2], ds[3]])["ego"]
    assert HISTORY_KEY not in batch and HISTORY_FRAMES_KEY not in batch
    ds_t = build_ds(_hypes(synth_root, frames=1))
    bt = ds_t.collate_batch_train([ds_t[2], ds_t[3]])["ego"]
    assert set(bt) - set(batch) == {HISTORY_KEY, HISTORY_FRAMES_KEY}  # the rest of the batch is unchanged
    for k in ("voxel_features", "voxel_coords", "voxel_num_points"):
        assert torch.equal(bt["processed_lidar"][k], batch["processed_lidar"][k])


def test_collate_indexes_sample_major(synth_root):
    ds = build_ds(_hypes(synth_root, frames=2))
    samples = [ds[3], ds[1]]
    batch = ds.collate_batch_train(samples)["ego"]
    assert batch[HISTORY_FRAMES_KEY] == 2
    h = batch[HISTORY_KEY]
    assert h["voxel_coords"].shape[1] == 4 and h["voxel_coords"].dtype == torch.int32
    for b, s in enumerate(samples):
        for k in range(2):
            sel = h["voxel_coords"][:, 0] == b * 2 + k
            ref = s["ego"][HISTORY_KEY][k]
            assert int(sel.sum()) == len(ref["voxel_coords"])
            np.testing.assert_array_equal(h["voxel_coords"][sel][:, 1:].numpy(), np.asarray(ref["voxel_coords"]))
            np.testing.assert_allclose(h["voxel_features"][sel].numpy(), np.asarray(ref["voxel_features"]))
    assert set(torch.unique(h["voxel_coords"][:, 0]).tolist()) == {0, 1, 2, 3}


def test_device_voxelisation_gives_the_same_history(synth_root):
    h = _hypes(synth_root, frames=1)
    ds = build_ds(h)
    h2 = copy.deepcopy(h)
    h2["preprocess"]["args"]["voxelize_on"] = "device"
    ds2 = build_ds(h2)
    a = ds.collate_batch_train([ds[3], ds[2]])["ego"][HISTORY_KEY]
    e = ds2.collate_batch_train([ds2[3], ds2[2]])["ego"][HISTORY_KEY]
    assert is_deferred(e)
    v = voxelize_batch_entry(e)
    for k in ("voxel_coords", "voxel_num_points"):
        assert torch.equal(v[k].to(a[k].dtype), a[k]), k
    torch.testing.assert_close(v["voxel_features"], a["voxel_features"])


def test_repeat_current_as_history_copies_each_ego():
    coords = torch.tensor([[0, 0, 1, 1], [1, 0, 2, 2], [2, 0, 3, 3], [2, 0, 4, 4]], dtype=torch.int32)
    feats = torch.arange(4, dtype=torch.float32).view(4, 1, 1).expand(4, 2, 4).clone()
    batch = {"record_len": [2, 1], "processed_lidar": {"voxel_features": feats, "voxel_coords": coords,
                                                         "voxel_num_points": torch.ones(4, dtype=torch.int32)}}
    repeat_current_as_history(batch, 2)
    h = batch[HISTORY_KEY]
    assert batch[HISTORY_FRAMES_KEY] == 2
    assert h["voxel_coords"][:, 0].tolist() == [0, 1, 2, 2, 3, 3]  # sample 0's ego (agent 0), sample 1's (agent 2)
    assert h["voxel_features"][:, 0, 0].tolist() == [0.0, 0.0, 2.0, 3.0, 2.0, 3.0]
    batch["record_len"] = torch.tensor([2, 1])
    repeat_current_as_history(batch, 1)
    assert batch[HISTORY_KEY]["voxel_coords"][:, 0].tolist() == [0, 1, 1]


def test_radar_history_is_the_previous_frames_radar_in_the_current_frame(synth_root):
    """With radar in ``modality`` (Scope-LR) the ego's radar of the same previous frames comes too: frame i's
    radar features as the dataset makes them, moved into the current ego frame (positions and planar
    velocity vectors)."""
    import os

    import yaml

    from opencood_radar.data.doppler import rotate_radar_features
    from opencood_radar.data.fusion.temporal_frames import RADAR_HISTORY_KEY

    h = tiny_hypes(synth_root["split_dir"], modality=(True, True, False), history=1, temporal={"frames": 2})
    ds = build_ds(h)
    ego = ds[3]["ego"]
    assert len(ego[RADAR_HISTORY_KEY]) == 2
    scen = ds.scenarios[0]
    d = os.path.join(synth_root["split_dir"], "scene_0000", synth_root["cavs"][0])
    tss = synth_root["timestamps"]
    now = yaml.safe_load(open(os.path.join(d, f"{tss[3]}.yaml")))["lidar_pose"]
    for k, i in enumerate((2, 1)):
        past = yaml.safe_load(open(os.path.join(d, f"{tss[i]}.yaml")))["lidar_pose"]
        T = np.linalg.inv(x_to_world(now)) @ x_to_world(past)
        feats = rotate_radar_features(ds.radar_features_and_flags(scen, synth_root["cavs"][0], i)[0], T)
        r = ds.lidar_range
        keep = np.all((feats[:, :3] > np.asarray(r[:3])) & (feats[:, :3] < np.asarray(r[3:6])), axis=1)
        a = ds.radar_pre_processor
        ref = voxelize_numpy(feats[keep], a.voxel_size, a.lidar_range, a.max_points_per_voxel, a.max_voxels)
        _same_voxels(ego[RADAR_HISTORY_KEY][k], ref)
    batch = ds.collate_batch_train([ds[3], ds[2]])["ego"]
    assert set(torch.unique(batch[RADAR_HISTORY_KEY]["voxel_coords"][:, 0]).tolist()) <= {0, 1, 2, 3}
    # LiDAR-only temporal data has no radar history
    assert RADAR_HISTORY_KEY not in build_ds(_hypes(synth_root, frames=1))[3]["ego"]
