"""Hand-written OPV2V-R frame folders with exactly known motion, for the data tests.

World: static scatterers (walls and posts) fixed in the world; CAVs drive straight at constant velocity
along their heading; one target vehicle (id 7) drives at ``target_vel``. Radar returns carry the exact
``v_rel = (v_target - v_sensor) . u`` of docs/design.md, u from the radar's origin; six radars per CAV
(front, front-right, front-left, back, back-left, back-right), each point seen by the radar whose boresight
is closest to it. Points are written in the CAV's LiDAR frame (``points_frame: lidar``) or in each radar's
frame (``points_frame='sensor'``).
"""
from __future__ import annotations

import os
from typing import Dict

import numpy as np
import yaml

from opencood_radar.data.io.pcd import write_lidar_pcd
from opencood_radar.utils.transforms import x_to_world

RADAR_YAWS = [0.0, -60.0, 60.0, 180.0, 120.0, -120.0]  # 0 front, 1 front-right, 2 front-left, 3 back, 4 back-left, 5 back-right
RADAR_POS = [(2.0, 0.0, -1.0), (1.5, -0.8, -1.0), (1.5, 0.8, -1.0), (-2.0, 0.0, -1.0), (-1.5, 0.8, -1.0),
             (-1.5, -0.8, -1.0)]
LIDAR_Z = 1.8
TARGET_EXTENT = (2.2, 0.9, 0.75)  # half l, w, h


def _radar_extrinsic(i: int) -> np.ndarray:
    T = x_to_world([*RADAR_POS[i], 0.0, RADAR_YAWS[i], 0.0])  # radar -> LiDAR
    return T


def _static_points(rng) -> np.ndarray:
    """World-fixed scatterers: two long walls along x at y = +-12 and posts, z in [0.2, 2.5]."""
    xs = rng.uniform(-60, 120, 500)
    walls = np.stack([xs, np.where(rng.random(500) < 0.5, 12.0, -12.0) + rng.normal(0, 0.2, 500),
                      rng.uniform(0.2, 2.5, 500)], 1)
    posts = np.stack([rng.uniform(-60, 120, 120), rng.uniform(-11, 11, 120), rng.uniform(0.2, 2.0, 120)], 1)
    return np.concatenate([walls, posts], 0)


def _target_local(rng, n: int = 60) -> np.ndarray:
    l, w, h = TARGET_EXTENT
    return np.stack([rng.uniform(-l, l, n), rng.uniform(-w, w, n), rng.uniform(-h, h, n)], 1)


def write_synthetic_split(root, split: str = "train", scenario: str = "scene_0000", frames: int = 4,
                          cav_speed: float = 10.0, yaw_deg: float = 30.0, target_vel=(15.0, 0.0, 0.0) ,
                          target_start=(25.0, 3.0), n_cavs: int = 2, camera: bool = True,
                          points_frame: str = "lidar", seed: int = 0, image_hw=(32, 48)) -> Dict:
    """Write ``<root>/<split>/<scenario>/<cav>/<ts>.{yaml,pcd}``, radar ``.npy``, camera ``.png``.

    Coordinates of ``target_start`` and CAV offsets are in the ego's initial heading frame. Returns a dict
    with the world velocities: ``{'cav_vel': {cav: (3,)}, 'target_vel': (3,), 'cavs': [...],
    'timestamps': [...], 'split_dir': path}``.
    """
    rng = np.random.default_rng(seed)
    yaw = np.radians(yaw_deg)
    R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1.0]])
    heading = R @ np.array([1.0, 0, 0])
    static_local = _static_points(rng)  # in the heading frame
    static_w = static_local @ R.T + np.array([5.0, -3.0, 0.0])
    tgt_local = _target_local(rng)
    tgt_vel_w = R @ np.asarray(target_vel, float)
    cavs = [str(100 + 10 * k) for k in range(n_cavs)]
    offsets = [np.array([0.0, 0.0, 0.0]), np.array([-15.0, -4.0, 0.0]), np.array([40.0, 4.0, 0.0])]
    cav_vel = {c: cav_speed * heading for c in cavs}
    split_dir = os.path.join(str(root), split)
    tss = [f"{2 * f:06d}" for f in range(frames)]
    for f, ts in enumerate(tss):
        t = 0.1 * f
        tgt_c = R @ np.array([target_start[0], target_start[1], 0.0]) + np.array([5.0, -3.0, 0.0]) + tgt_vel_w * t
        tgt_c[2] = TARGET_EXTENT[2]
        tgt_pts_w = tgt_local @ R.T + tgt_c
        cav_pos = {}
        for k, c in enumerate(cavs):
            p = np.array([5.0, -3.0, 0.0]) + R @ offsets[k] + cav_vel[c] * t
            cav_pos[c] = p
        for k, c in enumerate(cavs):
            d = os.path.join(split_dir, scenario, c)
            os.makedirs(d, exist_ok=True)
            lidar_pose = [float(cav_pos[c][0]), float(cav_pos[c][1]), LIDAR_Z, 0.0, float(yaw_deg), 0.0]
            T_l2w = x_to_world(lidar_pose)
            T_w2l = np.linalg.inv(T_l2w)
            pts_w = np.concatenate([static_w, tgt_pts_w], 0)
            vel_w = np.concatenate([np.zeros_like(static_w), np.broadcast_to(tgt_vel_w, tgt_pts_w.shape)], 0)
            pts_l = pts_w @ T_w2l[:3, :3].T + T_w2l[:3, 3]
            keep = np.linalg.norm(pts_l[:, :2], axis=1) < 100
            pts_l, vel_w_k = pts_l[keep], vel_w[keep]
            # LiDAR
            inten = rng.uniform(0, 1, (pts_l.shape[0], 1)).astype(np.float32)
            write_lidar_pcd(os.path.join(d, f"{ts}.pcd"), np.concatenate([pts_l, inten], 1).astype(np.float32))
            # radar: assign to the radar with the closest boresight
            az = np.degrees(np.arctan2(pts_l[:, 1], pts_l[:, 0]))
            diff = np.abs((az[:, None] - np.asarray(RADAR_YAWS)[None] + 180) % 360 - 180)
            which = diff.argmin(1)
            meta = {"lidar_pose": lidar_pose,
                    "true_ego_pos": [float(cav_pos[c][0]), float(cav_pos[c][1]), 0.0, 0.0, float(yaw_deg), 0.0],
                    "predicted_ego_pos": [float(cav_pos[c][0]), float(cav_pos[c][1]), 0.0, 0.0, float(yaw_deg), 0.0],
                    "ego_speed": float(cav_speed * 3.6)}
            for i in range(6):
                E = _radar_extrinsic(i)
                meta[f"radar{i}"] = {"cords": [0.0] * 6, "extrinsic": E.tolist()}
                sel = which == i
                p = pts_l[sel]
                org_w = T_l2w[:3, :3] @ E[:3, 3] + T_l2w[:3, 3]
                p_w = p @ T_l2w[:3, :3].T + T_l2w[:3, 3]
                u = p_w - org_w
                u /= np.linalg.norm(u, axis=1, keepdims=True)
                v_rel = ((vel_w_k[sel] - cav_vel[c]) * u).sum(1)
                out = np.concatenate([p, v_rel[:, None]], 1)
                if points_frame == "sensor":
                    Ei = np.linalg.inv(E)
                    out[:, :3] = p @ Ei[:3, :3].T + Ei[:3, 3]
                np.save(os.path.join(d, f"{ts}_radar{i}.npy"), out.astype(np.float32))
            vehicles = {7: {"angle": [0.0, float(yaw_deg), 0.0], "center": [0.0, 0.0, TARGET_EXTENT[2]],
                            "extent": list(TARGET_EXTENT), "location": [float(tgt_c[0]), float(tgt_c[1]), 0.0],
                            "speed": float(np.linalg.norm(tgt_vel_w) * 3.6)}}
            for c2 in cavs:
                if c2 != c:
                    vehicles[int(c2)] = {"angle": [0.0, float(yaw_deg), 0.0], "center": [0.0, 0.0, 0.75],
                                         "extent": [2.3, 1.0, 0.75],
                                         "location": [float(cav_pos[c2][0]), float(cav_pos[c2][1]), 0.0],
                                         "speed": float(cav_speed * 3.6)}
            meta["vehicles"] = vehicles
            if camera:
                from PIL import Image

                H, W = image_hw
                K = [[W / 2.0, 0, W / 2.0], [0, W / 2.0, H / 2.0], [0, 0, 1.0]]
                for ci, cyaw in enumerate([0.0, 90.0, 180.0, -90.0]):
                    meta[f"camera{ci}"] = {"cords": [0.0] * 6, "intrinsic": K,
                                           "extrinsic": x_to_world([0.0, 0.0, 0.0, 0.0, cyaw, 0.0]).tolist()}
                    img = (rng.uniform(0, 255, (H, W, 3))).astype(np.uint8)
                    Image.fromarray(img).save(os.path.join(d, f"{ts}_camera{ci}.png"))
            with open(os.path.join(d, f"{ts}.yaml"), "w") as fh:
                yaml.safe_dump(meta, fh)
    return {"cav_vel": cav_vel, "target_vel": tgt_vel_w, "cavs": cavs, "timestamps": tss, "split_dir": split_dir,
            "yaw_deg": yaw_deg}


def tiny_hypes(split_dir: str, modality=(True, True, False), history: int = 2, proj_first: bool = False,
               **extra) -> dict:
    """Small-geometry hypes for the dataset tests (range 64 x 32 m, voxel 0.8 m)."""
    rng = [-32.0, -16.0, -4.0, 32.0, 16.0, 4.0]
    h = {"name": "t", "root_dir": split_dir, "validate_dir": split_dir,
         "train_params": {"max_cav": 5},
         "modality": {"lidar": modality[0], "radar": modality[1], "camera": modality[2]},
         "radar": {"format": "npy_multi", "history_frames": history, "dynamic_eps": 0.5},
         "camera": {"depth_source": "lidar", "final_dim": [16, 24]},
         "fusion": {"core_method": "RadarIntermediateFusionDataset", "args": {"proj_first": proj_first}},
         "preprocess": {"core_method": "RadarVoxelPreprocessor", "cav_lidar_range": rng,
                        "args": {"voxel_size": [0.8, 0.8, 8.0], "max_points_per_voxel": 8,
                                 "max_voxel_train": 4000, "max_voxel_test": 4000}},
         "postprocess": {"core_method": "VoxelPostprocessor",
                         "anchor_args": {"cav_lidar_range": rng, "l": 3.9, "w": 1.6, "h": 1.56, "r": [0, 90],
                                         "feature_stride": 2, "num": 2},
                         "target_args": {"pos_threshold": 0.6, "neg_threshold": 0.45, "score_threshold": 0.2},
                         "order": "hwl", "max_num": 20, "nms_thresh": 0.15}}
    h.update(extra)
    return h


def build_ds(hypes, train=True, **kw):
    """``RadarIntermediateFusionDataset(hypes, visualize, train, **kw)`` with the real postprocessor."""
    from opencood_radar.data import RadarIntermediateFusionDataset

    return RadarIntermediateFusionDataset(hypes, visualize=kw.pop("visualize", False), train=train, **kw)
