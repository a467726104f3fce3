"""Pose <-> 4x4 matrix conversions with OpenCOOD/CARLA semantics.

A pose is ``[x, y, z, roll, yaw, pitch]`` (metres, degrees) in the world frame, as in OPV2V's
``lidar_pose``. ``x_to_world`` builds the sensor->world matrix with CARLA's rotation formulas
(the same formulas OpenCOOD uses), ``x1_to_x2 = inv(T_x2) @ T_x1``.
"""
from __future__ import annotations

import numpy as np


def x_to_world(pose) -> np.ndarray:
    """4x4 transform from the frame at ``pose`` ([x, y, z, roll, yaw, pitch], m/deg) to the world."""
    x, y, z, roll, yaw, pitch = [float(v) for v in pose]
    c_y, s_y = np.cos(np.radians(yaw)), np.sin(np.radians(yaw))
    c_r, s_r = np.cos(np.radians(roll)), np.sin(np.radians(roll))
    c_p, s_p = np.cos(np.radians(pitch)), np.sin(np.radians(pitch))
    m = np.identity(4)
    m[0, 3], m[1, 3], m[2, 3] = x, y, z
    m[0, 0] = c_p * c_y
    m[0, 1] = c_y * s_p * s_r - s_y * c_r
    m[0, 2] = -c_y * s_p * c_r - s_y * s_r
    m[1, 0] = s_y * c_p
    m[1, 1] = s_y * s_p * s_r + c_y * c_r
    m[1, 2] = -s_y * s_p * c_r + c_y * s_r
    m[2, 0] = s_p
    m[2, 1] = -c_p * s_r
    m[2, 2] = c_p * c_r
    return m


def x_to_world_many(poses) -> np.ndarray:
    """(N, 4, 4) transforms of :func:`x_to_world` for (N, 6) poses, the same formulas on arrays."""
    p = np.asarray(poses, dtype=np.float64).reshape(-1, 6)
    yaw, roll, pitch = np.radians(p[:, 4]), np.radians(p[:, 3]), np.radians(p[:, 5])
    c_y, s_y, c_r, s_r, c_p, s_p = np.cos(yaw), np.sin(yaw), np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    m = np.zeros((p.shape[0], 4, 4))
    m[:, 3, 3] = 1.0
    m[:, 0, 3], m[:, 1, 3], m[:, 2, 3] = p[:, 0], p[:, 1], p[:, 2]
    m[:, 0, 0] = c_p * c_y
    m[:, 0, 1] = c_y * s_p * s_r - s_y * c_r
    m[:, 0, 2] = -c_y * s_p * c_r - s_y * s_r
    m[:, 1, 0] = s_y * c_p
    m[:, 1, 1] = s_y * s_p * s_r + c_y * c_r
    m[:, 1, 2] = -s_y * s_p * c_r + c_y * s_r
    m[:, 2, 0] = s_p
    m[:, 2, 1] = -c_p * s_r
    m[:, 2, 2] = c_p * c_r
    return m


def x1_to_x2(pose1, pose2) -> np.ndarray:
    """4x4 transform taking points in frame ``pose1`` into frame ``pose2``: ``inv(T2) @ T1``."""
    return np.linalg.inv(x_to_world(pose2)) @ x_to_world(pose1)


def transform_points(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Apply 4x4 ``T`` to the first three columns of ``points`` (N x C); other columns are kept."""
    out = np.array(points, dtype=np.float64 if points.dtype == np.float64 else np.float32, copy=True)
    if out.shape[0] == 0:
        return out
    xyz1 = np.concatenate([out[:, :3].astype(np.float64), np.ones((out.shape[0], 1))], axis=1)
    out[:, :3] = (xyz1 @ T.T)[:, :3]
    return out


def rotate_vectors(vectors: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Rotate 3-vectors (N x 3, e.g. velocities) by the rotation part of 4x4 ``T`` (no translation)."""
    return np.asarray(vectors) @ np.asarray(T)[:3, :3].T
