"""Doppler-consistent geometric augmentation (random_world_flip / rotation / scaling).

The reference for every check is the *transformed raw scene*: each radar scan's points, sensor origins and ego
velocity transformed by G in their own frame, frame-to-frame transforms conjugated (G T G^-1), time scaled by s
for scaling; from it Eq. (1)-(4) are recomputed with opencood_radar.data.doppler. The augmented features must
equal those, the Doppler mask must be the transformed mask, and every CAV's data must land where G puts it.
"""
import math

import numpy as np
import pytest
import torch

from opencood_radar.data import doppler
from opencood_radar.data.augment import AUGMENTATIONS, build_augmentor
from opencood_radar.data.augment.geometric import (apply_world_transform, conjugate_pose,
                                                   pose_from_matrix, transform_radar)
from opencood_radar.errors import ConfigError
from opencood_radar.ops.boxes import boxes_to_corners_3d
from opencood_radar.utils.transforms import x1_to_x2, x_to_world
from opencood_radar.weather.depth import project_depth_optical

EPS = 0.5
DT0 = 0.1


def _h(G):
    H = np.eye(4)
    H[:3, :3] = G
    return H


def _raw_scans(seed=0):
    """Two scans of one CAV (current, one frame earlier): points (N, 4) x y z v_rel in the scan's LiDAR frame,
    per-point radar origins, the sensor velocity in that frame, the history -> current transform."""
    rng = np.random.default_rng(seed)
    scans = []
    T_hist = x1_to_x2([-1.2, -0.1, 0.0, 0.0, -2.0, 0.0], [0.0] * 6)
    for k in (0, 1):
        n = 300
        origins = rng.choice(np.array([[2.0, 0.0, 0.6], [0.0, 0.9, 0.6], [-2.0, 0.0, 0.6], [0.0, -0.9, 0.6]]), n)
        pts = rng.uniform([-60, -40, -1], [60, 40, 3], (n, 3))
        v_t = np.where(rng.random((n, 1)) < 0.3, rng.normal(0, 6, (n, 3)) * [1, 1, 0], 0.0)   # 30 % movers
        v_s = np.array([11.0, 0.4, 0.0])
        u = doppler.line_of_sight(pts, origins)
        v_rel = np.sum((v_t - v_s) * u, axis=1)
        scans.append(dict(points=np.c_[pts, v_rel], origins=origins, v_ego=v_s, dt=k * DT0,
                          T=None if k == 0 else T_hist))
    return scans


def _features(scans):
    return np.concatenate([doppler.radar_frame_features(s["points"], s["origins"], s["v_ego"], s["dt"], s["T"], EPS)
                           for s in scans], 0)


def _transform_scans(scans, G, kind):
    """The transformed raw scene (module docstring)."""
    out = []
    s = abs(np.linalg.det(G)) ** (1 / 3) if kind == "scale" else 1.0
    for sc in scans:
        p = sc["points"].copy()
        p[:, :3] = p[:, :3] @ G.T
        v_ego = sc["v_ego"] if kind == "scale" else G @ sc["v_ego"]      # scaling: time scales with space
        T = None if sc["T"] is None else _h(G) @ sc["T"] @ np.linalg.inv(_h(G))
        out.append(dict(points=p, origins=sc["origins"] @ G.T, v_ego=v_ego, dt=sc["dt"] * s, T=T))
    return out


FLIP_X = np.diag([1.0, -1.0, 1.0])
FLIP_Y = np.diag([-1.0, 1.0, 1.0])


def _rot(a):
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1.0]])


CASES = [("flip_x", FLIP_X, "orthogonal"), ("flip_y", FLIP_Y, "orthogonal"), ("rot", _rot(0.61), "orthogonal"),
         ("rot90", _rot(math.pi / 2), "orthogonal"), ("scale", np.eye(3) * 1.05, "scale"),
         ("shrink", np.eye(3) * 0.93, "scale")]


@pytest.mark.parametrize("name,G,kind", CASES, ids=[c[0] for c in CASES])
def test_eq1_to_eq4_hold_after_every_augmentation(name, G, kind):
    scans = _raw_scans()
    f = _features(scans)
    s = G[0, 0] if kind == "scale" else 1.0
    aug = transform_radar(f, G, time_scale=s)
    ref = _features(_transform_scans(scans, G, kind))
    np.testing.assert_allclose(aug, ref, atol=2e-4, rtol=1e-5)
    # explicit invariants: radial speeds unchanged (Eq. 1), mask unchanged, |(v_rx, v_ry)| unchanged (Eq. 3)
    assert np.array_equal(aug[:, 3:5], f[:, 3:5])
    assert np.array_equal(doppler.dynamic_mask(aug[:, 4], EPS), doppler.dynamic_mask(f[:, 4], EPS))
    np.testing.assert_allclose(np.hypot(aug[:, 5], aug[:, 6]), np.hypot(f[:, 5], f[:, 6]), atol=1e-5)
    assert np.any(f[:, 7] > 0) and np.allclose(aug[:, 7], f[:, 7] * s)


def test_scaling_speeds_with_fixed_time_would_break_the_doppler_mask():
    """Why scaling scales dt and not the speeds: the fixed-time alternative (speeds x s) keeps Eq. (1)-(2)
    but moves points across the m/s threshold eps."""
    f = _features(_raw_scans(seed=3))
    slow = f[:6].copy()                                # slow movers just above eps: 0.52 .. 0.55 m/s
    slow[:, 4] = [0.52, -0.53, 0.54, -0.55, 0.51, 0.3]
    f = np.concatenate([f, slow], 0)
    s = 0.9
    naive = f.copy()
    naive[:, :3] *= s
    naive[:, 3:7] *= s
    changed = doppler.dynamic_mask(naive[:, 4], EPS) != doppler.dynamic_mask(f[:, 4], EPS)
    band = (np.abs(f[:, 4]) > EPS) & (np.abs(f[:, 4]) <= EPS / s)
    assert band.any() and np.array_equal(changed, band)
    ours = transform_radar(f, np.eye(3) * s, time_scale=s)
    assert np.array_equal(doppler.dynamic_mask(ours[:, 4], EPS), doppler.dynamic_mask(f[:, 4], EPS))


def _bev_mask(feats, rng_xy=48.0, vs=0.8):
    """The model's Doppler mask (hard, max, no dilation) of radar points, one voxel per point."""
    from opencood_radar.models.doppler.doppler_mask import DopplerMask
    nx = int(round(2 * rng_xy / vs))
    keep = (np.abs(feats[:, 0]) < rng_xy) & (np.abs(feats[:, 1]) < rng_xy)
    f = feats[keep]
    ix = np.floor((f[:, 0] + rng_xy) / vs).astype(np.int64)
    iy = np.floor((f[:, 1] + rng_xy) / vs).astype(np.int64)
    coords = torch.as_tensor(np.stack([np.zeros_like(ix), np.zeros_like(ix), iy, ix], 1))
    dm = DopplerMask((nx, nx, 1), mode="hard", eps=EPS, reduce="max", dilation=0)
    return dm(torch.as_tensor(f[:, None, :]), torch.ones(len(f), dtype=torch.long), coords, 1)[0, 0].numpy()


@pytest.mark.parametrize("axis", ["x", "y", "rot90"])
def test_doppler_mask_of_the_transformed_sample_is_the_transformed_mask(axis):
    f = _features(_raw_scans(seed=5))
    f = f[(np.abs(f[:, 0]) < 47) & (np.abs(f[:, 1]) < 47)]
    G = {"x": FLIP_X, "y": FLIP_Y, "rot90": _rot(math.pi / 2)}[axis]
    before, after = _bev_mask(f), _bev_mask(transform_radar(f, G))
    assert before.sum() > 10
    # mask rows are y, columns x; flip 'x' mirrors y, flip 'y' mirrors x; rot90 (x, y) -> (-y, x)
    expected = {"x": before[::-1, :], "y": before[:, ::-1], "rot90": np.rot90(before, -1)}[axis]
    assert np.array_equal(after, expected)


def test_scaled_mask_is_the_pushed_forward_mask():
    f = _features(_raw_scans(seed=6))
    s = 1.04
    g = transform_radar(f, np.eye(3) * s, time_scale=s)
    dyn = doppler.dynamic_mask(f[:, 4], EPS)
    assert np.array_equal(doppler.dynamic_mask(g[:, 4], EPS), dyn)
    m = _bev_mask(g)
    vs, r = 0.8, 48.0
    cells = {(int(np.floor((y + r) / vs)), int(np.floor((x + r) / vs))) for x, y in g[dyn][:, :2]
             if abs(x) < r and abs(y) < r}
    assert {tuple(c) for c in np.argwhere(m > 0)} == cells


# --------------------------------------------------------------------------------------------- whole samples
def _camera(lidar):
    H, W = 24, 40
    K = np.array([[30.0, 0, 19.3], [0, 30.0, 12.0], [0, 0, 1]])
    B = np.eye(4)
    B[:3, :3] = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]).T
    E_body = np.eye(4)
    E_body[:3, 3] = [0.5, 0.1, 1.5]
    E = E_body @ B
    depth = project_depth_optical(lidar, E, K, H, W)
    imgs = np.random.default_rng(0).normal(size=(1, 3, H, W)).astype(np.float32)
    return {"imgs": imgs, "intrins": K[None].astype(np.float32), "extrinsics": E[None].astype(np.float32),
            "depth_map": depth[None, None].astype(np.float32)}


def _sample():
    rng = np.random.default_rng(1)
    ego_pose = np.array([100.0, 50.0, 1.9, 0.0, 30.0, 0.0])
    col_pose = np.array([112.0, 58.0, 1.8, 0.5, 75.0, -1.0])
    cavs = []
    for j, pose in enumerate((ego_pose, col_pose)):
        lidar = np.c_[rng.uniform([-40, -30, -1.5], [40, 30, 2], (500, 3)), rng.uniform(0, 1, 500)].astype(np.float32)
        radar = _features(_raw_scans(seed=10 + j)).astype(np.float32)
        cavs.append({"cav_id": str(j), "rank": j, "is_ego": j == 0, "timestamp": "000010", "lidar_pose": pose.copy(),
                     "lidar": lidar, "radar": radar, "camera": _camera(lidar)})
    bbx = np.zeros((6, 7), np.float32)
    bbx[:3] = [[10, 5, 0.8, 1.5, 2.0, 4.5, 0.3], [-8, 12, 0.7, 1.6, 1.9, 4.2, -2.0], [20, -6, 0.9, 1.4, 1.8, 4.0, 1.4]]
    mask = np.zeros(6, np.float32)
    mask[:3] = 1
    return {"sample_idx": 0, "scenario": "s", "timestamp": "000010", "ego_pose": ego_pose, "cavs": cavs,
            "object_bbx_center": bbx, "object_bbx_mask": mask, "object_ids": [1, 2, 3]}


def _in_ego(entry, ego_pose, cols=slice(0, 3), key="radar"):
    T = x1_to_x2(entry["lidar_pose"], ego_pose)
    return entry[key][:, cols].astype(np.float64) @ T[:3, :3].T + T[:3, 3]


@pytest.mark.parametrize("name,G,kind", CASES, ids=[c[0] for c in CASES])
def test_every_cav_lands_where_the_world_transform_puts_it(name, G, kind):
    import copy
    base = _sample()
    smp = copy.deepcopy(base)
    s = G[0, 0] if kind == "scale" else 1.0
    yaw_fn = {"flip_x": lambda y: -y, "flip_y": lambda y: np.pi - y}.get(name, (lambda y: y + math.atan2(G[1, 0], G[0, 0])))
    if kind == "scale":
        yaw_fn = lambda y: y
    apply_world_transform(smp, G, yaw_fn, kind=kind, scale=s, mirror=np.linalg.det(G) < 0)
    ego = base["ego_pose"]
    assert np.array_equal(smp["cavs"][0]["lidar_pose"], base["cavs"][0]["lidar_pose"])
    for b, a in zip(base["cavs"], smp["cavs"]):
        for key in ("lidar", "radar"):
            np.testing.assert_allclose(_in_ego(a, ego, key=key), _in_ego(b, ego, key=key) @ G.T, atol=2e-3)
        # the collaborator's new pose is a proper rigid pose: G T G^-1 rebuilt from [x y z roll yaw pitch]
        T_new = x1_to_x2(a["lidar_pose"], ego)
        assert np.linalg.det(T_new[:3, :3]) == pytest.approx(1.0, abs=1e-9)
        # radar Doppler velocity vectors (v_rx, v_ry) of the collaborator turn with G in the ego frame too
        vb = np.c_[b["radar"][:, 5:7], np.zeros(len(b["radar"]))] @ x1_to_x2(b["lidar_pose"], ego)[:3, :3].T
        va = np.c_[a["radar"][:, 5:7], np.zeros(len(a["radar"]))] @ T_new[:3, :3].T
        Q = G / s
        np.testing.assert_allclose(va[:, :2], (vb @ Q.T)[:, :2], atol=1e-4)
        # cameras: the LiDAR projected with the new calibration is the transformed depth image
        cb, ca = b["camera"], a["camera"]
        H, W = cb["imgs"].shape[-2:]
        d_after = project_depth_optical(a["lidar"], ca["extrinsics"][0], ca["intrins"][0], H, W)
        d_before = project_depth_optical(b["lidar"], cb["extrinsics"][0], cb["intrins"][0], H, W)
        if np.linalg.det(G) < 0:
            expect, img = d_before[:, ::-1], cb["imgs"][..., ::-1]
        else:
            expect, img = d_before * s, cb["imgs"]
        hit = (d_after > 0) & (expect > 0)
        assert hit.sum() > 30 and np.mean((d_after > 0) == (expect > 0)) > 0.97
        np.testing.assert_allclose(d_after[hit], expect[hit], rtol=1e-3)
        np.testing.assert_allclose(ca["depth_map"][0, 0], expect, rtol=1e-5, atol=1e-5)
        assert np.array_equal(ca["imgs"], img)
        assert np.linalg.det(np.asarray(ca["extrinsics"][0], np.float64)[:3, :3]) == pytest.approx(1.0, abs=1e-5)
    # boxes: the corners move with G (as sets: a mirrored box lists its corners in another order)
    n = 3
    cb = boxes_to_corners_3d(base["object_bbx_center"][:n].astype(np.float64), "hwl") @ G.T
    ca = boxes_to_corners_3d(smp["object_bbx_center"][:n].astype(np.float64), "hwl")
    for i in range(n):
        assert np.allclose(np.sort(np.round(ca[i], 3), axis=0), np.sort(np.round(cb[i], 3), axis=0), atol=2e-3)


def test_pose_matrix_round_trip():
    for pose in ([1, 2, 3, 0, 0, 0], [5, -3, 1.2, 4.0, 137.0, -6.0], [0, 0, 0, -10, -170, 20]):
        M = x_to_world(pose)
        np.testing.assert_allclose(x_to_world(pose_from_matrix(M)), M, atol=1e-12)
    # conjugating the ego itself gives the ego
    e = [3.0, 4.0, 1.0, 0.0, 20.0, 0.0]
    np.testing.assert_allclose(conjugate_pose(e, e, FLIP_X), e, atol=1e-9)


def test_opencood_schema_registry_and_errors():
    assert {"random_world_flip", "random_world_rotation", "random_world_scaling"} <= set(AUGMENTATIONS)
    cfg = [{"NAME": "random_world_flip", "ALONG_AXIS_LIST": ["x"]},
           {"NAME": "random_world_rotation", "WORLD_ROT_ANGLE": [-0.78539816, 0.78539816]},
           {"NAME": "random_world_scaling", "WORLD_SCALE_RANGE": [0.95, 1.05]}]
    aug = build_augmentor(cfg, context={"gt_range": [-140.8, -40, -3, 140.8, 40, 1]})
    assert aug.names == [c["NAME"] for c in cfg] and bool(aug)
    assert not build_augmentor(cfg, train=False)                 # no augmentation outside training
    a, b = _sample(), _sample()
    aug(a, np.random.default_rng(4))
    aug(b, np.random.default_rng(4))
    assert all(np.array_equal(x["radar"], y["radar"]) for x, y in zip(a["cavs"], b["cavs"]))   # seeded
    assert len(a["augmentations"]) >= 2
    # a scalar WORLD_ROT_ANGLE means [-a, a] (OpenCOOD)
    assert build_augmentor([{"NAME": "random_world_rotation", "WORLD_ROT_ANGLE": 0.3}]).names == ["random_world_rotation"]
    for bad, msg in [([{"NAME": "random_world_flop"}], "unknown 'random_world_flop'"),
                     ([{"NAME": "random_world_flip", "ALONG_AXIS_LIST": ["z"]}], "ALONG_AXIS_LIST"),
                     ([{"NAME": "random_world_rotation", "WORLD_ROT_ANGLE": [1.0, -1.0]}], "WORLD_ROT_ANGLE"),
                     ([{"NAME": "random_world_scaling", "WORLD_SCALE_RANGE": [0.0, 1.1]}], "positive"),
                     ([{"NAME": "random_world_scaling", "WORLD_SCALE": [0.9, 1.1]}], "unknown key"),
                     ({"NAME": "random_world_flip"}, "expected a list")]:
        with pytest.raises(ConfigError, match=msg):
            build_augmentor(bad)


def test_boxes_rotated_out_of_range_are_dropped():
    smp = _sample()
    aug = build_augmentor([{"NAME": "random_world_rotation", "WORLD_ROT_ANGLE": [math.pi / 2, math.pi / 2]}],
                          context={"gt_range": [-30, -15, -3, 30, 15, 3]})
    aug(smp, np.random.default_rng(0))
    # (10, 5) -> (-5, 10) stays; (-8, 12) -> (-12, -8) stays; (20, -6) -> (6, 20) leaves |y| <= 15
    assert smp["object_ids"] == [1, 2] and smp["object_bbx_mask"].sum() == 2


def test_schema_for_config_validators():
    from opencood_radar.data.augment import augmentation_schema, check_data_augment
    schema = augmentation_schema()
    assert schema["random_world_rotation"] == ("WORLD_ROT_ANGLE",)
    assert {"lisa_weather", "radar_artefacts", "random_world_flip", "random_world_scaling"} <= set(schema)
    check_data_augment([{"NAME": "random_world_flip", "ALONG_AXIS_LIST": ["x", "y"]}])
    with pytest.raises(ConfigError, match="hypes.yaml: data_augment\\[0\\]"):
        check_data_augment([{"NAME": "nope"}], where="hypes.yaml")
