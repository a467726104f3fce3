"""The package's one PCD module: read (ascii / binary / binary_compressed) and write (binary, atomically).

Reading checks the file against its own header before trusting it: ``WIDTH * HEIGHT == POINTS`` and the
data section holds exactly ``POINTS`` points. A file cut at a point boundary, or one with a header and no
data, is a :class:`~opencood_radar.errors.CorruptFileError` naming the file and both counts (pypcd4 alone
would return the points that happen to be there). Decoding itself is pypcd4's.

OPV2V / V2X-R LiDAR layout: ``FIELDS x y z rgb`` (float32), where ``rgb`` is PCL's packed colour -- the
uint32 ``0x00RRGGBB`` viewed as float32 -- with R = round(255 * intensity) and G = B = 0. open3d decodes
it into ``colors`` and OpenCOOD reads ``colors[:, 0]`` (= R / 255) as the intensity;
:func:`decode_rgb_intensity` does the same.

Everything else in the package that reads or writes a PCD goes through here (the dataset readers, the
weather converter, the simulator's writers).
"""
from __future__ import annotations

import io
import os
from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from opencood_radar.data.io.files import require_regular
from opencood_radar.errors import CorruptFileError
from opencood_radar.utils.atomic import atomic_write_bytes

_HEADER_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")
_MAX_HEADER = 1 << 16  # a PCD header is a few hundred bytes


@dataclass
class PcdHeader:
    """The parts of a PCD header the reader checks (``header_bytes`` = offset of the data section)."""

    fields: List[str]
    sizes: List[int]
    types: List[str]
    counts: List[int]
    width: int
    height: int
    points: int
    data: str
    header_bytes: int

    @property
    def point_bytes(self) -> int:
        return int(sum(s * c for s, c in zip(self.sizes, self.counts)))


def parse_pcd_header(path: str) -> PcdHeader:
    """Parse the header of ``path`` (no data read). Malformed header -> CorruptFileError naming the file."""
    if require_regular(path, "point cloud file").st_size == 0:
        raise CorruptFileError(f"{path}: empty file, expected a PCD header")
    with open(path, "rb") as fh:
        head = fh.read(_MAX_HEADER)
    vals: Dict[str, List[str]] = {}
    pos = 0
    while True:
        nl = head.find(b"\n", pos)
        if nl < 0:
            raise CorruptFileError(f"{path}: not a PCD file (no 'DATA' line in the first {len(head)} bytes)")
        try:
            line = head[pos:nl].decode("ascii").strip()
        except UnicodeDecodeError:
            raise CorruptFileError(f"{path}: not a PCD file (binary bytes before the 'DATA' line)") from None
        pos = nl + 1
        if not line or line.startswith("#"):
            continue
        key, _, rest = line.partition(" ")
        key = key.upper()
        if key not in _HEADER_KEYS:
            raise CorruptFileError(f"{path}: not a PCD file (unexpected header line {line[:60]!r})")
        vals[key] = rest.split()
        if key == "DATA":
            break
    missing = [k for k in ("FIELDS", "SIZE", "TYPE", "DATA") if k not in vals]
    if missing:
        raise CorruptFileError(f"{path}: PCD header lacks {missing}")
    fields = vals["FIELDS"]
    try:
        sizes = [int(v) for v in vals["SIZE"]]
        counts = [int(v) for v in vals.get("COUNT", ["1"] * len(fields))]
        width = int(vals["WIDTH"][0]) if "WIDTH" in vals else None
        height = int(vals["HEIGHT"][0]) if "HEIGHT" in vals else 1
        points = int(vals["POINTS"][0]) if "POINTS" in vals else None
    except (ValueError, IndexError):
        raise CorruptFileError(f"{path}: PCD header has a non-integer SIZE / COUNT / WIDTH / HEIGHT / POINTS") from None
    types = vals["TYPE"]
    if not (len(sizes) == len(types) == len(counts) == len(fields)):
        raise CorruptFileError(f"{path}: PCD header FIELDS {fields}, SIZE {sizes}, TYPE {types}, COUNT {counts} "
                               f"differ in length")
    if points is None and width is None:
        raise CorruptFileError(f"{path}: PCD header has neither POINTS nor WIDTH")
    if points is None:
        points = width * height
    if width is None:
        width = points // max(height, 1)
    if min(points, width, height) < 0 or width * height != points:
        raise CorruptFileError(f"{path}: PCD header WIDTH {width} x HEIGHT {height} != POINTS {points}")
    data = vals["DATA"][0].lower() if vals["DATA"] else ""
    if data not in ("ascii", "binary", "binary_compressed"):
        raise CorruptFileError(f"{path}: PCD 'DATA {data}': expected ascii, binary or binary_compressed")
    return PcdHeader(fields, sizes, types, counts, width, height, points, data, pos)


def _check_binary_size(path: str, h: PcdHeader) -> None:
    body = os.path.getsize(path) - h.header_bytes
    row = h.point_bytes
    expected = h.points * row
    if body < expected:
        raise CorruptFileError(
            f"{path}: truncated PCD: header POINTS {h.points} ({expected} bytes of binary data) but the file holds "
            f"{body} bytes = {body // row if row else 0} whole points")
    if row and body - expected >= row:
        raise CorruptFileError(
            f"{path}: PCD holds more data than its header says: POINTS {h.points} but {body // row} whole points")


def read_pcd(path: str) -> Tuple[List[str], Dict[str, np.ndarray]]:
    """Read a PCD -> (field names, {name: 1-D array}), validated against its header (see module docstring).

    Missing file -> FileNotFoundError; anything unreadable, truncated or inconsistent -> CorruptFileError.
    """
    h = parse_pcd_header(path)
    if h.data == "binary":
        _check_binary_size(path, h)
    try:
        from pypcd4 import PointCloud

        pc = PointCloud.from_path(path)
        names = list(pc.fields)
        data = pc.pc_data
        cols = {n: np.asarray(data[n]) for n in names} if data.dtype.names else \
            {n: pc.numpy()[:, i] for i, n in enumerate(names)}
    except Exception as exc:  # pypcd4 raises many kinds of errors on bad headers / data
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        raise CorruptFileError(f"{path}: cannot parse PCD file ({type(exc).__name__}: {msg})") from exc
    n = len(next(iter(cols.values()))) if cols else 0
    if n != h.points:
        raise CorruptFileError(f"{path}: PCD header says POINTS {h.points} but the {h.data} data holds {n} points"
                               + (" (truncated?)" if n < h.points else ""))
    return names, cols


def read_pcd_fields(path: str, fields: Sequence[str]) -> np.ndarray:
    """(N, len(fields)) float64 columns of a PCD; a missing field is a CorruptFileError listing the ones there."""
    names, cols = read_pcd(path)
    missing = [f for f in fields if f not in cols]
    if missing:
        raise CorruptFileError(f"{path}: PCD lacks field(s) {missing}; has {names}")
    n = len(cols[names[0]]) if names else 0
    if n == 0:
        return np.zeros((0, len(fields)))
    return np.stack([np.asarray(cols[f], np.float64) for f in fields], 1)


# ---------------------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------------------
def pcd_bytes(columns: Sequence[np.ndarray], fields: Sequence[str], types: Optional[Sequence] = None,
              encoding: str = "binary") -> bytes:
    """Columns (each (N,)) -> PCD bytes. ``types`` default float32; ``encoding`` 'binary' or 'ascii'.

    The ascii writer prints floats with 9 significant digits (round-trips float32 exactly, packed ``rgb``
    included; pypcd4's own ascii writer uses fixed point and loses them).
    """
    from pypcd4 import Encoding, PointCloud

    if encoding not in ("binary", "ascii"):
        raise ValueError(f"pcd_bytes: encoding must be 'binary' or 'ascii', got {encoding!r}")
    fields = list(fields)
    types = [np.float32] * len(fields) if types is None else list(types)
    if not (len(columns) == len(fields) == len(types)):
        raise ValueError(f"pcd_bytes: {len(columns)} columns, {len(fields)} fields, {len(types)} types")
    n = len(np.asarray(columns[0]).reshape(-1)) if len(columns) else 0
    arr = [np.asarray(c).astype(t).reshape(-1) for c, t in zip(columns, types)]
    if any(len(a) != n for a in arr):
        raise ValueError(f"pcd_bytes: columns differ in length {[len(a) for a in arr]}")
    if encoding == "binary":
        pc = PointCloud.from_points(arr, fields, types)
        buf = io.BytesIO()
        pc.save(buf, encoding=Encoding.BINARY)
        return buf.getvalue()
    dts = [np.dtype(t) for t in types]
    code = {"f": "F", "i": "I", "u": "U"}
    head = ("# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
            f"FIELDS {' '.join(fields)}\nSIZE {' '.join(str(d.itemsize) for d in dts)}\n"
            f"TYPE {' '.join(code[d.kind] for d in dts)}\nCOUNT {' '.join('1' for _ in dts)}\n"
            f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA ascii\n")
    fmts = ["{:.9g}" if d.kind == "f" else "{:d}" for d in dts]
    lists = [a.tolist() for a in arr]
    body = "".join(" ".join(f.format(v) for f, v in zip(fmts, row)) + "\n" for row in zip(*lists))
    return (head + body).encode("ascii")


def write_pcd(path: str, columns: Sequence[np.ndarray], fields: Sequence[str], types: Optional[Sequence] = None,
              encoding: str = "binary") -> None:
    """Write a PCD atomically (temporary file in the same folder, fsync, rename)."""
    atomic_write_bytes(path, pcd_bytes(columns, fields, types, encoding))


# ---------------------------------------------------------------------------------------------
# OPV2V LiDAR layout (x y z rgb, intensity in the red channel)
# ---------------------------------------------------------------------------------------------
def decode_rgb_intensity(rgb: np.ndarray) -> np.ndarray:
    """PCL packed colour (uint32 ``0x00RRGGBB`` viewed as float32) -> intensity R / 255 (what open3d's
    ``colors[:, 0]`` gives)."""
    rgb = np.ascontiguousarray(rgb)
    if rgb.dtype == np.float32:
        u = rgb.view(np.uint32)
    elif rgb.dtype in (np.uint32, np.int32):
        u = rgb.astype(np.uint32)
    else:
        u = rgb.astype(np.float32).view(np.uint32)
    return ((u >> np.uint32(16)) & np.uint32(0xFF)).astype(np.float32) / 255.0


def encode_rgb_intensity(intensity: np.ndarray) -> np.ndarray:
    """intensity in [0, 1] -> float32 view of ``uint32(round(255 i)) << 16`` (R channel only, G = B = 0)."""
    r = np.round(np.clip(np.asarray(intensity, dtype=np.float32), 0.0, 1.0) * np.float32(255.0)).astype(np.uint32)
    return (r << np.uint32(16)).view(np.float32)


def lidar_pcd_bytes(points: np.ndarray, encoding: str = "binary") -> bytes:
    """LiDAR (N, 4) ``[x, y, z, intensity]`` -> PCD bytes with ``FIELDS x y z rgb`` (float32)."""
    p = np.asarray(points, dtype=np.float32).reshape(-1, 4)
    return pcd_bytes([p[:, 0], p[:, 1], p[:, 2], encode_rgb_intensity(p[:, 3])], ("x", "y", "z", "rgb"),
                     (np.float32,) * 4, encoding)


def write_lidar_pcd(path: str, points: np.ndarray, encoding: str = "binary") -> None:
    """Write (N, 4) ``[x, y, z, intensity]`` as ``FIELDS x y z rgb``, atomically."""
    atomic_write_bytes(path, lidar_pcd_bytes(points, encoding))


def lidar_intensity(path: str, names: Sequence[str], cols: Dict[str, np.ndarray], n: int) -> np.ndarray:
    """Intensity column of a LiDAR cloud: ``intensity`` field, else the red channel of a packed ``rgb`` /
    ``rgba``, else zeros."""
    if "intensity" in cols:
        return np.asarray(cols["intensity"], np.float32).reshape(n)
    for k in ("rgb", "rgba"):
        if k in cols:
            return decode_rgb_intensity(cols[k]).reshape(n)
    return np.zeros(n, np.float32)


def read_lidar_points(path: str) -> np.ndarray:
    """LiDAR ``.pcd`` -> float32 (N, 4) ``[x, y, z, intensity]`` as stored (NaN rows kept: the caller
    decides; :func:`opencood_radar.data.io.lidar.read_lidar_pcd` drops and counts them)."""
    names, cols = read_pcd(path)
    return lidar_points(path, names, cols)


def lidar_points(path: str, names: Sequence[str], cols: Dict[str, np.ndarray]) -> np.ndarray:
    """(N, 4) ``[x, y, z, intensity]`` from the columns of an already read LiDAR PCD (``path`` for messages)."""
    for k in ("x", "y", "z"):
        if k not in cols:
            raise CorruptFileError(f"{path}: PCD field {k!r} missing; expected fields x y z (+ rgb or intensity), "
                                   f"got {names}")
    n = len(cols["x"])
    return np.stack([np.asarray(cols["x"], np.float32).reshape(n), np.asarray(cols["y"], np.float32).reshape(n),
                     np.asarray(cols["z"], np.float32).reshape(n), lidar_intensity(path, names, cols, n)], axis=1)
