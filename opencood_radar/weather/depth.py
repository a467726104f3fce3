"""Camera depth from the LiDAR, for camera weather on data without depth maps.

No released dataset ships the simulator's ``<ts>_camera{i}_depth.npy``. Koschmieder fog needs a path length per
pixel, so here the frame's own (clear) LiDAR scan is projected into the camera with the calibration of the frame
YAML (``camera{i}: {extrinsic, intrinsic}``, OPV2V convention: ``extrinsic`` = camera body frame -> LiDAR, body
x forward, y left, z up; ``intrinsic`` the 3x3 pinhole matrix), nearest return per pixel (a z-buffer), then
densified by a nearest-depth fill: each empty pixel takes the smallest depth of its already-filled 8-neighbours,
repeated ``fill_px`` times (so holes up to ``2 fill_px`` wide between LiDAR rings close). Pixels still empty
(sky, or beyond the LiDAR's reach) get ``sky_depth`` metres ("max-depth sky"). Depth is along the optical axis,
as the simulator's depth maps.
"""
from __future__ import annotations

import numpy as np

#: optical (x right, y down, z forward) from body (x forward, y left, z up): the dataset's camera convention
R_OPT_FROM_BODY = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
DEFAULT_FILL_PX = 8
DEFAULT_SKY_DEPTH = 200.0   # m: LISA's rmax, the LiDAR's reach


def project_depth_optical(points: np.ndarray, extrinsic_optical_to_lidar, intrinsic, height: int,
                          width: int) -> np.ndarray:
    """Sparse depth (H, W) float64 in metres along the optical axis; 0 where no point projects.

    points: (N, >=3) LiDAR-frame xyz; ``extrinsic_optical_to_lidar``: 4x4 optical camera frame (x right, y down,
    z forward) -> LiDAR; the nearest point wins a pixel (pixel index = floor of the projection).
    """
    d = np.zeros((height, width), np.float64)
    pts = np.asarray(points, np.float64)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError(f"points: expected an (N, >=3) array, got shape {pts.shape}")
    E = np.asarray(extrinsic_optical_to_lidar, np.float64)
    K = np.asarray(intrinsic, np.float64)
    if E.shape != (4, 4) or K.shape != (3, 3) or not (np.all(np.isfinite(E)) and np.all(np.isfinite(K))):
        raise ValueError(f"camera calibration: expected a finite 4x4 extrinsic and 3x3 intrinsic, got {E.shape} / {K.shape}")
    if pts.shape[0] == 0:
        return d
    Ei = np.linalg.inv(E)
    opt = pts[:, :3] @ Ei[:3, :3].T + Ei[:3, 3]
    z = opt[:, 2]
    ok = z > 0.1
    opt, z = opt[ok], z[ok]
    uv = opt @ K.T
    u = np.floor(uv[:, 0] / z).astype(np.int64)
    v = np.floor(uv[:, 1] / z).astype(np.int64)
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    u, v, z = u[inside], v[inside], z[inside]
    order = np.argsort(-z, kind="stable")    # far first: the nearest is written last
    d[v[order], u[order]] = z[order]
    return d


def project_lidar_depth(points: np.ndarray, extrinsic_body_to_lidar, intrinsic, height: int, width: int) -> np.ndarray:
    """:func:`project_depth_optical` for an OPV2V ``camera{i}.extrinsic`` (camera *body* frame -> LiDAR)."""
    E = np.asarray(extrinsic_body_to_lidar, np.float64)
    if E.shape != (4, 4):
        raise ValueError(f"camera calibration: expected a 4x4 extrinsic, got {E.shape}")
    B = np.eye(4)
    B[:3, :3] = R_OPT_FROM_BODY.T       # optical -> body
    return project_depth_optical(points, E @ B, intrinsic, height, width)


def densify_depth(sparse: np.ndarray, fill_px: int = DEFAULT_FILL_PX, sky_depth: float = DEFAULT_SKY_DEPTH) -> np.ndarray:
    """Nearest-depth fill of a sparse depth map (0 = empty): ``fill_px`` rounds of "an empty pixel takes the
    smallest filled 8-neighbour depth"; what stays empty becomes ``sky_depth``. Filled pixels never change."""
    if fill_px < 0 or not sky_depth > 0:
        raise ValueError(f"densify_depth: expected fill_px >= 0 and sky_depth > 0, got {fill_px}, {sky_depth}")
    cur = np.where(np.asarray(sparse, np.float64) > 0, np.asarray(sparse, np.float64), np.inf)
    for _ in range(int(fill_px)):
        empty = ~np.isfinite(cur)
        if not empty.any():
            break
        pad = np.pad(cur, 1, constant_values=np.inf)
        h, w = cur.shape
        best = np.full_like(cur, np.inf)
        for dy in (0, 1, 2):
            for dx in (0, 1, 2):
                if dy == 1 and dx == 1:
                    continue
                np.minimum(best, pad[dy:dy + h, dx:dx + w], out=best)
        cur = np.where(empty, best, cur)
    return np.where(np.isfinite(cur), cur, float(sky_depth))


def lidar_depth_map(points: np.ndarray, meta: dict, cam: int, height: int, width: int,
                    fill_px: int = DEFAULT_FILL_PX, sky_depth: float = DEFAULT_SKY_DEPTH) -> np.ndarray:
    """Dense depth (H, W) of camera ``cam`` from the LiDAR ``points`` and the frame YAML ``meta``
    (``camera{cam}.extrinsic`` / ``.intrinsic``). KeyError / ValueError name what is missing."""
    key = f"camera{cam}"
    calib = meta.get(key) if isinstance(meta, dict) else None
    if not isinstance(calib, dict) or "extrinsic" not in calib or "intrinsic" not in calib:
        raise KeyError(f"{key}: no extrinsic / intrinsic calibration in the frame YAML")
    sparse = project_lidar_depth(points, calib["extrinsic"], calib["intrinsic"], height, width)
    return densify_depth(sparse, fill_px, sky_depth)
