"""Sensor models of the synthetic OPV2V-R generator: rotating LiDAR, four pinhole cameras, the mounts of all
sensors (the six 4D radars' two profiles live in :mod:`opencood_radar.sim.radar`).

All sensors are mounted level (roll = pitch = 0) on a vehicle driving on the flat ground ``z = 0``.
Mount positions are in the vehicle frame (origin on the ground below the box centre, x forward, y left,
z up). Poses are OPV2V's ``[x, y, z, roll, yaw, pitch]`` (m, deg) in the world.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import List, Tuple

import numpy as np

from opencood_radar.sim.raycast import GROUND, cast_grid, spherical_grid
from opencood_radar.sim.scene import SceneState
from opencood_radar.utils.transforms import x_to_world

GROUND_REFLECTIVITY = np.array([0.3, 0.12, 0.65])  # LiDAR reflectivity of grass, asphalt, lane marking
LIDAR_HEIGHT = 1.9  # m above the ground, vehicle frame (0, 0, 1.9)

# radar i: (x, y, z, yaw_deg) in the vehicle frame; 0 front, 1 front-right, 2 front-left, 3 back,
# 4 back-left, 5 back-right
RADAR_MOUNTS: Tuple[Tuple[float, float, float, float], ...] = (
    (2.4, 0.0, 0.55, 0.0),
    (2.1, -0.9, 0.55, -60.0),
    (2.1, 0.9, 0.55, 60.0),
    (-2.4, 0.0, 0.6, 180.0),
    (-2.1, 0.9, 0.6, 120.0),
    (-2.1, -0.9, 0.6, -120.0),
)
# camera i: (x, y, z, yaw_deg): 0 front, 1 right-rear, 2 left-rear, 3 back
CAMERA_MOUNTS: Tuple[Tuple[float, float, float, float], ...] = (
    (2.0, 0.0, 1.5, 0.0),
    (0.0, -0.9, 1.5, -110.0),
    (0.0, 0.9, 1.5, 110.0),
    (-2.2, 0.0, 1.5, 180.0),
)


@dataclass
class LidarParams:
    beams: int = 32
    elevation_deg: Tuple[float, float] = (-25.0, 10.0)  # lowest, highest beam
    azimuth_step_deg: float = 0.2
    max_range: float = 120.0  # m
    range_noise: float = 0.02  # m (1 sigma)
    dropout: float = 0.02  # fraction of returns lost at random
    intensity_noise: float = 0.02


@dataclass
class CameraParams:
    width: int = 160
    height: int = 96
    fov_deg: float = 100.0  # horizontal
    max_depth: float = 250.0  # m; ground beyond is drawn as haze with depth 0


def mount_pose(vehicle_pose_world: np.ndarray, mount) -> List[float]:
    """World pose [x, y, z, roll, yaw, pitch] of a level sensor at ``mount`` = (x, y, z, yaw_deg) in the
    vehicle frame of a vehicle with world pose ``vehicle_pose_world`` ([x, y, z, roll, yaw, pitch])."""
    T = x_to_world(vehicle_pose_world)
    p = T @ np.array([mount[0], mount[1], mount[2], 1.0])
    return [float(p[0]), float(p[1]), float(p[2]), 0.0, float(vehicle_pose_world[4] + mount[3]), 0.0]


def camera_intrinsic(params: CameraParams) -> np.ndarray:
    """3x3 pinhole intrinsic for the optical frame (x right, y down, z forward)."""
    f = params.width / (2.0 * np.tan(np.radians(params.fov_deg) / 2.0))
    return np.array([[f, 0.0, params.width / 2.0], [0.0, f, params.height / 2.0], [0.0, 0.0, 1.0]])


# ------------------------------------------------------------------------------------------------ LiDAR
def simulate_lidar(state: SceneState, lidar_pose, ground_material, rng: np.random.Generator, params: LidarParams,
                   skip=None):
    """Spinning LiDAR. Returns ``(points, box_index)``: points (N, 4) float32 [x, y, z, intensity] in the
    LiDAR frame, intensity in [0, 1]; ``box_index`` (N,) index into ``state`` (GROUND for the ground).
    ``ground_material(x, y)`` gives the ground material (:meth:`Scene.ground_material`)."""
    T = x_to_world(lidar_pose)
    origin = T[:3, 3]
    az = np.arange(0.0, 360.0, params.azimuth_step_deg) - 180.0
    el = np.linspace(params.elevation_deg[0], params.elevation_deg[1], params.beams)
    dirs, col_az = spherical_grid(az, el, np.radians(lidar_pose[4]))
    hits = cast_grid(origin, dirs, col_az, state.boxes, params.max_range, skip=skip)
    ok = np.isfinite(hits.t)
    ok &= rng.random(ok.shape) >= params.dropout
    t = hits.t[ok] + rng.normal(0.0, params.range_noise, int(ok.sum()))
    d = dirs[ok]
    idx = hits.index[ok]
    cosi = hits.cos_incidence[ok]
    pw = origin[None] + d * t[:, None]
    refl = np.where(idx >= 0, state.refl[np.maximum(idx, 0)], 0.0)
    ground = idx == GROUND
    refl[ground] = GROUND_REFLECTIVITY[ground_material(pw[ground, 0], pw[ground, 1])]
    inten = refl * (0.3 + 0.7 * cosi) + rng.normal(0.0, params.intensity_noise, t.size)
    inten = np.clip(inten, 0.0, 1.0)
    pl = (pw - T[:3, 3]) @ T[:3, :3]  # world -> LiDAR frame
    pts = np.concatenate([pl, inten[:, None]], axis=1).astype(np.float32)
    return pts, idx


# ------------------------------------------------------------------------------------------------ camera
SKY_TOP = np.array([0.35, 0.55, 0.85])
SKY_HORIZON = np.array([0.75, 0.85, 0.95])
HAZE = np.array([0.78, 0.82, 0.86])
# indexed by ground material (grass, asphalt, marking)
GROUND_COLOURS = np.array([[0.32, 0.48, 0.24], [0.33, 0.33, 0.35], [0.88, 0.88, 0.84]])


def render_camera(state: SceneState, cam_pose, params: CameraParams, ground_material, skip=None):
    """Render one level pinhole camera by casting one ray per pixel (a z-buffer: nearest surface wins).
    Returns ``(image uint8 H x W x 3, depth float16 H x W)``; depth is metric along the optical axis,
    0 for sky / beyond ``max_depth``. Vehicles are shaded by incidence and fade into haze with depth."""
    W, H = params.width, params.height
    K = camera_intrinsic(params)
    f, cx, cy = K[0, 0], K[0, 2], K[1, 2]
    u = np.arange(W) + 0.5
    v = np.arange(H) + 0.5
    # body frame (x forward, y left, z up) = optical (x right, y down, z forward) -> (z, -x, -y)
    bx = np.ones((H, W))
    by = np.broadcast_to(-(u[None] - cx) / f, (H, W))
    bz = np.broadcast_to(-(v[:, None] - cy) / f, (H, W))
    norm = np.sqrt(bx ** 2 + by ** 2 + bz ** 2)
    body = np.stack([bx, by, bz], -1) / norm[..., None]
    T = x_to_world(cam_pose)
    dirs = body @ T[:3, :3].T
    col_az = np.arctan2(dirs[0, :, 1], dirs[0, :, 0])
    hits = cast_grid(T[:3, 3], dirs, col_az, state.boxes, params.max_depth, skip=skip)
    t = hits.t
    depth = np.where(np.isfinite(t), t * body[..., 0], 0.0)
    # sky gradient
    up = np.clip(dirs[..., 2] * 3.0, 0.0, 1.0)[..., None]
    img = SKY_HORIZON * (1 - up) + SKY_TOP * up
    fog = np.exp(-np.where(np.isfinite(t), t, 0.0) / 180.0)[..., None]
    g = hits.index == GROUND
    if g.any():
        pw = T[:3, 3][None] + dirs[g] * t[g][:, None]
        base = GROUND_COLOURS[ground_material(pw[:, 0], pw[:, 1])]
        img[g] = base * fog[g] + HAZE * (1 - fog[g])
    b = hits.index >= 0
    if b.any():
        col = state.color[hits.index[b]] * (0.45 + 0.55 * hits.cos_incidence[b])[:, None]
        img[b] = col * fog[b] + HAZE * (1 - fog[b])
    img = np.clip(np.round(img * 255.0), 0, 255).astype(np.uint8)
    return img, depth.astype(np.float16)
