"""PLY point-cloud reader (numpy only): ``format ascii | binary_little_endian | binary_big_endian 1.0``.

Adver-City stores its LiDAR as ``<ts>_lidar.ply``. CARLA's own LiDAR writer emits ``element vertex N`` with
``property float32 x / y / z / I`` (``I`` = intensity); other writers use ``intensity``. Only the
``vertex`` element is read; its scalar properties become columns, other elements (faces ...) are skipped.

Why numpy and not plyfile / open3d: the format is a short text header plus either whitespace-separated
rows or one fixed-size binary record per vertex, which ``np.frombuffer`` with a structured dtype decodes
at memory speed; plyfile would be a new dependency for ~100 lines, open3d a very large one (and it drops
non-colour properties such as ``I``). Reading it ourselves also lets the reader check the data against
the header: fewer (or more) vertices than ``element vertex N`` is a CorruptFileError naming the file and
both counts, never a silently short cloud.
"""
from __future__ import annotations

import os
from typing import Dict, List, Tuple

import numpy as np

from opencood_radar.data.io.files import require_regular
from opencood_radar.errors import CorruptFileError

_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_MAX_HEADER = 1 << 16
#: property names taken as LiDAR intensity, in order of preference (``I`` is CARLA's)
INTENSITY_NAMES = ("intensity", "I", "i")


def _parse_header(path: str, head: bytes):
    if not head.startswith(b"ply"):
        raise CorruptFileError(f"{path}: not a PLY file (does not start with 'ply')")
    end = head.find(b"end_header")
    if end < 0:
        raise CorruptFileError(f"{path}: PLY header has no 'end_header' line in the first {len(head)} bytes")
    nl = head.find(b"\n", end)
    if nl < 0:
        raise CorruptFileError(f"{path}: PLY header 'end_header' is not followed by a newline")
    try:
        lines = head[:end].decode("ascii").splitlines()
    except UnicodeDecodeError:
        raise CorruptFileError(f"{path}: PLY header is not ASCII") from None
    fmt = None
    elements: List[dict] = []
    for raw in lines[1:]:
        parts = raw.split()
        if not parts or parts[0] in ("comment", "obj_info"):
            continue
        if parts[0] == "format":
            if len(parts) < 2 or parts[1] not in ("ascii", "binary_little_endian", "binary_big_endian"):
                raise CorruptFileError(f"{path}: PLY format line {raw.strip()!r}: expected ascii, "
                                       f"binary_little_endian or binary_big_endian")
            fmt = parts[1]
        elif parts[0] == "element":
            try:
                elements.append({"name": parts[1], "count": int(parts[2]), "props": []})
            except (IndexError, ValueError):
                raise CorruptFileError(f"{path}: PLY header line {raw.strip()!r}: expected 'element NAME COUNT'") from None
        elif parts[0] == "property":
            if not elements:
                raise CorruptFileError(f"{path}: PLY property before any element: {raw.strip()!r}")
            if len(parts) >= 5 and parts[1] == "list":
                if parts[2] not in _TYPES or parts[3] not in _TYPES:
                    raise CorruptFileError(f"{path}: PLY list property with unknown types: {raw.strip()!r}")
                elements[-1]["props"].append(("list", parts[4], _TYPES[parts[2]], _TYPES[parts[3]]))
            elif len(parts) == 3 and parts[1] in _TYPES:
                elements[-1]["props"].append(("scalar", parts[2], _TYPES[parts[1]], None))
            else:
                raise CorruptFileError(f"{path}: PLY property line {raw.strip()!r}: unknown type")
        else:
            raise CorruptFileError(f"{path}: unexpected PLY header line {raw.strip()!r}")
    if fmt is None:
        raise CorruptFileError(f"{path}: PLY header has no 'format' line")
    return fmt, elements, nl + 1


def read_ply(path: str) -> Tuple[List[str], Dict[str, np.ndarray]]:
    """Read the ``vertex`` element of a PLY -> (property names, {name: 1-D array}), checked against the header."""
    size = require_regular(path, "point cloud file").st_size
    if size == 0:
        raise CorruptFileError(f"{path}: empty file, expected a PLY header")
    with open(path, "rb") as fh:
        head = fh.read(_MAX_HEADER)
    fmt, elements, offset = _parse_header(path, head)
    names_el = [e["name"] for e in elements]
    if "vertex" not in names_el:
        raise CorruptFileError(f"{path}: PLY has no 'vertex' element (elements {names_el})")
    vi = names_el.index("vertex")
    vert = elements[vi]
    if any(p[0] == "list" for p in vert["props"]):
        raise CorruptFileError(f"{path}: PLY vertex element has list properties; expected scalar x y z (+ intensity)")
    names = [p[1] for p in vert["props"]]
    n = vert["count"]
    with open(path, "rb") as fh:
        fh.seek(offset)
        body = fh.read()
    if fmt == "ascii":
        return names, _read_ascii(path, body, elements, vi, names)
    end = "<" if fmt == "binary_little_endian" else ">"
    skip = 0
    for e in elements[:vi]:
        if any(p[0] == "list" for p in e["props"]):
            raise CorruptFileError(f"{path}: binary PLY with a list-valued element {e['name']!r} before 'vertex' "
                                   f"is not supported")
        skip += e["count"] * sum(np.dtype(p[2]).itemsize for p in e["props"])
    dt = np.dtype([(nm, end + t) for _, nm, t, _ in vert["props"]])
    avail = len(body) - skip
    need = n * dt.itemsize
    if avail < need:
        have = max(avail, 0) // dt.itemsize if dt.itemsize else 0
        raise CorruptFileError(f"{path}: truncated PLY: header 'element vertex {n}' ({need} bytes) but the file "
                               f"holds {max(avail, 0)} bytes = {have} whole vertices")
    if vi == len(elements) - 1 and dt.itemsize and avail - need >= dt.itemsize:
        raise CorruptFileError(f"{path}: PLY holds more data than its header says: 'element vertex {n}' but "
                               f"{avail // dt.itemsize} whole vertices")
    rec = np.frombuffer(body, dtype=dt, count=n, offset=skip)
    return names, {nm: rec[nm].astype(rec[nm].dtype.newbyteorder("="), copy=False) for nm in names}


def _read_ascii(path: str, body: bytes, elements, vi: int, names: List[str]) -> Dict[str, np.ndarray]:
    try:
        text = body.decode("ascii")
    except UnicodeDecodeError:
        raise CorruptFileError(f"{path}: ascii PLY has non-ASCII bytes in its data") from None
    lines = [ln for ln in text.splitlines() if ln.strip()]
    start = sum(e["count"] for e in elements[:vi])
    n, k = elements[vi]["count"], len(names)
    rows = lines[start:start + n]
    if len(rows) < n:
        raise CorruptFileError(f"{path}: truncated PLY: header 'element vertex {n}' but the file holds "
                               f"{len(rows)} vertex rows")
    if vi == len(elements) - 1 and len(lines) > start + n:
        raise CorruptFileError(f"{path}: PLY holds more data than its header says: 'element vertex {n}' but "
                               f"{len(lines) - start} rows")
    tokens = " ".join(rows).split()
    if len(tokens) != n * k:
        bad = next((i for i, r in enumerate(rows) if len(r.split()) != k), None)
        raise CorruptFileError(f"{path}: ascii PLY vertex row {bad} has {len(rows[bad].split()) if bad is not None else '?'}"
                               f" values; the header declares {k} properties {names}")
    try:
        arr = np.array(tokens, dtype=np.float64).reshape(n, k)
    except ValueError as exc:
        raise CorruptFileError(f"{path}: ascii PLY has a non-numeric vertex value ({exc})") from None
    types = [p[2] for p in elements[vi]["props"]]
    return {nm: arr[:, j].astype(t) for j, (nm, t) in enumerate(zip(names, types))}


def read_lidar_ply(path: str) -> np.ndarray:
    """LiDAR ``.ply`` -> float32 (N, 4) ``[x, y, z, intensity]`` (intensity from ``intensity`` / ``I`` / ``i``
    if present, else from an open3d colour ``red`` (uchar / 255, as OpenCOOD reads colours), else 0; other
    properties ignored). NaN rows are kept (the caller drops and counts them)."""
    names, cols = read_ply(path)
    for k in ("x", "y", "z"):
        if k not in cols:
            raise CorruptFileError(f"{path}: PLY vertex property {k!r} missing; expected x y z (+ intensity), got {names}")
    n = len(cols["x"])
    inten = next((cols[k] for k in INTENSITY_NAMES if k in cols), None)
    if inten is None and "red" in cols:
        # open3d-written clouds (Adver-City's dumper) keep the intensity in the colour: uchar red = 255 * I,
        # the channel OpenCOOD's own reader (colors[:, 0]) takes as intensity
        red = np.asarray(cols["red"])
        inten = red.astype(np.float32) / 255.0 if np.issubdtype(red.dtype, np.integer) else red.astype(np.float32)
    inten = np.zeros(n, np.float32) if inten is None else np.asarray(inten, np.float32)
    return np.stack([np.asarray(cols["x"], np.float32), np.asarray(cols["y"], np.float32),
                     np.asarray(cols["z"], np.float32), inten], axis=1)
