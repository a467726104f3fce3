"""Radar readers of every format (registry :data:`opencood_radar.registry.RADAR_READERS`, hypes ``radar.format``).

Every radar reader returns a :class:`RadarScan`: ``points`` float32 (N, 4) laid out as
:data:`opencood_radar.config.radar_schema.RADAR_SCAN_FIELDS` ``[x, y, z, v_rel]`` in the CAV's LiDAR frame (metres,
m/s), ``origins`` float32 (N, 3), the position of the radar that measured each point (LiDAR frame), so that
Eq. (1) uses the line-of-sight unit vector of the right sensor, and ``velocity_encoding``: ``'mps'`` (the
4th value is a relative radial speed, m/s) or ``'flag'`` (it is a 0/1 dynamic flag, e.g. V2X-R: then it
holds exactly 0.0 or 1.0 and there is no speed at all).

Built in: ``npy_multi`` (OPV2V-R / Adver-City-R) and ``pcd`` (V2X-R, packed-colour flag decoding). A new
format is one file holding a :class:`RadarReader` subclass decorated with ``@RADAR_READERS.register("name")``;
a package outside this one makes the YAML import it with ``radar.module: pkg.my_reader`` (as
``fusion_args.fuser.module`` does for fusers), see docs/extending.md.

Error policy (see docs/data.md):
- a missing radar file -> :class:`MissingRadar` (the dataset turns it into "no radar for this CAV in this
  frame", warns once and counts it); one missing sensor of several -> counted (``missing_radar_sensor``);
- an empty file -> zero points (not an error);
- rows with NaN/Inf -> dropped and counted in :class:`DataIssues`; |Doppler| above ``max_abs_doppler``
  (default 100 m/s) -> dropped and counted (``radar_doppler_out_of_bound``);
- an unreadable, truncated or malformed file (wrong width, fewer points than its header) ->
  :class:`CorruptFileError` naming the path and what was expected.
"""
from __future__ import annotations

import os
import re
import warnings
from dataclasses import dataclass
from typing import List, Optional

import numpy as np

from opencood_radar.data.io import pcd as _pcd
from opencood_radar.data.io.issues import DataIssues, drop_nonfinite
from opencood_radar.data.io.npy import read_npy_points
from opencood_radar.config.radar_schema import scan_columns
from opencood_radar.errors import CorruptFileError, DataError, MissingRadar
from opencood_radar.registry import RADAR_READERS
from opencood_radar.utils.transforms import x_to_world

#: values of ``radar.velocity_encoding``
VELOCITY_ENCODINGS = ("auto", "mps", "flag")
#: a flag value >= this is "dynamic" (flags stored through an 8-bit colour channel read as R / 255)
FLAG_THRESHOLD = 0.5
#: default physical bound on |Doppler| (m/s); larger values are dropped and counted
DEFAULT_MAX_ABS_DOPPLER = 100.0
#: radars per CAV in OPV2V-R / Adver-City-R when neither ``radar.num_sensors`` nor the frame yaml says
DEFAULT_NUM_RADARS = 6
#: PCD fields that hold a packed colour (the V2X-R radar stores its flag there)
COLOUR_FIELDS = ("rgb", "rgba")


@dataclass
class RadarScan:
    """Radar returns of one CAV at one timestamp, in that CAV's LiDAR frame.

    ``velocity_encoding == 'flag'``: the ``v_rel`` column holds a 0/1 dynamic flag, not a speed: Eq. (1)
    and Eq. (2) must not be applied, the velocity features are unavailable (zero), and the dynamic mask
    is :meth:`dynamic_flag`.
    """

    points: np.ndarray  # (N, 4) float32 [x, y, z, v_rel] (RADAR_SCAN_FIELDS)
    origins: np.ndarray  # (N, 3) float32 sensor origin per point
    velocity_encoding: str = "mps"

    @staticmethod
    def empty(velocity_encoding: str = "mps") -> "RadarScan":
        return RadarScan(np.zeros((0, scan_columns().dim), np.float32), np.zeros((0, 3), np.float32),
                         velocity_encoding)

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @property
    def velocity_available(self) -> bool:
        """True when the 4th value is a speed (m/s) that Eq. (1) can use."""
        return self.velocity_encoding == "mps"

    def dynamic_flag(self) -> Optional[np.ndarray]:
        """(N,) bool "this return is dynamic" for flag scans; None for speed scans (use Eq. (1) + eps)."""
        if self.velocity_encoding != "flag":
            return None
        return self.points[:, scan_columns()["v_rel"]] >= FLAG_THRESHOLD


# ---------------------------------------------------------------------------------------------
# Radar readers
# ---------------------------------------------------------------------------------------------
def _load_npy(path: str) -> np.ndarray:
    return read_npy_points(path, scan_columns().dim, "a float array N x 4 [x, y, z, v_rel]")


def _extrinsic(frame_yaml: dict, key: str, where: str) -> Optional[np.ndarray]:
    sec = frame_yaml.get(key) if isinstance(frame_yaml, dict) else None
    if not isinstance(sec, dict) or "extrinsic" not in sec:
        return None
    T = np.asarray(sec["extrinsic"], dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise CorruptFileError(f"{where}: {key}.extrinsic: expected a finite 4x4 matrix, got shape {T.shape}")
    return T


def radar_pose_extrinsic(frame_yaml: dict, where: str) -> Optional[np.ndarray]:
    """4x4 radar -> LiDAR transform from the frame yaml's ``radar_pose`` (V2X-R), or None if absent.

    ``radar_pose`` is read like ``lidar_pose``: ``[x, y, z, roll, yaw, pitch]`` (m, deg, world frame); a
    4x4 world matrix is accepted too. Both must be finite; the frame's ``lidar_pose`` is needed to express
    it in the LiDAR frame.
    """
    if not isinstance(frame_yaml, dict) or frame_yaml.get("radar_pose") is None:
        return None
    try:
        rp = np.asarray(frame_yaml["radar_pose"], dtype=np.float64)
    except (TypeError, ValueError):
        raise CorruptFileError(f"{where}: radar_pose: expected 6 numbers [x, y, z, roll, yaw, pitch] or a 4x4 "
                               f"matrix, got {frame_yaml['radar_pose']!r}") from None
    if rp.shape not in ((6,), (4, 4)) or not np.isfinite(rp).all():
        raise CorruptFileError(f"{where}: radar_pose: expected 6 finite numbers [x, y, z, roll, yaw, pitch] or a "
                               f"finite 4x4 matrix, got shape {rp.shape}")
    lp = frame_yaml.get("lidar_pose")
    try:
        lp = np.asarray(lp, dtype=np.float64)
    except (TypeError, ValueError):
        lp = np.zeros(0)
    if lp.shape != (6,) or not np.isfinite(lp).all():
        raise CorruptFileError(f"{where}: radar_pose given but lidar_pose is not 6 finite numbers "
                               f"(needed to place the radar in the LiDAR frame)")
    T_radar = x_to_world(rp.tolist()) if rp.shape == (6,) else rp
    return np.linalg.inv(x_to_world(lp.tolist())) @ T_radar


class RadarReader:
    """Base class: ``reader(cav_dir, ts, frame_yaml, issues) -> RadarScan``.

    Args:
        points_frame: ``'lidar'`` (points already in the LiDAR frame) or ``'sensor'``.
        velocity_field: PCD field holding the 4th value (default: the first field after x y z).
        num_sensors: radars per CAV (``npy_multi``; default from the frame yaml, else 6).
        velocity_encoding: ``'auto'`` | ``'mps'`` | ``'flag'`` (see :meth:`resolve_encoding`).
        max_abs_doppler: |speed| bound (m/s); larger values are dropped and counted. None = no bound.
    """

    def __init__(self, points_frame: str = "lidar", velocity_field: Optional[str] = None,
                 num_sensors: Optional[int] = None, velocity_encoding: str = "auto",
                 max_abs_doppler: Optional[float] = DEFAULT_MAX_ABS_DOPPLER):
        if points_frame not in ("lidar", "sensor"):
            raise ValueError(f"radar.points_frame: expected 'lidar' or 'sensor', got {points_frame!r}")
        if velocity_encoding not in VELOCITY_ENCODINGS:
            raise ValueError(f"radar.velocity_encoding: expected one of {VELOCITY_ENCODINGS}, got {velocity_encoding!r}")
        if max_abs_doppler is not None and (isinstance(max_abs_doppler, bool) or not float(max_abs_doppler) > 0):
            raise ValueError(f"radar.max_abs_doppler: expected a positive number (m/s) or null, got {max_abs_doppler!r}")
        if num_sensors is not None and (isinstance(num_sensors, bool) or int(num_sensors) < 1):
            raise ValueError(f"radar.num_sensors: expected a positive integer, got {num_sensors!r}")
        self.points_frame = points_frame
        self.velocity_field = velocity_field
        self.num_sensors = None if num_sensors is None else int(num_sensors)
        self.velocity_encoding = velocity_encoding
        self.max_abs_doppler = None if max_abs_doppler is None else float(max_abs_doppler)
        self.detected_encoding: Optional[str] = None  # 'auto': fixed by the first decisive scan
        self._warned: set = set()

    def exists(self, cav_dir: str, ts: str) -> bool:
        raise NotImplementedError

    def __call__(self, cav_dir: str, ts: str, frame_yaml: dict, issues: Optional[DataIssues] = None) -> RadarScan:
        raise NotImplementedError

    # ------------------------------------------------------------------ helpers
    def _warn_once(self, kind: str, message: str, issues: Optional[DataIssues]) -> None:
        """One warning per dataset (its DataIssues) or, without one, per reader."""
        if issues is not None:
            issues.add(kind, 1, message)
        elif kind not in self._warned:
            self._warned.add(kind)
            warnings.warn(f"[opencood_radar.data] {message}", stacklevel=4)

    def resolve_encoding(self, values: np.ndarray, path: str, colour_layout: bool,
                         issues: Optional[DataIssues]) -> str:
        """Decide how the 4th value of one scan is read: ``'mps'`` or ``'flag'``.

        ``auto``: a colour-channel field (``rgb`` / ``rgba``, values R / 255 in [0, 1]) or values all in
        {0, 1} (at least one 1) -> ``'flag'``, with one warning per dataset; a scan of zeros only decides
        nothing (it reads the same either way); the first decisive scan fixes the reader's choice, and a
        later scan holding speeds outside [0, 1] after a flag decision is an error naming the file.
        ``mps`` on flag-like data warns; ``flag`` on values outside [0, 1] is an error naming the file.
        """
        v = values[np.isfinite(values)]
        outside = bool(v.size) and bool(((v < 0.0) | (v > 1.0)).any())
        binary = bool(v.size) and not outside and bool(((v == 0.0) | (v == 1.0)).all())
        nonzero = bool(v.size) and bool((v != 0.0).any())
        flag_like = (colour_layout and not outside) or (binary and nonzero)
        if self.velocity_encoding == "flag":
            if outside:
                raise DataError(f"{path}: radar.velocity_encoding is 'flag' but the velocity values span "
                                f"[{v.min():.4g}, {v.max():.4g}] m/s, outside [0, 1]: these are speeds, not a "
                                f"0/1 dynamic flag; set radar.velocity_encoding: mps (or auto)")
            self._warn_if_graded(v, path, issues)
            return "flag"
        if self.velocity_encoding == "mps":
            if flag_like:
                self._warn_once("radar_velocity_flag_read_as_mps",
                                f"{path}: the radar velocity field looks like a 0/1 dynamic flag "
                                f"({'colour channel' if colour_layout else 'values in {0, 1}'}) but is read as "
                                f"m/s because radar.velocity_encoding is 'mps'", issues)
            return "mps"
        # auto
        if self.detected_encoding == "flag":
            if outside:
                raise DataError(f"{path}: radar velocity values span [{v.min():.4g}, {v.max():.4g}], outside "
                                f"[0, 1], but earlier scans of this dataset were detected as a 0/1 dynamic flag "
                                f"(radar.velocity_encoding: auto); set radar.velocity_encoding explicitly")
            self._warn_if_graded(v, path, issues)
            return "flag"
        if self.detected_encoding == "mps":
            return "mps"
        if flag_like:
            self.detected_encoding = "flag"
            self._warn_once("radar_velocity_read_as_flag",
                            f"{path}: the radar velocity field is read as a 0/1 dynamic flag, not a speed "
                            f"({'colour-channel field' if colour_layout else 'all values in {0, 1}'}; "
                            f"radar.velocity_encoding: auto): Eq. (1)/(2) are skipped and the velocity features "
                            f"are unavailable for this data", issues)
            self._warn_if_graded(v, path, issues)
            return "flag"
        if nonzero:
            self.detected_encoding = "mps"
        return "mps"

    def _warn_if_graded(self, v: np.ndarray, path: str, issues: Optional[DataIssues]) -> None:
        """A "flag" holding graded values strictly between 0 and 1 (V2X-R's colour channel: 0 .. 0.97 in
        released files) is not a clean 0/1 flag: counted per scan (``radar_velocity_graded_flag``) and warned
        once, with the observed range, the threshold applied and what to do if the encoding is known."""
        graded = (v > 0.0) & (v < 1.0)
        n = int(graded.sum())
        if not n:
            return
        levels = np.unique(v[graded])
        self._warn_once("radar_velocity_graded_flag",
                        f"{path}: the radar field read as a dynamic flag holds graded values, not only 0 / 1 "
                        f"({n} of {v.size} returns in (0, 1), {levels.size} distinct levels, up to "
                        f"{float(levels.max()):.4g}); each return counts as dynamic where the value is >= "
                        f"{FLAG_THRESHOLD} (the paper describes V2X-R's channel as a boolean flag; its release "
                        f"does not document a speed scale). If you know the encoding, convert the files to "
                        f"radial speeds in m/s and set radar.velocity_encoding: mps", issues)

    def finish(self, pts: np.ndarray, encoding: str, path: str, issues: Optional[DataIssues]) -> np.ndarray:
        """Apply the encoding to the 4th column: flags -> exactly 0.0 / 1.0; speeds beyond
        ``max_abs_doppler`` -> rows dropped and counted (``radar_doppler_out_of_bound``)."""
        iv = scan_columns()["v_rel"]
        if pts.shape[0] == 0:
            return pts
        if encoding == "flag":
            pts = pts.copy()
            pts[:, iv] = (pts[:, iv] >= FLAG_THRESHOLD).astype(np.float32)
            return pts
        if self.max_abs_doppler is not None:
            bad = np.abs(pts[:, iv]) > self.max_abs_doppler
            n_bad = int(bad.sum())
            if n_bad:
                if issues is not None:
                    issues.add("radar_doppler_out_of_bound", n_bad,
                               f"{path}: dropped {n_bad} radar rows with |Doppler| > {self.max_abs_doppler:g} m/s "
                               f"(max {float(np.abs(pts[bad, iv]).max()):.4g}; radar.max_abs_doppler)")
                pts = pts[~bad]
        return pts


def _to_lidar(pts: np.ndarray, T: Optional[np.ndarray], points_frame: str, path: str, key: str):
    """Move sensor-frame points into the LiDAR frame if needed; return (points, origin 3-vector)."""
    origin = np.zeros(3, np.float64) if T is None else T[:3, 3].copy()
    if points_frame == "sensor":
        if T is None:
            raise CorruptFileError(f"{path}: radar.points_frame is 'sensor' but the frame yaml has no {key}.extrinsic "
                                   f"(4x4 radar -> LiDAR) to move the points into the LiDAR frame")
        if pts.shape[0]:
            ixyz = scan_columns().xyz
            xyz = pts[:, ixyz].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
            pts = pts.copy()
            pts[:, ixyz] = xyz.astype(np.float32)
    return pts, origin


@RADAR_READERS.register("npy_multi")
class NpyMultiRadarReader(RadarReader):
    """OPV2V-R / Adver-City-R: one ``<ts>_radar{i}.npy`` per radar, float N x 4 ``[x, y, z, v_rel]``.

    ``points_frame='lidar'``: points already in the LiDAR frame; ``'sensor'``: in radar i's frame, moved
    with ``radar{i}.extrinsic`` (radar -> LiDAR) from the frame yaml. The origin of radar i is the
    translation of that extrinsic (LiDAR origin when the yaml lacks it). The expected sensors are
    ``radar0 .. radar{num_sensors-1}``, else the ``radar{i}`` sections of the frame yaml, else six; each
    one missing while others exist is counted (``missing_radar_sensor``) and warned once.
    """

    _pat = re.compile(r"_radar(\d+)\.npy$")
    _key = re.compile(r"^radar(\d+)$")

    def files(self, cav_dir: str, ts: str) -> List[tuple]:
        out = []
        head = f"{ts}_radar"
        try:  # the names glob ``<ts>_radar*.npy`` matches, from one directory listing (glob fnmatches every name)
            names = [e.name for e in os.scandir(cav_dir) if e.name.startswith(head) and e.name.endswith(".npy")]
        except (FileNotFoundError, NotADirectoryError):
            names = []
        for name in names:
            m = self._pat.search(name)
            if m and name == f"{ts}_radar{m.group(1)}.npy":
                out.append((int(m.group(1)), os.path.join(cav_dir, name)))
        out.sort()
        if self.num_sensors is not None:
            out = [(i, p) for i, p in out if i < self.num_sensors]
        return out

    def expected_sensors(self, frame_yaml: dict) -> List[int]:
        if self.num_sensors is not None:
            return list(range(self.num_sensors))
        if isinstance(frame_yaml, dict):
            ids = sorted(int(m.group(1)) for m in (self._key.match(str(k)) for k in frame_yaml) if m)
            if ids:
                return ids
        return list(range(DEFAULT_NUM_RADARS))

    def exists(self, cav_dir: str, ts: str) -> bool:
        return len(self.files(cav_dir, ts)) > 0

    def __call__(self, cav_dir, ts, frame_yaml, issues=None) -> RadarScan:
        files = self.files(cav_dir, ts)
        if not files:
            raise MissingRadar(f"{cav_dir}: no radar file {ts}_radar*.npy")
        iv = scan_columns()["v_rel"]
        raw = []
        for i, path in files:
            pts = drop_nonfinite(_load_npy(path), path, issues, "radar_nonfinite_rows")
            raw.append((i, path, pts))
        vals = np.concatenate([p[:, iv] for _, _, p in raw]) if raw else np.zeros(0, np.float32)
        enc = self.resolve_encoding(vals, files[0][1], False, issues)
        pts_all, org_all = [], []
        for i, path, pts in raw:
            pts = self.finish(pts, enc, path, issues)
            T = _extrinsic(frame_yaml, f"radar{i}", os.path.join(cav_dir, f"{ts}.yaml"))
            pts, origin = _to_lidar(pts, T, self.points_frame, path, f"radar{i}")
            pts_all.append(pts)
            org_all.append(np.broadcast_to(origin.astype(np.float32), (pts.shape[0], 3)))
        present = {i for i, _ in files}
        missing = [i for i in self.expected_sensors(frame_yaml) if i not in present]
        if missing:
            msg = (f"{cav_dir}: {ts}: radar sensor file(s) {[f'{ts}_radar{i}.npy' for i in missing]} missing "
                   f"(expected radar{{0..{max(self.expected_sensors(frame_yaml))}}}; set radar.num_sensors if "
                   f"this dataset has fewer)")
            if issues is not None:
                issues.add("missing_radar_sensor", len(missing), msg)
            else:
                self._warn_once("missing_radar_sensor", msg, None)
        return RadarScan(np.concatenate(pts_all, 0).astype(np.float32),
                         np.ascontiguousarray(np.concatenate(org_all, 0), dtype=np.float32), enc)


@RADAR_READERS.register("pcd")
class PcdRadarReader(RadarReader):
    """V2X-R style: one ``<ts>_radar.pcd`` per agent, ``x y z`` + a 4th value (speed or dynamic flag).

    The 4th value is the field named by ``radar.velocity_field`` if given, else the first field after
    x y z. A packed-colour field (``rgb`` / ``rgba``, V2X-R's layout) is decoded like open3d / OpenCOOD do
    (red channel / 255). ``points_frame='sensor'`` uses ``radar.extrinsic`` (or ``radar0.extrinsic``) of
    the frame yaml, else ``radar_pose``; the radar origin is that transform's translation (V2X-R points
    are already in the LiDAR frame; ``radar_pose`` then only gives the origin).
    """

    def path(self, cav_dir: str, ts: str) -> str:
        return os.path.join(cav_dir, f"{ts}_radar.pcd")

    def exists(self, cav_dir: str, ts: str) -> bool:
        return os.path.isfile(self.path(cav_dir, ts))

    def __call__(self, cav_dir, ts, frame_yaml, issues=None) -> RadarScan:
        path = self.path(cav_dir, ts)
        if not os.path.lexists(path):  # a directory / FIFO in its place is refused by the PCD reader
            raise MissingRadar(f"{path}: radar file not found")
        names, cols = _pcd.read_pcd(path)
        for k in ("x", "y", "z"):
            if k not in cols:
                raise CorruptFileError(f"{path}: PCD field {k!r} missing; expected x y z + a velocity field, got {names}")
        if self.velocity_field is not None:
            if self.velocity_field not in cols:
                raise CorruptFileError(f"{path}: radar.velocity_field {self.velocity_field!r} not in the PCD fields {names}")
            vname = self.velocity_field
        else:
            extra = [n for n in names if n not in ("x", "y", "z")]
            if not extra:
                raise CorruptFileError(f"{path}: PCD has only x y z; expected a 4th (velocity) field "
                                       f"or set radar.velocity_field")
            vname = extra[0]
        n = len(cols["x"])
        colour = vname.lower() in COLOUR_FIELDS
        vel = _pcd.decode_rgb_intensity(cols[vname]) if colour else np.asarray(cols[vname], np.float32)
        sc = scan_columns()
        pts = sc.assemble(n, np.float32, x=np.asarray(cols["x"], np.float32).reshape(n),
                          y=np.asarray(cols["y"], np.float32).reshape(n), z=np.asarray(cols["z"], np.float32).reshape(n),
                          v_rel=np.asarray(vel, np.float32).reshape(n))
        pts = drop_nonfinite(pts, path, issues, "radar_nonfinite_rows")
        enc = self.resolve_encoding(pts[:, sc["v_rel"]], path, colour, issues)
        pts = self.finish(pts, enc, path, issues)
        where = os.path.join(cav_dir, f"{ts}.yaml")
        key = "radar" if isinstance(frame_yaml, dict) and isinstance(frame_yaml.get("radar"), dict) else "radar0"
        T = _extrinsic(frame_yaml, key, where)
        if T is None:
            T = radar_pose_extrinsic(frame_yaml, where)
            if T is not None:
                key = "radar_pose"
        pts, origin = _to_lidar(pts, T, self.points_frame, path, key)
        return RadarScan(pts.astype(np.float32),
                         np.ascontiguousarray(np.broadcast_to(origin.astype(np.float32), (pts.shape[0], 3))), enc)


def import_reader_module(module: str, where: str = "radar.module") -> None:
    """Import a user's module whose ``@RADAR_READERS.register`` decorators add radar formats."""
    import importlib

    try:
        importlib.import_module(module)
    except (ImportError, TypeError, ValueError) as e:  # TypeError: a relative name ('.x') without a package
        raise DataError(f"{where}: cannot import {module!r} ({e}); is it installed or on PYTHONPATH?") from None


def build_radar_reader(fmt: str, points_frame: str = "lidar", velocity_field: Optional[str] = None,
                       num_sensors: Optional[int] = None, velocity_encoding: str = "auto",
                       max_abs_doppler: Optional[float] = DEFAULT_MAX_ABS_DOPPLER) -> RadarReader:
    """``RADAR_READERS[fmt](...)``; an unknown ``radar.format`` lists the known ones."""
    cls = RADAR_READERS.get(fmt, "radar.format")
    return cls(points_frame=points_frame, velocity_field=velocity_field, num_sensors=num_sensors,
               velocity_encoding=velocity_encoding, max_abs_doppler=max_abs_doppler)


def radar_reader_from_config(rad: Optional[dict]) -> RadarReader:
    """Reader from a hypes ``radar`` section (keys :data:`~opencood_radar.config.radar_schema.RADAR_READER_KEYS`;
    others are the dataset's)."""
    rad = rad or {}
    if rad.get("module"):
        import_reader_module(str(rad["module"]))
    return build_radar_reader(str(rad.get("format", "npy_multi")), rad.get("points_frame", "lidar"),
                              rad.get("velocity_field"), rad.get("num_sensors"),
                              rad.get("velocity_encoding", "auto"),
                              rad.get("max_abs_doppler", DEFAULT_MAX_ABS_DOPPLER))
