"""Generator API / CLI behaviour and sensor models on hand-built scenes."""
from __future__ import annotations

import os

import numpy as np
import pytest

from opencood_radar.sim import SimulationError, generate
from opencood_radar.sim.scene import KIND_POLE, KIND_VEHICLE, SceneState
from opencood_radar.sim.town import make_scene
from opencood_radar.sim.radar import RadarParams, simulate_radar
from opencood_radar.sim.sensors import LIDAR_HEIGHT, RADAR_MOUNTS, mount_pose
from opencood_radar.tools.cli import main as cli_main

FAST = dict(scenarios=1, frames=1, cavs=2, cameras=False, progress=False)


def test_refuses_non_empty_out_and_overwrite_keeps_foreign_files(tmp_path):
    split = tmp_path / "train"
    split.mkdir()
    (split / "notes.txt").write_text("mine")
    with pytest.raises(SimulationError, match="not empty"):
        generate(tmp_path, **FAST)
    folders = generate(tmp_path, overwrite=True, **FAST)
    assert (split / "notes.txt").read_text() == "mine"
    assert len(folders) == 1 and os.path.isfile(os.path.join(folders[0], "data_protocol.yaml"))
    with pytest.raises(SimulationError, match="not empty"):
        generate(tmp_path, **FAST)
    # leftovers inside a scenario folder the run rewrites are kept but reported
    (split / "scene_0000" / "999").mkdir()
    with pytest.warns(UserWarning, match="999"):
        generate(tmp_path, overwrite=True, **FAST)
    assert (split / "scene_0000" / "999").is_dir()
    blocker = tmp_path / "file_root"
    blocker.write_text("x")
    with pytest.raises(SimulationError, match="not a folder"):
        generate(blocker, **FAST)


@pytest.mark.parametrize("bad, msg", [
    (dict(cavs=1), "cavs"), (dict(cavs=6), "cavs"), (dict(cavs=2.5), "cavs"), (dict(frames=0), "frames"),
    (dict(scenarios=0), "scenarios"), (dict(density="medium"), "density"), (dict(split="val"), "split"),
    (dict(image_size=(4, 4)), "image_size"), (dict(image_size="big"), "image_size"), (dict(seed=-1), "seed"),
    (dict(road="roundabout"), "road"),
])
def test_bad_arguments(tmp_path, bad, msg):
    kw = dict(FAST)
    kw.update(bad)
    with pytest.raises(SimulationError, match=msg):
        generate(tmp_path, **kw)
    assert not (tmp_path / "train").exists()


def test_cli(tmp_path, capsys):
    rc = cli_main(["simulate", "--out", str(tmp_path), "--cavs", "7", "--quiet"])
    assert rc == 2 and "cavs" in capsys.readouterr().err
    rc = cli_main(["simulate", "--out", str(tmp_path), "--split", "test", "--frames", "1", "--cavs", "2",
                   "--no-camera", "--quiet", "--seed", "5", "--road", "straight"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "frames/s" in out
    cav = sorted(os.listdir(tmp_path / "test" / "scene_0000"))[0]
    names = os.listdir(tmp_path / "test" / "scene_0000" / cav)
    assert "000000.pcd" in names and not any(n.endswith(".png") for n in names)
    with pytest.raises(SystemExit):
        cli_main(["simulate", "--out", str(tmp_path), "--image-size", "12by4"])


@pytest.mark.parametrize("density", ["sparse", "dense"])
@pytest.mark.parametrize("cavs", [2, 5])
def test_scene_cavs_within_comm_range(density, cavs):
    rng = np.random.default_rng(7)
    for road in ("straight", "intersection"):
        sc = make_scene(rng, road=road, density=density, cavs=cavs, frames=40)
        assert len(sc.cav_ids) == cavs
        n_moving = sum(1 for v in sc.vehicles if not v.parked and not v.is_cav)
        assert n_moving == (10 if density == "sparse" else 40) or (density == "dense" and n_moving >= 30)
        assert any(v.parked for v in sc.vehicles)
        for f in (0, 20, 39):
            st = sc.state(f)
            p = np.array([st.boxes[st.index_of(c), :2] for c in sc.cav_ids])
            assert np.linalg.norm(p[:, None] - p[None], axis=-1).max() < 70.0
        ids = [v.vid for v in sc.vehicles]
        assert len(set(ids)) == len(ids) and len({len(str(i)) for i in ids}) == 1


def _hand_scene(ego_v):
    """Ego vehicle at the origin heading +x with velocity ego_v, a static pole 20 m ahead and 3 m left,
    a car 30 m ahead moving at +5 m/s, nothing else."""
    boxes = np.array([
        [0.0, 0.0, 0.78, 2.3, 0.95, 0.78, 0.0],
        [20.0, 3.0, 3.5, 0.15, 0.15, 3.5, 0.0],
        [30.0, -1.0, 0.8, 2.2, 0.9, 0.8, 0.0],
    ])
    vel = np.array([ego_v, [0.0, 0.0, 0.0], [5.0, 0.0, 0.0]])
    return SceneState(boxes=boxes, vel=vel, ids=np.array([1, -1, 2]), kind=np.array([KIND_VEHICLE, KIND_POLE,
                      KIND_VEHICLE]), refl=np.full(3, 0.5), color=np.full((3, 3), 0.5), yaw_rate=np.zeros(3))


def test_doppler_static_and_moving_targets():
    ego_v = np.array([10.0, 0.5, 0.0])
    st = _hand_scene(ego_v)
    ego = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    lidar_pose = mount_pose(ego, (0.0, 0.0, LIDAR_HEIGHT, 0.0))
    rp = mount_pose(ego, RADAR_MOUNTS[0])
    params = RadarParams(ghosts_mean=0.0, p_detect={"vehicle": 1.0, "pole": 1.0, "rail": 1.0, "building": 1.0,
                                                    "ground": 0.0})
    skip = np.array([True, False, False])
    out = simulate_radar(st, rp, ego_v, lidar_pose, np.random.default_rng(0), params, skip=skip)
    pts, label = out["points"].astype(np.float64), out["label"]
    pole, car = label == 1, label == 2
    assert pole.sum() >= 3 and car.sum() >= 3
    # exact relation with the true direction: only the velocity noise (0.1 m/s) remains
    u = out["u_true"]
    expect = np.einsum("ij,ij->i", st.vel[label] - ego_v, u)
    res_true = pts[:, 3] - expect
    assert np.abs(res_true).max() < 5 * params.velocity_noise
    assert np.abs(pts[pole, 3] + u[pole] @ ego_v).max() < 5 * params.velocity_noise
    # with u measured from the noisy point (radar origin in the LiDAR frame): within the angular noise
    origin_l = np.array(RADAR_MOUNTS[0][:3]) - np.array([0.0, 0.0, LIDAR_HEIGHT])
    d = pts[:, :3] - origin_l
    um = d / np.linalg.norm(d, axis=1, keepdims=True)
    assert np.abs(pts[pole, 3] + um[pole] @ ego_v).max() < 0.6
    # the car ahead drives at 5 m/s, the ego at 10 m/s: closing at ~5 m/s -> v_rel ~ -5
    assert np.median(pts[car, 3]) == pytest.approx(-5.0, abs=0.3)
    # coarse geometry: radar points scatter around the true ones by the angular noise, not by centimetres
    err = np.linalg.norm(out["true_world"] - (pts[:, :3] + [0.0, 0.0, LIDAR_HEIGHT]), axis=1)
    assert 0.1 < np.median(err) < 2.0


def test_radar_ghosts_and_ground_clutter():
    st = _hand_scene(np.array([8.0, 0.0, 0.0]))
    ego = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    lidar_pose = mount_pose(ego, (0.0, 0.0, LIDAR_HEIGHT, 0.0))
    rp = mount_pose(ego, RADAR_MOUNTS[0])
    n_ghost, n_ground = 0, 0
    for s in range(20):
        out = simulate_radar(st, rp, st.vel[0], lidar_pose, np.random.default_rng(s), RadarParams(),
                             skip=np.array([True, False, False]))
        n_ghost += int((out["label"] == -3).sum())
        n_ground += int((out["label"] == -2).sum())
    assert 20 <= n_ghost <= 120  # Poisson mean 3 per frame
    assert n_ground > 20


@pytest.mark.parametrize("road", ["straight", "intersection"])
def test_no_vehicle_boxes_overlap(road):
    from shapely.geometry import Polygon

    from opencood_radar.ops.boxes import boxes_to_corners_3d

    sc = make_scene(np.random.default_rng(3), road=road, density="dense", cavs=5, frames=30)
    for f in (0, 15, 29):
        st = sc.state(f)
        veh = st.boxes[st.kind == KIND_VEHICLE]
        hwl = np.stack([veh[:, 0], veh[:, 1], veh[:, 2], 2 * veh[:, 5], 2 * veh[:, 4], 2 * veh[:, 3], veh[:, 6]], 1)
        polys = [Polygon(c[:4, :2]) for c in boxes_to_corners_3d(hwl)]
        for a in range(len(polys)):
            for b in range(a + 1, len(polys)):
                assert polys[a].intersection(polys[b]).area < 1e-6, (f, a, b)


def test_point_velocity_rigid_body():
    from opencood_radar.sim.radar import point_velocity

    st = _hand_scene(np.zeros(3))
    st.yaw_rate[2] = 0.5  # the car at (30, -1) turns left at 0.5 rad/s
    pts = np.array([[32.0, -1.0, 0.8], [30.0, 0.0, 0.8], [20.0, 3.0, 1.0], [5.0, 5.0, 0.0]])
    v = point_velocity(st, np.array([2, 2, 1, -2]), pts)
    np.testing.assert_allclose(v, [[5.0, 1.0, 0.0], [4.5, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])


def test_ground_material_lane_lines():
    from opencood_radar.sim.scene import GROUND_ASPHALT, GROUND_GRASS, GROUND_MARKING

    sc = make_scene(np.random.default_rng(0), road="straight", density="sparse", cavs=2, frames=1)
    x = np.array([10.0, 1.5, 5.0, 0.0, 12.0, 12.0])
    y = np.array([0.0, 3.5, 3.5, 20.0, -6.8, -5.0])
    assert sc.ground_material(x, y).tolist() == [GROUND_MARKING, GROUND_MARKING, GROUND_ASPHALT, GROUND_GRASS,
                                                  GROUND_MARKING, GROUND_ASPHALT]
    sc = make_scene(np.random.default_rng(0), road="intersection", density="sparse", cavs=2, frames=1)
    # the crossing road is asphalt with its own centre line; no lines inside the crossing square
    assert sc.ground_material(np.array([0.0, 0.0, 3.0]), np.array([20.0, 3.0, 0.0])).tolist() == [
        GROUND_MARKING, GROUND_ASPHALT, GROUND_ASPHALT]
