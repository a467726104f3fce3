"""LiDAR .pcd read / write for the weather converter: thin aliases of :mod:`opencood_radar.data.io.pcd`.

OPV2V layout ``FIELDS x y z rgb`` (intensity in the red channel of the packed colour). The converter's
own policy, kept here: an ``intensity`` field above 1 is taken as 0..255 and scaled to [0, 1] (the weather
models need intensity in [0, 1]); NaN/Inf rows are dropped; an unreadable, truncated or inconsistent file
(fewer points than its header's ``POINTS``, ...) is a :class:`CorruptFrameError` naming it, so a damaged
scan is never rewritten as a well-formed one.
"""
from __future__ import annotations

import numpy as np

from opencood_radar.data.io import pcd as _pcd
from opencood_radar.errors import CorruptFileError, CorruptFrameError
from opencood_radar.utils.atomic import atomic_write_bytes

#: PCL packed colour <-> intensity (the same functions the dataset uses)
decode_rgb_intensity = _pcd.decode_rgb_intensity
encode_rgb_intensity = _pcd.encode_rgb_intensity


def read_points(path: str) -> np.ndarray:
    """.pcd -> float32 (N, 4) [x, y, z, intensity]; intensity from ``intensity`` (0..255 scaled) or ``rgb``."""
    try:
        names, cols = _pcd.read_pcd(path)
        pts = _pcd.lidar_points(path, names, cols)
    except (CorruptFileError, FileNotFoundError) as exc:
        raise CorruptFrameError(str(exc)) from exc
    if "intensity" in cols and pts.shape[0] and np.nanmax(pts[:, 3]) > 1.0:
        pts[:, 3] /= 255.0
    bad = ~np.all(np.isfinite(pts), axis=1)
    if bad.any():  # CARLA/OPV2V scans occasionally carry NaN rows: drop them rather than fail the frame
        pts = pts[~bad]
    return pts


def points_to_pcd_bytes(points: np.ndarray) -> bytes:
    """(N, 4) [x, y, z, intensity] -> binary PCD bytes with FIELDS x y z rgb (float32)."""
    return _pcd.lidar_pcd_bytes(points, "binary")


def write_points(path: str, points: np.ndarray) -> None:
    """Atomically write a binary PCD (x y z rgb)."""
    atomic_write_bytes(path, points_to_pcd_bytes(points))
