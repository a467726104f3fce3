"""Point-cloud readers for OPV2V-R style folders (LiDAR ``.pcd``, radar ``.npy`` / ``.pcd``).

Every radar reader returns a :class:`RadarScan`: ``points`` float32 (N, 4) ``[x, y, z, v_rel]`` in the
CAV's LiDAR frame (metres, m/s) and ``origins`` float32 (N, 3), the position of the radar that measured
each point, also in the LiDAR frame, so that Eq. (1) uses the line-of-sight unit vector of the right
sensor. Readers are registered in :data:`opencood_radar.registry.RADAR_READERS` and chosen by the hypes
key ``radar.format``.

Error policy (see docs/data.md):
- a missing radar file -> :class:`MissingRadar` (the dataset turns it into "no radar for this CAV in this
  frame", warns once and counts it);
- an empty file -> zero points (not an error);
- rows with NaN/Inf -> dropped and counted in :class:`DataIssues`;
- an unreadable or malformed file -> :class:`CorruptFileError` naming the path and what was expected.
"""
from __future__ import annotations

import glob
import os
import re
import warnings
from dataclasses import dataclass, field
from typing import Dict, List, Optional

import numpy as np

from opencood_radar.registry import RADAR_READERS


from opencood_radar.errors import CorruptFileError, MissingRadar  # noqa: F401  (re-exported)


@dataclass
class DataIssues:
    """Counters of tolerated data problems (warned once per kind, counted always)."""

    counts: Dict[str, int] = field(default_factory=dict)
    _warned: set = field(default_factory=set)

    def add(self, kind: str, n: int = 1, message: Optional[str] = None) -> None:
        if n <= 0:
            return
        self.counts[kind] = self.counts.get(kind, 0) + int(n)
        if kind not in self._warned:
            self._warned.add(kind)
            warnings.warn(f"[opencood_radar.data] {message or kind} (further cases of {kind!r} are counted silently)",
                          stacklevel=3)

    def get(self, kind: str) -> int:
        return self.counts.get(kind, 0)


@dataclass
class RadarScan:
    """Radar returns of one CAV at one timestamp, in that CAV's LiDAR frame."""

    points: np.ndarray  # (N, 4) float32 [x, y, z, v_rel]
    origins: np.ndarray  # (N, 3) float32 sensor origin per point

    @staticmethod
    def empty() -> "RadarScan":
        return RadarScan(np.zeros((0, 4), np.float32), np.zeros((0, 3), np.float32))

    def __len__(self) -> int:
        return int(self.points.shape[0])


def drop_nonfinite(arr: np.ndarray, path: str, issues: Optional[DataIssues], kind: str) -> np.ndarray:
    """Drop rows with NaN/Inf, counting them under ``kind``."""
    if arr.shape[0] == 0:
        return arr
    fin = np.isfinite(arr)
    if fin.all():  # common case, one cheap reduction
        return arr
    good = fin[:, 0].copy()
    for j in range(1, fin.shape[1]):  # per column: much faster than fin.all(axis=1) on (N, 4)
        good &= fin[:, j]
    n_bad = int((~good).sum())
    if n_bad:
        if issues is not None:
            issues.add(kind, n_bad, f"{path}: dropped {n_bad} rows with NaN/Inf")
        arr = arr[good]
    return arr


# ---------------------------------------------------------------------------------------------
# PCD
# ---------------------------------------------------------------------------------------------
def _read_pcd_struct(path: str):
    """Read a PCD (ascii / binary / binary_compressed) with pypcd4 -> (field names, dict name -> array)."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: point cloud file not found")
    if os.path.getsize(path) == 0:
        raise CorruptFileError(f"{path}: empty file, expected a PCD header")
    try:
        from pypcd4 import PointCloud

        pc = PointCloud.from_path(path)
        names = list(pc.fields)
        data = pc.pc_data if hasattr(pc, "pc_data") else None
        cols = {}
        if data is not None and getattr(data, "dtype", None) is not None and data.dtype.names:
            for n in names:
                cols[n] = np.asarray(data[n])
        else:
            arr = pc.numpy()
            for i, n in enumerate(names):
                cols[n] = arr[:, i]
    except (FileNotFoundError, CorruptFileError):
        raise
    except Exception as exc:  # pypcd4 raises a variety of errors on bad headers / truncated data
        raise CorruptFileError(f"{path}: cannot parse PCD file ({type(exc).__name__}: {exc})") from exc
    return names, cols


def decode_pcl_rgb_intensity(rgb: np.ndarray) -> np.ndarray:
    """PCL packed colour (uint32 0x00RRGGBB viewed as float32) -> intensity R/255 (HOST_FACTS §4)."""
    rgb = np.ascontiguousarray(rgb)
    if rgb.dtype == np.float32:
        u = rgb.view(np.uint32)
    elif rgb.dtype in (np.uint32, np.int32):
        u = rgb.astype(np.uint32)
    else:
        u = rgb.astype(np.float32).view(np.uint32)
    return ((u >> 16) & 0xFF).astype(np.float32) / 255.0


def read_lidar_pcd(path: str, issues: Optional[DataIssues] = None) -> np.ndarray:
    """OPV2V LiDAR ``.pcd`` -> float32 (N, 4) ``[x, y, z, intensity]`` in the LiDAR frame.

    Intensity comes from an ``intensity`` field if present, else from the red channel of PCL's packed
    ``rgb`` (R = round(255 i), HOST_FACTS §4), else 0. ascii and binary PCDs are accepted (pypcd4).
    """
    names, cols = _read_pcd_struct(path)
    for k in ("x", "y", "z"):
        if k not in cols:
            raise CorruptFileError(f"{path}: PCD field {k!r} missing; expected fields x y z (+ rgb or intensity), got {names}")
    n = len(cols["x"])
    if "intensity" in cols:
        inten = np.asarray(cols["intensity"], np.float32)
    elif "rgb" in cols:
        inten = decode_pcl_rgb_intensity(cols["rgb"])
    else:
        inten = np.zeros(n, np.float32)
    pts = np.stack([np.asarray(cols["x"], np.float32), np.asarray(cols["y"], np.float32),
                    np.asarray(cols["z"], np.float32), inten.reshape(n)], axis=1)
    return drop_nonfinite(pts, path, issues, "lidar_nonfinite_rows")


# ---------------------------------------------------------------------------------------------
# Radar readers
# ---------------------------------------------------------------------------------------------
def _load_npy(path: str) -> np.ndarray:
    try:
        arr = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise CorruptFileError(f"{path}: cannot read .npy radar file ({type(exc).__name__}: {exc}); "
                               f"expected a float array N x 4 [x, y, z, v_rel]") from exc
    arr = np.asarray(arr)
    if arr.size == 0:
        return np.zeros((0, 4), np.float32)
    if arr.ndim != 2 or arr.shape[1] < 4 or not np.issubdtype(arr.dtype, np.number):
        raise CorruptFileError(f"{path}: radar array has shape {arr.shape} dtype {arr.dtype}; "
                               f"expected a numeric N x 4 [x, y, z, v_rel] array")
    return arr[:, :4].astype(np.float32)


def _extrinsic(frame_yaml: dict, key: str, where: str) -> Optional[np.ndarray]:
    sec = frame_yaml.get(key) if isinstance(frame_yaml, dict) else None
    if not isinstance(sec, dict) or "extrinsic" not in sec:
        return None
    T = np.asarray(sec["extrinsic"], dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise CorruptFileError(f"{where}: {key}.extrinsic: expected a finite 4x4 matrix, got shape {T.shape}")
    return T


class RadarReader:
    """Base class: ``reader(cav_dir, ts, frame_yaml, issues) -> RadarScan``."""

    def __init__(self, points_frame: str = "lidar", velocity_field: Optional[str] = None,
                 num_sensors: Optional[int] = None):
        if points_frame not in ("lidar", "sensor"):
            raise ValueError(f"radar.points_frame: expected 'lidar' or 'sensor', got {points_frame!r}")
        self.points_frame = points_frame
        self.velocity_field = velocity_field
        self.num_sensors = num_sensors

    def exists(self, cav_dir: str, ts: str) -> bool:
        raise NotImplementedError

    def __call__(self, cav_dir: str, ts: str, frame_yaml: dict, issues: Optional[DataIssues] = None) -> RadarScan:
        raise NotImplementedError


def _to_lidar(pts: np.ndarray, T: Optional[np.ndarray], points_frame: str, path: str, key: str):
    """Move sensor-frame points into the LiDAR frame if needed; return (points, origin 3-vector)."""
    origin = np.zeros(3, np.float64) if T is None else T[:3, 3].copy()
    if points_frame == "sensor":
        if T is None:
            raise CorruptFileError(f"{path}: radar.points_frame is 'sensor' but the frame yaml has no {key}.extrinsic "
                                   f"(4x4 radar -> LiDAR) to move the points into the LiDAR frame")
        if pts.shape[0]:
            xyz = pts[:, :3].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
            pts = pts.copy()
            pts[:, :3] = xyz.astype(np.float32)
    return pts, origin


@RADAR_READERS.register("npy_multi")
class NpyMultiRadarReader(RadarReader):
    """OPV2V-R / Adver-City-R: one ``<ts>_radar{i}.npy`` per radar, float N x 4 ``[x, y, z, v_rel]``.

    ``points_frame='lidar'``: points already in the LiDAR frame; ``'sensor'``: in radar i's frame, moved
    with ``radar{i}.extrinsic`` (radar -> LiDAR) from the frame yaml. The origin of radar i is the
    translation of that extrinsic (LiDAR origin when the yaml lacks it).
    """

    _pat = re.compile(r"_radar(\d+)\.npy$")

    def files(self, cav_dir: str, ts: str) -> List[tuple]:
        out = []
        for p in glob.glob(os.path.join(glob.escape(cav_dir), f"{ts}_radar*.npy")):
            m = self._pat.search(os.path.basename(p))
            if m and os.path.basename(p) == f"{ts}_radar{m.group(1)}.npy":
                out.append((int(m.group(1)), p))
        out.sort()
        if self.num_sensors is not None:
            out = [(i, p) for i, p in out if i < self.num_sensors]
        return out

    def exists(self, cav_dir: str, ts: str) -> bool:
        return len(self.files(cav_dir, ts)) > 0

    def __call__(self, cav_dir, ts, frame_yaml, issues=None) -> RadarScan:
        files = self.files(cav_dir, ts)
        if not files:
            raise MissingRadar(f"{cav_dir}: no radar file {ts}_radar*.npy")
        pts_all, org_all = [], []
        for i, path in files:
            pts = _load_npy(path)
            pts = drop_nonfinite(pts, path, issues, "radar_nonfinite_rows")
            T = _extrinsic(frame_yaml, f"radar{i}", os.path.join(cav_dir, f"{ts}.yaml"))
            pts, origin = _to_lidar(pts, T, self.points_frame, path, f"radar{i}")
            pts_all.append(pts)
            org_all.append(np.broadcast_to(origin.astype(np.float32), (pts.shape[0], 3)))
        return RadarScan(np.concatenate(pts_all, 0).astype(np.float32),
                         np.ascontiguousarray(np.concatenate(org_all, 0), dtype=np.float32))


@RADAR_READERS.register("pcd")
class PcdRadarReader(RadarReader):
    """V2X-R style: one ``<ts>_radar.pcd`` per agent, ``x y z`` + velocity.

    The velocity is the field named by ``radar.velocity_field`` if given, else the 4th field of the file.
    ``points_frame='sensor'`` uses ``radar.extrinsic`` (or ``radar0.extrinsic``) of the frame yaml.
    """

    def path(self, cav_dir: str, ts: str) -> str:
        return os.path.join(cav_dir, f"{ts}_radar.pcd")

    def exists(self, cav_dir: str, ts: str) -> bool:
        return os.path.isfile(self.path(cav_dir, ts))

    def __call__(self, cav_dir, ts, frame_yaml, issues=None) -> RadarScan:
        path = self.path(cav_dir, ts)
        if not os.path.isfile(path):
            raise MissingRadar(f"{path}: radar file not found")
        names, cols = _read_pcd_struct(path)
        for k in ("x", "y", "z"):
            if k not in cols:
                raise CorruptFileError(f"{path}: PCD field {k!r} missing; expected x y z + a velocity field, got {names}")
        if self.velocity_field is not None:
            if self.velocity_field not in cols:
                raise CorruptFileError(f"{path}: radar.velocity_field {self.velocity_field!r} not in the PCD fields {names}")
            vel = cols[self.velocity_field]
        else:
            extra = [n for n in names if n not in ("x", "y", "z")]
            if not extra:
                raise CorruptFileError(f"{path}: PCD has only x y z; expected a 4th (velocity) field "
                                       f"or set radar.velocity_field")
            vel = cols[extra[0]]
        n = len(cols["x"])
        pts = np.stack([np.asarray(cols["x"], np.float32), np.asarray(cols["y"], np.float32),
                        np.asarray(cols["z"], np.float32), np.asarray(vel, np.float32).reshape(n)], axis=1)
        pts = drop_nonfinite(pts, path, issues, "radar_nonfinite_rows")
        where = os.path.join(cav_dir, f"{ts}.yaml")
        key = "radar" if isinstance(frame_yaml, dict) and isinstance(frame_yaml.get("radar"), dict) else "radar0"
        T = _extrinsic(frame_yaml, key, where)
        pts, origin = _to_lidar(pts, T, self.points_frame, path, key)
        return RadarScan(pts.astype(np.float32),
                         np.ascontiguousarray(np.broadcast_to(origin.astype(np.float32), (pts.shape[0], 3))))


def build_radar_reader(fmt: str, points_frame: str = "lidar", velocity_field: Optional[str] = None,
                       num_sensors: Optional[int] = None) -> RadarReader:
    """``RADAR_READERS[fmt](...)``; an unknown ``radar.format`` lists the known ones."""
    cls = RADAR_READERS.get(fmt, "radar.format")
    return cls(points_frame=points_frame, velocity_field=velocity_field, num_sensors=num_sensors)


def write_lidar_pcd(path: str, points: np.ndarray, encoding: str = "binary") -> None:
    """Write (N, 4) ``[x, y, z, intensity]`` as ``FIELDS x y z rgb`` (HOST_FACTS §4), atomically (test helper)."""
    from pypcd4 import Encoding, PointCloud

    from opencood_radar.utils.atomic import atomic_path

    pts = np.asarray(points, np.float32).reshape(-1, 4)
    rgb = (np.round(np.clip(pts[:, 3], 0, 1) * 255).astype(np.uint32) << 16).view(np.float32)
    pc = PointCloud.from_points([pts[:, 0], pts[:, 1], pts[:, 2], rgb], ("x", "y", "z", "rgb"),
                                (np.float32,) * 4)
    if encoding not in ("binary", "ascii"):
        raise ValueError(f"write_lidar_pcd: encoding must be 'binary' or 'ascii', got {encoding!r}")
    with atomic_path(path) as tmp:
        if encoding == "binary":
            with open(tmp, "wb") as fh:
                pc.save(fh, encoding=Encoding.BINARY)
        else:  # pypcd4's ascii writer uses fixed-point and loses the packed rgb floats; write %.9g
            n = pts.shape[0]
            head = ("# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\n"
                    f"TYPE F F F F\nCOUNT 1 1 1 1\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA ascii\n")
            body = "".join(f"{a:.9g} {b:.9g} {c:.9g} {d:.9g}\n" for a, b, c, d in
                           zip(pts[:, 0].tolist(), pts[:, 1].tolist(), pts[:, 2].tolist(), rgb.tolist()))
            with open(tmp, "w") as fh:
                fh.write(head + body)
