"""Point and box masks: OpenCOOD's range and ego-body masks (:func:`mask_points_by_range`, :func:`mask_ego_points`),
and the front-camera field of view (hypes ``fov: true``, V2X-R's evaluation setting).

V2X-R's benchmark configs crop every agent's LiDAR and radar points to the ego's camera-0 field of view and keep
only the ground-truth boxes with at least one of those points inside; its published AP numbers are FOV numbers.
Our default (and the paper's protocol) is the full 360 deg; ``fov: true`` reproduces the crop so results can be
compared with V2X-R's tables.

Geometry: a point in the ego LiDAR frame is visible when, moved into the ego's optical camera-0 frame (z along
the optical axis), it has positive depth and its pixel ``K [x/z, y/z, 1]`` lies inside the camera-0 image
(``0 <= u < W``, ``0 <= v < H``, W x H the image's size on disk).
"""
from __future__ import annotations

import numpy as np

from opencood_radar.ops.boxes import box_sizes


def camera_fov_mask(xyz: np.ndarray, K: np.ndarray, optical_to_lidar: np.ndarray, width: int, height: int) -> np.ndarray:
    """(N,) bool: which of the ``xyz`` (N, 3) points (in the LiDAR frame of ``optical_to_lidar``) the camera sees.

    ``K`` (3, 3) intrinsics at the ``width`` x ``height`` image, ``optical_to_lidar`` (4, 4) optical camera ->
    LiDAR (x right, y down, z forward in the camera)."""
    xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
    if xyz.shape[0] == 0:
        return np.zeros((0,), bool)
    T = np.linalg.inv(np.asarray(optical_to_lidar, np.float64))
    cam = xyz @ T[:3, :3].T + T[:3, 3]
    z = cam[:, 2]
    front = z > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        uvw = cam @ np.asarray(K, np.float64).T
        u = uvw[:, 0] / z
        v = uvw[:, 1] / z
    return front & (u >= 0) & (u < width) & (v >= 0) & (v < height)


def boxes_with_points(xyz: np.ndarray, boxes: np.ndarray, order: str = "hwl") -> np.ndarray:
    """(M,) bool: which of the ``boxes`` (M, 7) ``x y z h w l yaw`` (``order`` hwl, or lwh) hold at least one
    of the ``xyz`` (N, 3) points (inside or on the faces)."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 7)
    xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
    out = np.zeros((boxes.shape[0],), bool)
    h, w, l = box_sizes(boxes, order)  # checks the order first
    if xyz.shape[0] == 0 or boxes.shape[0] == 0:
        return out
    for m in range(boxes.shape[0]):
        d = xyz - boxes[m, :3]
        r = np.hypot(l[m], w[m]) / 2.0
        near = (np.abs(d[:, 0]) <= r) & (np.abs(d[:, 1]) <= r) & (np.abs(d[:, 2]) <= h[m] / 2.0)
        if not near.any():
            continue
        c, s = np.cos(boxes[m, 6]), np.sin(boxes[m, 6])
        dn = d[near]
        lx = c * dn[:, 0] + s * dn[:, 1]  # into the box frame: rotate by -yaw
        ly = -s * dn[:, 0] + c * dn[:, 1]
        out[m] = bool(((np.abs(lx) <= l[m] / 2.0) & (np.abs(ly) <= w[m] / 2.0)).any())
    return out


def mask_points_by_range(points: np.ndarray, lidar_range) -> np.ndarray:
    """Keep points with ``range_min < xyz < range_max`` (OpenCOOD ``mask_points_by_range``, x/y/z)."""
    r = lidar_range
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    m = (x > r[0]) & (x < r[3]) & (y > r[1]) & (y < r[4]) & (z > r[2]) & (z < r[5])
    return np.compress(m, points, axis=0)  # == points[m], several times faster


def mask_ego_points(points: np.ndarray) -> np.ndarray:
    """Drop LiDAR returns on the CAV's own body, |x| <= 1.95 m and |y| <= 1.1 m (OpenCOOD ``mask_ego_points``)."""
    x, y = points[:, 0], points[:, 1]
    m = (x >= -1.95) & (x <= 1.95) & (y >= -1.1) & (y <= 1.1)
    return np.compress(~m, points, axis=0)  # == points[~m]
