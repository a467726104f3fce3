"""Eq. (1)-(4) functions: hand-computed cases and physics checks on a scene with known motion."""
import numpy as np
import torch

from opencood_radar.data import doppler


def test_compensate_doppler_hand_case_numpy_and_torch():
    # point straight ahead, ego moving +x at 10 m/s, static target: v_rel = -10 -> v_r = 0
    xyz = np.array([[10.0, 0.0, 0.0], [0.0, 5.0, 0.0], [3.0, 4.0, 0.0]])
    v_rel = np.array([-10.0, 0.0, -6.0 + 2.0])
    v_ego = np.array([10.0, 0.0, 0.0])
    v_r = doppler.compensate_doppler(xyz, v_rel, v_ego)
    np.testing.assert_allclose(v_r, [0.0, 0.0, 2.0], atol=1e-9)  # u = (0.6, 0.8): 10*0.6 = 6
    vt = doppler.compensate_doppler(torch.tensor(xyz), torch.tensor(v_rel), torch.tensor(v_ego))
    assert isinstance(vt, torch.Tensor)
    np.testing.assert_allclose(vt.numpy(), v_r, atol=1e-9)


def test_compensate_doppler_uses_per_point_origin():
    xyz = np.array([[2.0, 5.0, 0.0], [2.0, 5.0, 0.0]])
    origins = np.array([[2.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    v_ego = np.array([0.0, 4.0, 0.0])
    v_r = doppler.compensate_doppler(xyz, np.zeros(2), v_ego, origins)
    # first radar sees the point straight along +y -> 4; second along (2,5)/|.| -> 4*5/sqrt(29)
    np.testing.assert_allclose(v_r, [4.0, 4.0 * 5 / np.sqrt(29)], atol=1e-9)


def test_history_compensation_eq2_moves_only_dynamic_points():
    xyz = np.array([[10.0, 0.0, 0.0], [0.0, 10.0, 0.0]])
    u = doppler.line_of_sight(xyz)
    v_r = np.array([5.0, 0.1])
    dyn = doppler.dynamic_mask(v_r, 0.5)
    out = doppler.compensate_history_points(xyz, v_r, u, 0.2, dyn)
    np.testing.assert_allclose(out, [[11.0, 0.0, 0.0], [0.0, 10.0, 0.0]], atol=1e-9)
    out_t = doppler.compensate_history_points(torch.tensor(xyz), torch.tensor(v_r), torch.tensor(u), 0.2,
                                              doppler.dynamic_mask(torch.tensor(v_r), 0.5))
    np.testing.assert_allclose(out_t.numpy(), out, atol=1e-9)


def test_features_eq3_eq4_layout():
    assert doppler.RADAR_FEATURES == ("x", "y", "z", "v_rel", "v_r", "v_rx", "v_ry", "dt")
    pts = np.array([[3.0, 4.0, 0.0, -1.0]])
    f = doppler.radar_frame_features(pts, np.zeros((1, 3)), np.array([5.0, 0.0, 0.0]), 0.0)
    # v_r = -1 + 5 * 0.6 = 2 ; (v_rx, v_ry) = 2 * (0.6, 0.8)
    np.testing.assert_allclose(f[0], [3, 4, 0, -1, 2, 1.2, 1.6, 0.0], atol=1e-6)


def test_rotate_radar_features_rotates_velocity():
    f = np.array([[1.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0]], np.float32)
    T = np.eye(4)
    T[:2, :2] = [[0, -1], [1, 0]]  # +90 deg about z
    T[0, 3] = 5.0
    g = doppler.rotate_radar_features(f, T)
    np.testing.assert_allclose(g[0], [5, 1, 0, 0, 1, 0, 1, 0], atol=1e-6)


def test_ego_velocity_from_poses_in_lidar_frame():
    p0 = [0, 0, 1.8, 0, 90.0, 0]
    p1 = [0, 1.0, 1.8, 0, 90.0, 0]  # moved +1 m along world y in 0.1 s, heading +y
    v = doppler.ego_velocity_from_poses(p1, pose_prev=p0, dt=0.1)
    np.testing.assert_allclose(v, [10.0, 0.0, 0.0], atol=1e-9)  # forward in the LiDAR frame
    v2 = doppler.ego_velocity_from_speed(36.0, [0, 0, 0, 0, 90.0, 0], p1)
    np.testing.assert_allclose(v2, [10.0, 0.0, 0.0], atol=1e-9)
    assert doppler.ego_velocity_from_poses(p1) is None


def _scan(info, cav, ts):
    from opencood_radar.data.io.radar import build_radar_reader
    from opencood_radar.data.io.frame_yaml import read_frame_yaml
    import os
    d = os.path.join(info["split_dir"], "scene_0000", cav)
    meta = read_frame_yaml(os.path.join(d, f"{ts}.yaml"))
    return build_radar_reader("npy_multi")(d, ts, meta), meta


def test_static_scene_from_moving_cav_compensates_to_zero(synth_root):
    from data_synth import build_ds
    from data_synth import tiny_hypes

    ds = build_ds(tiny_hypes(synth_root["split_dir"], history=0))
    scen = ds.scenarios[0]
    f = ds.radar_features(scen, scen.cavs[0], 2)
    v_rel, v_r = f[:, 3], f[:, 4]
    static = np.abs(v_rel) > 0  # all returns
    # the CAV drives 10 m/s: raw Doppler of static points is large, compensated is ~0
    dyn = np.abs(v_r) > 0.5
    assert np.median(np.abs(v_rel[~dyn])) > 3.0
    assert np.max(np.abs(v_r[~dyn])) < 0.05
    assert 0 < dyn.sum() < 0.3 * static.sum()  # only the target vehicle's returns stay dynamic


def _box_distance_bev(p, box):
    """BEV distance of points (N, 2) to an hwl box (0 inside)."""
    c, s = np.cos(-box[6]), np.sin(-box[6])
    d = p - box[:2]
    loc = d @ np.array([[c, s], [-s, c]])
    half = np.array([box[5], box[4]]) / 2
    return np.linalg.norm(np.maximum(np.abs(loc) - half, 0.0), axis=1)


def test_history_compensation_brings_mover_closer_to_current_box(synth_root):
    from data_synth import build_ds
    from data_synth import tiny_hypes

    dists = {}
    for comp in (True, False):
        h = tiny_hypes(synth_root["split_dir"], history=3)
        h["radar"]["history_compensation"] = comp
        ds = build_ds(h)
        scen = ds.scenarios[0]
        f = ds.radar_features(scen, scen.cavs[0], 3)
        box = ds[3]["ego"]["object_bbx_center"][list(ds[3]["ego"]["object_ids"]).index(7)]
        hist_dyn = (f[:, 7] > 0) & (np.abs(f[:, 4]) > 0.5)
        assert hist_dyn.sum() > 30
        dists[comp] = float(np.mean(_box_distance_bev(f[hist_dyn, :2], box)))
    print(f"mean BEV distance of history mover points to the current box: compensated {dists[True]:.3f} m, "
          f"uncompensated {dists[False]:.3f} m")
    assert dists[False] > 0.8  # history points lag by up to 15 m/s * 0.3 s
    assert dists[True] < 0.5 * dists[False]


def test_estimate_ego_velocity_recovers_synthetic_ego(synth_root):
    scan, meta = _scan(synth_root, synth_root["cavs"][0], synth_root["timestamps"][1])
    v, ratio, rms = doppler.estimate_ego_velocity_robust(scan.points[:, :3], scan.points[:, 3], scan.origins)
    truth = doppler.ego_velocity_from_speed(meta["ego_speed"], meta["true_ego_pos"], meta["lidar_pose"])
    assert np.linalg.norm(v[:2] - truth[:2]) < 0.2
    assert 0.7 < ratio < 1.0 and rms < 0.1
    v2 = doppler.estimate_ego_velocity(torch.tensor(scan.points[:, :3]), torch.tensor(scan.points[:, 3]), scan.origins)
    np.testing.assert_allclose(v2, v, atol=1e-6)


def test_estimate_ego_velocity_degenerate_input():
    v, ratio, rms = doppler.estimate_ego_velocity_robust(np.zeros((2, 3)), np.zeros(2))
    assert ratio == 0.0 and np.isinf(rms) and np.all(v == 0)
