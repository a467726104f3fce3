"""wild_setting: pose noise and latency (OpenCOOD's basedataset.py semantics, docs/host.md)."""
import numpy as np
import pytest

from data_synth import build_ds
from data_synth import tiny_hypes

from opencood_radar.data.wild import WildSetting


def test_delay_frames_sim_and_real():
    w = WildSetting({"async": True, "async_mode": "sim", "async_overhead": 250})
    assert w.delay_frames(0, 1, False) == 2 and w.delay_frames(0, 0, True) == 0
    r = WildSetting({"async": True, "async_mode": "real", "async_overhead": 100, "data_size": 1.06,
                     "transmission_speed": 27, "backbone_delay": 10, "seed": 3})
    d = [r.delay_ms(i, 1, False) for i in range(50)]
    assert min(d) >= 1.06 / 27 * 1000 + 10 and max(d) <= 100 + 1.06 / 27 * 1000 + 10
    assert d == [r.delay_ms(i, 1, False) for i in range(50)]  # seeded, order independent
    with pytest.raises(ValueError, match="async_mod"):
        WildSetting({"async_mod": "sim"})


def test_pose_noise_only_non_ego_and_seeded():
    w = WildSetting({"loc_err": True, "xyz_std": 0.5, "ryp_std": 2.0, "seed": 1})
    p = np.array([10.0, 5.0, 1.8, 0.0, 30.0, 0.0])
    assert np.array_equal(w.noisy_pose(p, 4, 0, True), p)
    n1, n2 = w.noisy_pose(p, 4, 1, False), w.noisy_pose(p, 4, 1, False)
    assert np.array_equal(n1, n2) and not np.allclose(n1[:3], p[:3])
    assert n1[3] == p[3] and n1[5] == p[5] and n1[4] != p[4]
    noise = np.array([w.noisy_pose(p, i, 1, False)[:3] - p[:3] for i in range(400)])
    assert 0.4 < noise.std() < 0.6


def test_dataset_latency_uses_earlier_sensor_data_current_gt(synth_root):
    base = build_ds(tiny_hypes(synth_root["split_dir"]))
    h = tiny_hypes(synth_root["split_dir"], wild_setting={"async": True, "async_mode": "sim", "async_overhead": 200})
    late = build_ds(h)
    e0, e1 = base[3]["ego"], late[3]["ego"]
    np.testing.assert_allclose(e1["lidar_pose"][0], e0["lidar_pose"][0])  # ego never delayed
    np.testing.assert_allclose(e1["lidar_pose"][1], base[1]["ego"]["lidar_pose"][1])  # 2 frames earlier
    np.testing.assert_allclose(e1["object_bbx_center"], e0["object_bbx_center"])  # GT from now
    r_late = e1["processed_radar"][1]["voxel_features"]
    r_early = base[1]["ego"]["processed_radar"][1]["voxel_features"]
    assert r_late.shape == r_early.shape and np.allclose(r_late, r_early)


def test_dataset_pose_noise(synth_root):
    h = tiny_hypes(synth_root["split_dir"], wild_setting={"loc_err": True, "xyz_std": 0.3, "ryp_std": 1.0, "seed": 5})
    ds, base = build_ds(h), build_ds(tiny_hypes(synth_root["split_dir"]))
    a, b = ds[2]["ego"], base[2]["ego"]
    np.testing.assert_allclose(a["lidar_pose"][0], b["lidar_pose"][0])
    assert not np.allclose(a["lidar_pose"][1:], b["lidar_pose"][1:])
    assert not np.allclose(a["pairwise_t_matrix"][1, 0], b["pairwise_t_matrix"][1, 0])
    np.testing.assert_allclose(ds[2]["ego"]["lidar_pose"], a["lidar_pose"])  # same sample -> same noise
