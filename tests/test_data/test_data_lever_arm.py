"""Ego velocity of the radar path: causal by default, SE(3) twist from poses, and one velocity per radar
(lever arm ``v_s = v + w x r_s``) on a turning vehicle built by hand with exact Doppler."""
from __future__ import annotations

import os
import shutil
import sys

import numpy as np
import pytest
import yaml

sys.path.insert(0, os.path.dirname(__file__))
from data_synth import build_ds, tiny_hypes  # noqa: E402

from opencood_radar.data import doppler
from opencood_radar.config.radar_schema import col
from opencood_radar.utils.transforms import x_to_world

SPEED, YAW_RATE, DT = 10.0, 0.5, 0.1  # m/s, rad/s (a 20 m radius turn), s
# radar mounts (LiDAR frame, m) and boresight yaws (deg): front, front corners, rear, rear corners
MOUNTS = [(2.5, 0.0, -1.0), (2.0, -1.0, -1.0), (2.0, 1.0, -1.0), (-2.5, 0.0, -1.0), (-2.0, 1.0, -1.0),
          (-2.0, -1.0, -1.0)]
YAWS = [0.0, -60.0, 60.0, 180.0, 120.0, -120.0]


def turning_pose(t: float):
    """LiDAR pose ``[x, y, z, roll, yaw, pitch]`` of a vehicle at constant speed and yaw rate (left turn)."""
    th = YAW_RATE * t
    r = SPEED / YAW_RATE
    return [r * np.sin(th) + 3.0, r * (1.0 - np.cos(th)) - 2.0, 1.8, 0.0, float(np.degrees(th)), 0.0]


def write_turning_split(root, frames: int = 4, seed: int = 0) -> str:
    """One CAV turning on an arc among world-fixed scatterers; six radars, each point seen by the radar whose
    boresight is closest, with the exact ``v_rel = (0 - v_s) . u`` where ``v_s = v + w x r_s`` at the scan."""
    rng = np.random.default_rng(seed)
    static_w = np.stack([rng.uniform(-30, 40, 900), rng.uniform(-25, 45, 900), rng.uniform(0.3, 2.5, 900)], 1)
    split = os.path.join(str(root), "train")
    d = os.path.join(split, "scene_turn", "100")
    os.makedirs(d, exist_ok=True)
    v_body = np.array([SPEED, 0.0, 0.0])
    w_body = np.array([0.0, 0.0, YAW_RATE])
    for f in range(frames):
        ts = f"{f:06d}"
        pose = turning_pose(f * DT)
        T_w2l = np.linalg.inv(x_to_world(pose))
        pts = static_w @ T_w2l[:3, :3].T + T_w2l[:3, 3]
        pts = pts[(np.linalg.norm(pts[:, :2], axis=1) > 4.0) & (np.linalg.norm(pts[:, :2], axis=1) < 28.0)]
        az = np.degrees(np.arctan2(pts[:, 1], pts[:, 0]))
        which = np.abs((az[:, None] - np.asarray(YAWS)[None] + 180) % 360 - 180).argmin(1)
        meta = {"lidar_pose": [float(v) for v in pose], "true_ego_pos": [float(v) for v in pose],
                "ego_speed": SPEED * 3.6, "vehicles": {}}
        for i, (m, yaw) in enumerate(zip(MOUNTS, YAWS)):
            meta[f"radar{i}"] = {"extrinsic": x_to_world([*m, 0.0, yaw, 0.0]).tolist()}
            p = pts[which == i]
            u = p - np.asarray(m)
            u /= np.linalg.norm(u, axis=1, keepdims=True)
            v_s = v_body + np.cross(w_body, np.asarray(m))
            v_rel = -(u * v_s).sum(1)
            np.save(os.path.join(d, f"{ts}_radar{i}.npy"), np.concatenate([p, v_rel[:, None]], 1).astype(np.float32))
        with open(os.path.join(d, f"{ts}.yaml"), "w") as fh:
            yaml.safe_dump(meta, fh)
    return split


def per_sensor_residual(ds, ti: int) -> dict:
    """``{radar mount: max |v_r|}`` of the frame at index ``ti`` (static world: v_r should be 0)."""
    scen = ds.scenarios[0]
    feats = ds.radar_features(scen, "100", ti)
    scan = ds._radar_scan(scen, "100", scen.timestamps[ti])
    assert feats.shape[0] == len(scan) > 100
    vr = feats[:, col("v_r")]
    out = {}
    for m in MOUNTS:
        sel = np.all(np.abs(scan.origins - np.asarray(m, np.float32)) < 1e-4, axis=1)
        assert sel.sum() > 5, f"radar at {m} saw too few points"
        out[m] = float(np.abs(vr[sel]).max())
    return out


@pytest.fixture(scope="module")
def turning_split(tmp_path_factory):
    return write_turning_split(tmp_path_factory.mktemp("turning"))


def _ds(split, **radar):
    h = tiny_hypes(split, modality=(False, True, False), history=0)
    h["radar"].update(radar)
    h["preprocess"]["cav_lidar_range"] = [-32.0, -32.0, -4.0, 32.0, 32.0, 4.0]
    return build_ds(h)


@pytest.mark.parametrize("mode", ["backward", "central"])
def test_turning_vehicle_static_returns_compensate_at_every_sensor(turning_split, mode):
    ds = _ds(turning_split, ego_velocity=mode)
    assert ds.ego_velocity_source == mode
    for ti in (1, 2):  # backward needs the previous frame; frame 0 falls back to ego_speed
        res = per_sensor_residual(ds, ti)
        assert max(res.values()) < 0.05, res
    # the default is the causal one
    assert _ds(turning_split).ego_velocity_source == "backward"


def test_without_lever_arm_the_side_radars_are_wrong(turning_split):
    """The same data with one velocity for all radars (the LiDAR's): the off-centre radars see the yaw-rate
    term (|w x r| up to 1.25 m/s here) as motion of static points."""
    res = per_sensor_residual(_ds(turning_split, lever_arm=False), 2)
    assert max(res.values()) > 0.3, res
    v, w = _ds(turning_split).ego_motion(_ds(turning_split).scenarios[0], "100", 2)
    np.testing.assert_allclose(v, [SPEED, 0, 0], atol=1e-4)
    np.testing.assert_allclose(w, [0, 0, YAW_RATE], atol=1e-5)


def test_backward_ego_velocity_never_reads_the_next_frame(turning_split, tmp_path):
    """Causality: changing the pose of frame 3 leaves the radar features of frame 2 unchanged (backward),
    while the offline central difference does read it."""
    split2 = str(tmp_path / "train")
    shutil.copytree(turning_split, split2)
    path = os.path.join(split2, "scene_turn", "100", "000003.yaml")
    with open(path) as fh:
        meta = yaml.safe_load(fh)
    meta["lidar_pose"][0] += 0.7
    with open(path, "w") as fh:
        yaml.safe_dump(meta, fh)
    for mode, same in (("backward", True), ("central", False)):
        a = _ds(turning_split, ego_velocity=mode)
        b = _ds(split2, ego_velocity=mode)
        fa = a.radar_features(a.scenarios[0], "100", 2)
        fb = b.radar_features(b.scenarios[0], "100", 2)
        assert np.array_equal(fa, fb) == same, mode


def test_old_ego_velocity_names_warn_and_map():
    from opencood_radar.data.fusion.intermediate import RadarIntermediateFusionDataset as D
    from opencood_radar.errors import ConfigError

    with pytest.warns(DeprecationWarning, match="central"):
        assert D._ego_velocity_key("poses") == "backward"
    with pytest.warns(DeprecationWarning):
        assert D._ego_velocity_key("speed") == "ego_speed"
    with pytest.raises(ConfigError, match="radar.ego_velocity"):
        D._ego_velocity_key("forward")


def test_twist_between_poses_is_exact_on_an_arc():
    v, w = doppler.twist_between_poses(turning_pose(0.3), turning_pose(0.4), 0.1)
    np.testing.assert_allclose(v, [SPEED, 0, 0], atol=1e-9)
    np.testing.assert_allclose(w, [0, 0, YAW_RATE], atol=1e-9)
    # the translation-only difference (old central / one-sided) is off by the chord angle on the same arc
    v_old = doppler.ego_velocity_from_poses(turning_pose(0.4), pose_prev=turning_pose(0.3), dt=0.1)
    assert abs(v_old[1]) > 0.2
    # straight motion: the plain difference rotated into the frame
    p0, p1 = [0, 0, 1.8, 0, 30.0, 0], [np.cos(np.radians(30)), np.sin(np.radians(30)), 1.8, 0, 30.0, 0]
    v, w = doppler.twist_between_poses(p0, p1, 0.1)
    np.testing.assert_allclose(v, [10.0, 0, 0], atol=1e-9)
    np.testing.assert_allclose(w, 0, atol=1e-12)
    with pytest.raises(ValueError):
        doppler.twist_between_poses(p0, p1, 0.0)


def test_ego_motion_from_poses_modes():
    cur, prev, nxt = turning_pose(1.0), turning_pose(0.9), turning_pose(1.1)
    assert doppler.ego_motion_from_poses(cur, None, nxt, 0.1, "backward") is None
    for mode, args in (("backward", (prev, None)), ("central", (prev, nxt)), ("central", (None, nxt))):
        v, w = doppler.ego_motion_from_poses(cur, *args, 0.1, mode)
        np.testing.assert_allclose(v, [SPEED, 0, 0], atol=1e-6)
        np.testing.assert_allclose(w, [0, 0, YAW_RATE], atol=1e-6)
    with pytest.raises(ValueError):
        doppler.ego_motion_from_poses(cur, prev, nxt, 0.1, "forward")


def test_sensor_velocity_and_rotation_vector():
    np.testing.assert_allclose(doppler.sensor_velocity([10, 0, 0], 0.5, [2.0, 1.0, 0.0]), [9.5, 1.0, 0.0])
    vs = doppler.sensor_velocity([10, 0, 0], [0, 0, 0.5], np.array([[2.0, 1.0, 0.0], [-2.0, 0.0, 0.0]]))
    np.testing.assert_allclose(vs, [[9.5, 1.0, 0.0], [10.0, -1.0, 0.0]])
    rng = np.random.default_rng(1)
    for ang in (1e-8, 0.3, 2.0, np.pi - 1e-6):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        R = np.eye(3) + np.sin(ang) * K + (1 - np.cos(ang)) * K @ K
        np.testing.assert_allclose(doppler.rotation_vector(R), ang * axis, atol=1e-5)
