"""The two radar profiles of the simulator: ``carla`` (CARLA's ray-cast radar, the default) and ``realistic``."""
from __future__ import annotations

import os

import numpy as np
import pytest
import yaml

from opencood_radar.sim import SimulationError, generate
from opencood_radar.sim.radar import (
    CarlaRadarParams, RadarParams, carla_ray_directions, profile_of, radar_mounts, radar_params, radar_pose,
    simulate_radar_carla, simulate_radar_profile,
)
from opencood_radar.sim.raycast import GROUND, cast_rays
from opencood_radar.sim.scene import KIND_POLE, KIND_VEHICLE, SceneState
from opencood_radar.sim.sensors import LIDAR_HEIGHT, mount_pose
from opencood_radar.sim.writer import build_scene, scenario_rng, sensor_velocity_world, vehicle_pose
from opencood_radar.tools.cli import main as cli_main
from opencood_radar.utils.transforms import x_to_world


def _hand_scene(ego_v, yaw_rate=0.0):
    """Ego at the origin heading +x, a pole 20 m ahead 3 m left, a car 30 m ahead at +5 m/s, a car crossing
    25 m ahead-right at +4 m/s along +y."""
    boxes = np.array([[0.0, 0.0, 0.78, 2.3, 0.95, 0.78, 0.0], [20.0, 3.0, 3.5, 0.15, 0.15, 3.5, 0.0],
                      [30.0, -1.0, 0.8, 2.2, 0.9, 0.8, 0.0], [25.0, -8.0, 0.8, 2.2, 0.9, 0.8, np.pi / 2]])
    vel = np.array([ego_v, [0.0, 0.0, 0.0], [5.0, 0.0, 0.0], [0.0, 4.0, 0.0]])
    return SceneState(boxes=boxes, vel=vel, ids=np.array([1, -1, 2, 3]),
                      kind=np.array([KIND_VEHICLE, KIND_POLE, KIND_VEHICLE, KIND_VEHICLE]), refl=np.full(4, 0.5),
                      color=np.full((4, 3), 0.5), yaw_rate=np.array([yaw_rate, 0.0, 0.0, 0.0]))


def _front(st, params):
    ego = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    lidar_pose = mount_pose(ego, (0.0, 0.0, LIDAR_HEIGHT, 0.0))
    rp = radar_pose(ego, radar_mounts(params)[0], params)
    return rp, lidar_pose, sensor_velocity_world(st, 0, rp)


def test_default_profile_and_parameters():
    p = radar_params()
    assert isinstance(p, CarlaRadarParams) and profile_of(p) == "carla"
    assert p.rays_per_frame == int(p.points_per_second / p.frame_rate)
    assert profile_of(radar_params("realistic")) == "realistic"
    assert radar_params("carla", points_per_second=3000.0, frame_rate=20.0).rays_per_frame == 150
    with pytest.raises(ValueError, match="radar_profile"):
        radar_params("lidar")
    with pytest.raises(ValueError, match="unknown"):
        radar_params("carla", p_detect={})
    with pytest.raises(ValueError, match="horizontal_fov"):
        radar_params("carla", horizontal_fov=200.0)
    with pytest.raises(ValueError, match="points_per_second"):
        radar_params("carla", points_per_second=0)
    # mounts: the carla profile lifts the radars to mount_height and pitches them up
    assert all(m[2] == p.mount_height for m in radar_mounts(p))
    assert all(m[2] < 1.0 for m in radar_mounts(RadarParams()))
    assert radar_pose([0, 0, 0, 0, 0, 0], radar_mounts(p)[0], p)[5] == p.mount_pitch


def test_carla_rays_follow_carlas_pattern():
    """CARLA draws the end point Range * [1, tan(h/2) r cos a, tan(v/2) r sin a] with r, a uniform: rays
    crowd to the boresight (half the rays within half the ellipse's radius)."""
    p = CarlaRadarParams(horizontal_fov=90.0, vertical_fov=20.0, points_per_second=200000.0)
    d, length = carla_ray_directions(p, np.random.default_rng(0))
    assert d.shape == (20000, 3) and np.allclose(np.linalg.norm(d, axis=1), 1.0)
    y = d[:, 1] / d[:, 0] / np.tan(np.radians(45.0))
    z = d[:, 2] / d[:, 0] / np.tan(np.radians(10.0))
    r = np.hypot(y, z)
    assert r.max() <= 1.0 + 1e-9 and np.mean(r < 0.5) == pytest.approx(0.5, abs=0.02)
    assert np.allclose(d[:, 0] * length, p.range)  # every ray ends on the plane x = range


def test_carla_every_hit_is_a_detection_with_exact_geometry():
    st = _hand_scene(np.array([10.0, 0.0, 0.0]))
    p = radar_params("carla")
    rp, lidar_pose, v_s = _front(st, p)
    skip = np.array([True, False, False, False])
    out = simulate_radar_carla(st, rp, v_s, lidar_pose, np.random.default_rng(3), p, skip=skip)
    # the same rays cast directly: each ray that hits within its length is one detection, nothing else
    d_s, length = carla_ray_directions(p, np.random.default_rng(3))
    Tr = x_to_world(rp)
    hits = cast_rays(Tr[:3, 3], d_s @ Tr[:3, :3].T, st.boxes, float(length.max()), skip=skip)
    n_hit = int((np.isfinite(hits.t) & (hits.t <= length)).sum())
    assert out["points"].shape == (n_hit, 4) and n_hit > 100
    assert set(np.unique(out["label"])) <= {GROUND, 1, 2, 3} and not (out["label"] == -3).any()
    # exact: the written point is the true hit (LiDAR frame), no noise
    Tl = x_to_world(lidar_pose)
    pw = out["points"][:, :3].astype(np.float64) @ Tl[:3, :3].T + Tl[:3, 3]
    assert np.abs(pw - out["true_world"]).max() < 1e-3


def test_carla_velocity_is_the_relative_radial_velocity():
    ego_v = np.array([10.0, 0.5, 0.0])
    st = _hand_scene(ego_v, yaw_rate=0.2)
    p = radar_params("carla")
    rp, lidar_pose, v_s = _front(st, p)
    # the radar moves with the CAV plus the yaw-rate lever arm of its mount
    assert not np.allclose(v_s, ego_v)
    out = simulate_radar_carla(st, rp, v_s, lidar_pose, np.random.default_rng(0), p,
                               skip=np.array([True, False, False, False]))
    pts, lab = out["points"].astype(np.float64), out["label"]
    origin_l = (np.linalg.inv(x_to_world(lidar_pose)) @ np.append(x_to_world(rp)[:3, 3], 1.0))[:3]
    u_l = pts[:, :3] - origin_l
    u_l /= np.linalg.norm(u_l, axis=1, keepdims=True)
    u = u_l @ x_to_world(lidar_pose)[:3, :3].T  # measured direction, world frame
    v_t = np.where((lab >= 0)[:, None], st.vel[np.maximum(lab, 0)], 0.0)
    expect = np.einsum("ij,ij->i", v_t - v_s, u)
    assert np.abs(pts[:, 3] - expect).max() < 1e-3
    for k, v_close in ((1, None), (2, -5.0), (3, None)):
        assert (lab == k).sum() >= 3, k
    assert np.abs(pts[lab == 1, 3] + u[lab == 1] @ v_s).max() < 1e-3  # static pole: -v_sensor . u
    assert np.median(pts[lab == 2, 3]) == pytest.approx(-5.0, abs=0.5)  # closing on the car ahead
    assert np.median(pts[lab == GROUND, 3]) < 0  # the ground ahead approaches


def test_carla_deterministic_with_a_seed():
    sc = build_scene(0, "train", 0, 2, 2, "sparse")
    st = sc.state(1)
    p = radar_params("carla")
    i = st.index_of(sc.cav_ids[0])
    skip = np.zeros(len(st.boxes), bool)
    skip[i] = True
    ego = vehicle_pose(st, i)
    lp = mount_pose(ego, (0.0, 0.0, LIDAR_HEIGHT, 0.0))
    rp = radar_pose(ego, radar_mounts(p)[0], p)
    runs = [simulate_radar_profile(st, rp, sensor_velocity_world(st, i, rp), lp, scenario_rng(0, "train", 0, s),
                                   p, skip=skip)["points"] for s in (5, 5, 6)]
    assert np.array_equal(runs[0], runs[1]) and runs[0].tobytes() == runs[1].tobytes()
    assert not (runs[0].shape == runs[2].shape and np.array_equal(runs[0], runs[2]))
    # density of the front radar in a drawn scene: CARLA-like (V2X-R's front radar: 1,111-1,281)
    assert 900 <= runs[0].shape[0] <= 1500, runs[0].shape


def _radar0_counts(root, split="train"):
    sdir = os.path.join(root, split, "scene_0000")
    with open(os.path.join(sdir, "data_protocol.yaml")) as fh:
        proto = yaml.safe_load(fh)
    counts = [np.load(os.path.join(sdir, c, f))[:, 0].size for c in sorted(os.listdir(sdir))
              if os.path.isdir(os.path.join(sdir, c)) for f in os.listdir(os.path.join(sdir, c)) if f.endswith("_radar0.npy")]
    return proto, np.asarray(counts)


def test_generate_profiles_and_cli(tmp_path):
    fast = dict(scenarios=1, frames=1, cavs=2, cameras=False, progress=False)
    generate(tmp_path / "r", radar_profile="realistic", **fast)
    proto, counts = _radar0_counts(tmp_path / "r")
    assert proto["radar_profile"] == "realistic" and "p_detect" in proto["radar"]
    assert proto["radar_mounts"][0][2] < 1.0 and 100 <= counts.mean() <= 500, counts
    generate(tmp_path / "c", radar={"points_per_second": 5000.0}, **fast)
    proto, counts = _radar0_counts(tmp_path / "c")
    assert proto["radar_profile"] == "carla" and proto["radar"]["points_per_second"] == 5000.0
    assert counts.max() <= 500
    with pytest.raises(SimulationError, match="radar_profile"):
        generate(tmp_path / "x", radar_profile="sonar", **fast)
    with pytest.raises(SimulationError, match="unknown"):
        generate(tmp_path / "y", radar={"ghosts_mean": 1.0}, **fast)
    rc = cli_main(["simulate", "--out", str(tmp_path / "cli"), "--frames", "1", "--cavs", "2", "--no-camera",
                   "--quiet", "--radar_profile", "realistic", "--radar_param", "ghosts_mean=0"])
    assert rc == 0
    proto, _ = _radar0_counts(tmp_path / "cli")
    assert proto["radar_profile"] == "realistic" and proto["radar"]["ghosts_mean"] == 0.0
