"""Minimal LiDAR .pcd read / write for the converter (OPV2V layout: FIELDS x y z rgb, HOST_FACTS §4)."""
from __future__ import annotations

import io

import numpy as np

from opencood_radar.utils.atomic import atomic_write_bytes


from opencood_radar.errors import CorruptFrameError  # noqa: F401  (re-exported: old import path)


def decode_rgb_intensity(rgb: np.ndarray) -> np.ndarray:
    """PCL packed colour (float32 view of uint32 0x00RRGGBB) -> intensity R / 255."""
    u = np.ascontiguousarray(rgb, dtype=np.float32).view(np.uint32)
    return ((u >> 16) & 0xFF).astype(np.float32) / 255.0


def encode_rgb_intensity(intensity: np.ndarray) -> np.ndarray:
    """intensity in [0, 1] -> float32 view of uint32(round(255 i)) << 16 (R channel only, G = B = 0)."""
    r = np.round(np.clip(np.asarray(intensity, dtype=np.float64), 0, 1) * 255.0).astype(np.uint32)
    return (r << 16).view(np.float32)


def read_points(path: str) -> np.ndarray:
    """.pcd -> float32 (N, 4) [x, y, z, intensity]; intensity from ``rgb`` or ``intensity`` (else 0)."""
    try:
        from pypcd4 import PointCloud
        pc = PointCloud.from_path(path)
        fields = list(pc.fields)
        missing = [f for f in ("x", "y", "z") if f not in fields]
        if missing:
            raise CorruptFrameError(f"{path}: PCD lacks fields {missing} (has {fields})")
        xyz = pc.numpy(("x", "y", "z")).astype(np.float32)
        if "rgb" in fields:
            inten = decode_rgb_intensity(pc.numpy(("rgb",))[:, 0])
        elif "intensity" in fields:
            inten = pc.numpy(("intensity",))[:, 0].astype(np.float32)
            if inten.size and np.nanmax(inten) > 1.0:
                inten = inten / 255.0
        else:
            inten = np.zeros(len(xyz), np.float32)
    except CorruptFrameError:
        raise
    except Exception as exc:  # pypcd4 raises many kinds of errors on bad headers / truncated data
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        raise CorruptFrameError(f"{path}: cannot read PCD ({type(exc).__name__}: {msg})") from exc
    pts = np.concatenate([xyz, inten[:, None]], axis=1)
    bad = ~np.all(np.isfinite(pts), axis=1)
    if bad.any():   # CARLA/OPV2V scans occasionally carry NaN rows: drop them rather than fail the frame
        pts = pts[~bad]
    return pts


def points_to_pcd_bytes(points: np.ndarray) -> bytes:
    """(N, 4) [x, y, z, intensity] -> binary PCD bytes with FIELDS x y z rgb (float32)."""
    from pypcd4 import PointCloud
    p = np.asarray(points, dtype=np.float32).reshape(-1, 4)
    arr = np.stack([p[:, 0], p[:, 1], p[:, 2], encode_rgb_intensity(p[:, 3])], axis=1).astype(np.float32)
    pc = PointCloud.from_points(arr, ("x", "y", "z", "rgb"), (np.float32,) * 4)
    buf = io.BytesIO()
    pc.save(buf)
    return buf.getvalue()


def write_points(path: str, points: np.ndarray) -> None:
    """Atomically write a binary PCD (x y z rgb)."""
    atomic_write_bytes(path, points_to_pcd_bytes(points))
