"""Point-cloud statistics of a dataset folder, per sensor and per split (``opencood-radar stats``).

For every CAV-frame of every split and every sensor (each radar file ``radar{i}``, all radars of a CAV together
as ``radar`` when there are several, V2X-R's single ``radar``, the ``lidar``):

* points per frame;
* range of the points from the sensor's origin (the translation of its extrinsic; the LiDAR origin when the
  frame yaml has none): median and 90th percentile per frame, and pooled over the split;
* per vehicle of the frame yaml in the sensor's view (box centre within ``+-fov_deg`` of the sensor's axis, the
  x axis of its extrinsic; all around for the LiDAR, for all radars together and for a radar without an
  extrinsic): returns = points inside its box enlarged by ``box_margin`` on every side, by range band of
  the box centre (0-20, 20-40, 40-70, 70-140 m): median returns and the share of vehicles with none (unseen);
* share of the points that lie on a vehicle (inside any enlarged box of the frame yaml).

The frame yaml lists the vehicles the recording sensors saw (OPV2V, V2X-R, Adver-City, our simulator), so "unseen"
is relative to that list. Layouts: a dataset root with split folders (``train``, ``validate``, ``test``, ...),
or one split folder; scenarios as :func:`opencood_radar.data.layout.index_split` finds them (OPV2V-R,
V2X-R, Adver-City-R nested runs); LiDAR ``.pcd`` / ``.ply``; radar ``<ts>_radar{i}.npy`` or ``<ts>_radar.pcd``.
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence

import numpy as np

from opencood_radar.data.io.frame_yaml import read_frame_yaml
from opencood_radar.data.io.lidar import read_lidar
from opencood_radar.data.io.npy import read_npy_points
from opencood_radar.data.io.radar import NpyMultiRadarReader, PcdRadarReader, radar_pose_extrinsic
from opencood_radar.data.layout import index_split
from opencood_radar.errors import DataError
from opencood_radar.utils.transforms import x_to_world

#: range bands (m) of the per-vehicle statistics (the bands of the paper-scale issue table)
RANGE_BANDS = ((0.0, 20.0), (20.0, 40.0), (40.0, 70.0), (70.0, 140.0))
#: half width (deg) of a radar's view for the per-vehicle statistics (V2X-R's front radar spans about +-55 deg)
DEFAULT_FOV_DEG = 55.0
#: m added to every side of a ground-truth box when counting the points on it
DEFAULT_BOX_MARGIN = 0.5
RADAR_FORMATS = ("auto", "npy_multi", "pcd")
_SPLIT_NAME = re.compile(r"^(train|training|val|valid|validate|validation|test|testing)([_-].*)?$")
_HIST_STEP = 0.05  # m, bins of the pooled range histogram
_HIST_MAX = 1000.0


@dataclass
class SensorFrame:
    """One sensor's points of one CAV-frame in the LiDAR frame, its origin and its axis (None: all around)."""

    name: str
    xyz: np.ndarray
    origin: np.ndarray
    axis: Optional[np.ndarray]


def _matrix(meta: dict, key: str) -> Optional[np.ndarray]:
    sec = meta.get(key)
    if not isinstance(sec, dict) or "extrinsic" not in sec:
        return None
    T = np.asarray(sec["extrinsic"], np.float64)
    return T if T.shape == (4, 4) and np.isfinite(T).all() else None


def _sensor(name: str, xyz: np.ndarray, T: Optional[np.ndarray], points_frame: str, axis_default=None):
    xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
    if T is None:
        return SensorFrame(name, xyz, np.zeros(3), axis_default)
    if points_frame == "sensor":
        xyz = xyz @ T[:3, :3].T + T[:3, 3]
    return SensorFrame(name, xyz, T[:3, 3].copy(), T[:3, 0].copy())


def radar_format_of(cav_dir: str, ts: str) -> Optional[str]:
    """'pcd' (``<ts>_radar.pcd``), 'npy_multi' (``<ts>_radar{i}.npy``) or None (no radar file)."""
    if os.path.isfile(os.path.join(cav_dir, f"{ts}_radar.pcd")):
        return "pcd"
    return "npy_multi" if NpyMultiRadarReader().exists(cav_dir, ts) else None


def radar_sensors(cav_dir: str, ts: str, meta: dict, fmt: str = "auto", points_frame: str = "lidar") -> List[SensorFrame]:
    """The radar sensors of one CAV-frame (empty without a radar file)."""
    fmt = radar_format_of(cav_dir, ts) if fmt == "auto" else fmt
    if fmt == "pcd":
        reader = PcdRadarReader(points_frame="lidar", max_abs_doppler=None)
        if not reader.exists(cav_dir, ts):
            return []
        scan = reader(cav_dir, ts, meta)
        T = _matrix(meta, "radar") if isinstance(meta.get("radar"), dict) else _matrix(meta, "radar0")
        if T is None:
            T = radar_pose_extrinsic(meta, os.path.join(cav_dir, f"{ts}.yaml"))
        # V2X-R's single radar looks forward: without a pose its axis is the LiDAR's x axis
        return [_sensor("radar", scan.points[:, :3], T, points_frame, np.array([1.0, 0.0, 0.0]))]
    if fmt != "npy_multi":
        return []
    out = []
    for i, path in NpyMultiRadarReader().files(cav_dir, ts):
        pts = read_npy_points(path, 4, "a float array N x 4 [x, y, z, v_rel]")
        pts = pts[np.isfinite(pts).all(axis=1)]
        out.append(_sensor(f"radar{i}", pts[:, :3], _matrix(meta, f"radar{i}"), points_frame))
    if len(out) > 1:
        out.append(SensorFrame("radar", np.concatenate([s.xyz for s in out]), np.zeros(3), None))
    return out


def vehicle_boxes(meta: dict, lidar_pose=None) -> List[tuple]:
    """Vehicles of a frame yaml as ``(T_box_to_lidar (4, 4), half_extent (3,))`` (OPV2V semantics: box pose
    ``[location + center, angle]`` in the world, ``extent`` half sizes)."""
    pose = meta.get("lidar_pose") if lidar_pose is None else lidar_pose
    T_l = np.linalg.inv(x_to_world(list(pose)))
    out = []
    for obj in (meta.get("vehicles") or {}).values():
        loc, cen = np.asarray(obj["location"], np.float64), np.asarray(obj["center"], np.float64)
        ang = np.asarray(obj["angle"], np.float64)
        p = [loc[0] + cen[0], loc[1] + cen[1], loc[2] + cen[2], ang[0], ang[1], ang[2]]
        out.append((T_l @ x_to_world(p), np.abs(np.asarray(obj["extent"], np.float64))))
    return out


def box_point_masks(xyz: np.ndarray, boxes: Sequence[tuple], margin: float) -> np.ndarray:
    """(M, N) bool: point n inside box m enlarged by ``margin`` (m) on every side."""
    out = np.zeros((len(boxes), xyz.shape[0]), bool)
    for m, (T, half) in enumerate(boxes):
        local = (xyz - T[:3, 3]) @ T[:3, :3]
        out[m] = np.all(np.abs(local) <= half + margin, axis=1)
    return out


def frame_counts(sensor: SensorFrame, boxes: Sequence[tuple], fov_deg: float, margin: float) -> dict:
    """Statistics of one sensor in one CAV-frame: ``n``, ``ranges`` (N,), ``on_vehicles`` (points inside any
    enlarged box) and ``vehicles`` [(centre distance, returns)] of the vehicles in the sensor's view."""
    xyz = sensor.xyz
    ranges = np.linalg.norm(xyz - sensor.origin, axis=1)
    inside = box_point_masks(xyz, boxes, margin)
    vehicles = []
    for m, (T, _) in enumerate(boxes):
        rel = T[:3, 3] - sensor.origin
        dist = float(np.hypot(rel[0], rel[1]))
        if sensor.axis is not None:
            az = np.degrees(np.arctan2(rel[1], rel[0]) - np.arctan2(sensor.axis[1], sensor.axis[0]))
            if abs((az + 180.0) % 360.0 - 180.0) > fov_deg:
                continue
        vehicles.append((dist, int(inside[m].sum())))
    return {"n": int(xyz.shape[0]), "ranges": ranges, "on_vehicles": int(inside.any(axis=0).sum()),
            "vehicles": vehicles}


class _Accumulator:
    """Per (split, sensor): per-frame figures, a pooled range histogram and per-band vehicle returns."""

    def __init__(self):
        self.n, self.med, self.p90, self.share = [], [], [], []
        self.hist = np.zeros(int(_HIST_MAX / _HIST_STEP) + 1, np.int64)
        self.on = 0
        self.bands = [[] for _ in RANGE_BANDS]

    def add(self, c: dict) -> None:
        self.n.append(c["n"])
        self.on += c["on_vehicles"]
        if c["n"]:
            self.med.append(float(np.median(c["ranges"])))
            self.p90.append(float(np.percentile(c["ranges"], 90)))
            self.share.append(c["on_vehicles"] / c["n"])
            b = np.minimum((c["ranges"] / _HIST_STEP).astype(np.int64), self.hist.size - 1)
            self.hist += np.bincount(b, minlength=self.hist.size)
        for dist, k in c["vehicles"]:
            for j, (lo, hi) in enumerate(RANGE_BANDS):
                if lo <= dist < hi:
                    self.bands[j].append(k)

    def _pooled(self, q: float) -> Optional[float]:
        tot = int(self.hist.sum())
        if not tot:
            return None
        i = int(np.searchsorted(np.cumsum(self.hist), q * tot))
        return round((i + 0.5) * _HIST_STEP, 2)

    def result(self) -> dict:
        def spread(v):
            return {"mean": _r(np.mean(v)), "min": _r(np.min(v)), "max": _r(np.max(v))} if v else None

        bands = {}
        for (lo, hi), ret in zip(RANGE_BANDS, self.bands):
            ret = np.asarray(ret)
            bands[f"{lo:g}-{hi:g}"] = {
                "vehicles": int(ret.size), "median_returns": _r(np.median(ret)) if ret.size else None,
                "unseen": _r((ret == 0).mean(), 4) if ret.size else None}
        total = int(np.sum(self.n))
        return {"frames": len(self.n), "points_per_frame": spread(self.n),
                "range_median": dict(pooled=self._pooled(0.5), frames=spread(self.med)),
                "range_p90": dict(pooled=self._pooled(0.9), frames=spread(self.p90)),
                "on_vehicles": dict(pooled=_r(self.on / total, 4) if total else None, frames=spread(self.share)),
                "bands": bands}


def _r(x, nd: int = 2):
    return None if x is None else round(float(x), nd)


def find_splits(data_dir: str, splits: Optional[Sequence[str]] = None) -> Dict[str, str]:
    """``{split name: folder}``: the named ``splits``, else the sub-folders named like a split (train, validate,
    val, test, ...), else ``data_dir`` itself as one split."""
    if not os.path.isdir(data_dir):
        raise DataError(f"{data_dir}: dataset folder not found")
    if splits:
        out = {s: os.path.join(data_dir, s) for s in splits}
        missing = [p for p in out.values() if not os.path.isdir(p)]
        if missing:
            raise DataError(f"split folder(s) not found: {missing}")
        return out
    found = {d: os.path.join(data_dir, d) for d in sorted(os.listdir(data_dir))
             if _SPLIT_NAME.match(d) and os.path.isdir(os.path.join(data_dir, d))}
    return found or {os.path.basename(os.path.normpath(data_dir)): data_dir}


def dataset_stats(data_dir: str, splits: Optional[Sequence[str]] = None, radar_format: str = "auto",
                  points_frame: str = "lidar", fov_deg: float = DEFAULT_FOV_DEG,
                  box_margin: float = DEFAULT_BOX_MARGIN, max_frames: Optional[int] = None,
                  lidar: bool = True) -> dict:
    """Statistics (module docstring) of every split of ``data_dir``: ``{"data_dir", "settings", "splits":
    {split: {"cav_frames", "sensors": {sensor: {...}}}}}``. ``max_frames`` caps the CAV-frames read per split
    (evenly spaced); ``points_frame`` is where radar points are stored ('lidar' or 'sensor')."""
    if radar_format not in RADAR_FORMATS:
        raise DataError(f"radar_format: expected one of {RADAR_FORMATS}, got {radar_format!r}")
    if points_frame not in ("lidar", "sensor"):
        raise DataError(f"points_frame: expected 'lidar' or 'sensor', got {points_frame!r}")
    out = {"data_dir": os.fspath(data_dir), "settings": {
        "fov_deg": float(fov_deg), "box_margin": float(box_margin), "radar_format": radar_format,
        "points_frame": points_frame, "range_bands": [list(b) for b in RANGE_BANDS]}, "splits": {}}
    for split, sdir in find_splits(data_dir, splits).items():
        items = [(sc, cav, ts) for sc in index_split(sdir) for cav in sc.cavs for ts in sorted(sc.cav_ts[cav])]
        if max_frames and len(items) > max_frames:
            items = [items[int(i)] for i in np.linspace(0, len(items) - 1, int(max_frames))]
        acc: Dict[str, _Accumulator] = {}
        for sc, cav, ts in items:
            cdir = sc.cav_dir(cav)
            meta = read_frame_yaml(os.path.join(cdir, f"{ts}.yaml"))
            boxes = vehicle_boxes(meta)
            sensors = radar_sensors(cdir, ts, meta, radar_format, points_frame)
            if lidar and os.path.isfile(sc.lidar_path(cav, ts)):
                sensors.append(SensorFrame("lidar", read_lidar(sc.lidar_path(cav, ts))[:, :3].astype(np.float64),
                                           np.zeros(3), None))
            for s in sensors:
                acc.setdefault(s.name, _Accumulator()).add(frame_counts(s, boxes, fov_deg, box_margin))
        out["splits"][split] = {"cav_frames": len(items),
                                "sensors": {k: acc[k].result() for k in _sensor_order(acc)}}
    return out


def _sensor_order(names) -> List[str]:
    def key(n):
        m = re.match(r"^radar(\d+)$", n)
        return (0, int(m.group(1)), n) if m else ((1, 0, n) if n == "radar" else (2, 0, n))

    return sorted(names, key=key)


def _cell_spread(d: Optional[dict], fmt: str = "{:.0f}", scale: float = 1.0) -> str:
    if not d:
        return "-"
    return f"{fmt.format(d['mean'] * scale)} ({fmt.format(d['min'] * scale)}-{fmt.format(d['max'] * scale)})"


def format_stats(stats: dict, sensors: Optional[Sequence[str]] = None) -> str:
    """The statistics as one text table per split (rows: statistics; columns: sensors)."""
    lines = []
    for split, rec in stats["splits"].items():
        names = [n for n in rec["sensors"] if not sensors or n in sensors]
        rows = [("points per frame, mean (min-max)", [_cell_spread(rec["sensors"][n]["points_per_frame"]) for n in names])]
        for key, label in (("range_median", "range median m: pooled [frames min-max]"),
                           ("range_p90", "range p90 m: pooled [frames min-max]")):
            cells = []
            for n in names:
                d = rec["sensors"][n][key]
                f = d["frames"]
                cells.append("-" if d["pooled"] is None else f"{d['pooled']:.1f} [{f['min']:.0f}-{f['max']:.0f}]")
            rows.append((label, cells))
        for band in (f"{lo:g}-{hi:g}" for lo, hi in RANGE_BANDS):
            cells = []
            for n in names:
                b = rec["sensors"][n]["bands"][band]
                cells.append("-" if not b["vehicles"] else
                             f"{b['median_returns']:g} ({100 * b['unseen']:.0f}% unseen, n={b['vehicles']})")
            rows.append((f"returns/vehicle {band} m: median", cells))
        cells = []
        for n in names:
            d = rec["sensors"][n]["on_vehicles"]
            f = d["frames"]
            cells.append("-" if d["pooled"] is None else
                         f"{100 * d['pooled']:.1f}% [{100 * f['min']:.0f}-{100 * f['max']:.0f}]")
        rows.append(("points on vehicles: pooled [frames]", cells))
        w0 = max(len(r[0]) for r in rows)
        ws = [max([len(n)] + [len(r[1][j]) for r in rows]) for j, n in enumerate(names)]
        lines.append(f"split {split}: {rec['cav_frames']} CAV-frames ({stats['data_dir']})")
        lines.append("  ".join(["statistic".ljust(w0)] + [n.ljust(w) for n, w in zip(names, ws)]).rstrip())
        for label, cells in rows:
            lines.append("  ".join([label.ljust(w0)] + [c.ljust(w) for c, w in zip(cells, ws)]).rstrip())
        lines.append("")
    s = stats["settings"]
    lines.append(f"vehicles in a radar's view: box centre within +-{s['fov_deg']:g} deg of its axis (LiDAR and all "
                 f"radars together: all around); returns = points inside the box enlarged by {s['box_margin']:g} m")
    return "\n".join(lines)
