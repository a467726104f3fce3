"""LiDAR readers by file extension: ``.pcd`` (OPV2V / V2X-R), ``.ply`` (Adver-City), ``.npy``, ``.bin`` (KITTI).

Every reader returns float32 (N, 4) ``[x, y, z, intensity]`` in the sensor's LiDAR frame; rows with NaN/Inf
are dropped and counted in :class:`~opencood_radar.data.io.issues.DataIssues` (``lidar_nonfinite_rows``).
The PCD and PLY decoding itself lives in :mod:`opencood_radar.data.io.pcd` and :mod:`opencood_radar.data.io.ply`.
"""
from __future__ import annotations

import os
from typing import Optional

import numpy as np

from opencood_radar.data.io import pcd as _pcd
from opencood_radar.data.io.files import require_regular
from opencood_radar.data.io.issues import DataIssues, drop_nonfinite
from opencood_radar.data.io.npy import read_npy_points
from opencood_radar.data.io.ply import read_lidar_ply as _read_ply_points
from opencood_radar.errors import CorruptFileError, DataError


def read_lidar_pcd(path: str, issues: Optional[DataIssues] = None) -> np.ndarray:
    """OPV2V LiDAR ``.pcd`` -> float32 (N, 4) ``[x, y, z, intensity]`` in the LiDAR frame.

    Intensity comes from an ``intensity`` field if present, else from the red channel of PCL's packed
    ``rgb`` (R = round(255 i)), else 0. ascii, binary and binary_compressed PCDs are accepted; a file with
    fewer points than its header's ``POINTS`` is a CorruptFileError.
    """
    return drop_nonfinite(_pcd.read_lidar_points(path), path, issues, "lidar_nonfinite_rows")


def read_lidar_ply(path: str, issues: Optional[DataIssues] = None) -> np.ndarray:
    """Adver-City LiDAR ``.ply`` (ascii / binary) -> float32 (N, 4) ``[x, y, z, intensity]`` (see
    :mod:`opencood_radar.data.io.ply`); NaN rows dropped and counted."""
    return drop_nonfinite(_read_ply_points(path), path, issues, "lidar_nonfinite_rows")


def read_lidar_npy(path: str, issues: Optional[DataIssues] = None) -> np.ndarray:
    """LiDAR ``.npy`` float (N, 4) ``[x, y, z, intensity]``."""
    pts = read_npy_points(path, 4, "a numeric N x 4 [x, y, z, intensity] LiDAR array")
    return drop_nonfinite(pts, path, issues, "lidar_nonfinite_rows")


def read_lidar_bin(path: str, issues: Optional[DataIssues] = None) -> np.ndarray:
    """KITTI-style LiDAR ``.bin``: raw float32 records ``[x, y, z, intensity]`` (16 bytes per point)."""
    size = require_regular(path, "point cloud file").st_size
    if size % 16:
        raise CorruptFileError(f"{path}: .bin LiDAR size {size} bytes is not a multiple of 16 (float32 x y z "
                               f"intensity per point): truncated or another layout")
    pts = np.fromfile(path, dtype="<f4").reshape(-1, 4).astype(np.float32)
    return drop_nonfinite(pts, path, issues, "lidar_nonfinite_rows")


#: LiDAR readers by file extension (:func:`read_lidar`)
LIDAR_READERS = {".pcd": read_lidar_pcd, ".ply": read_lidar_ply, ".npy": read_lidar_npy, ".bin": read_lidar_bin}


def read_lidar(path: str, issues: Optional[DataIssues] = None) -> np.ndarray:
    """Any LiDAR file -> float32 (N, 4) ``[x, y, z, intensity]``, by extension (:data:`LIDAR_READERS`)."""
    ext = os.path.splitext(path)[1].lower()
    reader = LIDAR_READERS.get(ext)
    if reader is None:
        raise DataError(f"{path}: unknown LiDAR file type {ext!r}; expected one of {sorted(LIDAR_READERS)}")
    return reader(path, issues)



def read_lidar_file(path: str, issues: Optional[DataIssues] = None) -> np.ndarray:
    """(N, 4) ``x, y, z, intensity`` float32 of a LiDAR file, by extension: ``.pcd`` (OPV2V) or any other
    type :func:`read_lidar` knows (Adver-City's ``.ply``), as a contiguous array."""
    if path.endswith(".pcd"):
        return read_lidar_pcd(path, issues)
    return np.ascontiguousarray(np.asarray(read_lidar(path, issues), np.float32)[:, :4])
