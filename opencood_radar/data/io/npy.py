"""Checked ``.npy`` point arrays (LiDAR and radar): magic, header, size, numeric dtype and exact width are
verified before numpy reads the data."""
from __future__ import annotations

import os
import re
from typing import Tuple

import numpy as np

from opencood_radar.data.io.files import require_regular
from opencood_radar.errors import CorruptFileError


def _check_npy(path: str, fh) -> Tuple[tuple, np.dtype]:
    """Validate an open ``.npy``'s magic and header against the file size -> (shape, dtype)."""
    fmt = np.lib.format
    magic = fh.read(6)
    if magic != b"\x93NUMPY":
        raise CorruptFileError(f"{path}: not a valid .npy file (no NPY magic header; starts with {magic!r})")
    fh.seek(0)
    try:
        major, _minor = fmt.read_magic(fh)
        if major == 1:
            shape, fortran, dtype = fmt.read_array_header_1_0(fh)
        elif major in (2, 3):
            shape, fortran, dtype = fmt.read_array_header_2_0(fh)
        else:
            raise ValueError(f"unknown .npy format version {major}")
    except Exception as exc:
        raise CorruptFileError(f"{path}: not a valid .npy file (bad header: {exc})") from exc
    if dtype.hasobject:
        raise CorruptFileError(f"{path}: .npy holds object (pickled) data, dtype {dtype}; expected a numeric array")
    if dtype.kind == "c":
        raise CorruptFileError(f"{path}: .npy holds complex numbers, dtype {dtype}; expected a real numeric array "
                               "(the imaginary part would be lost)")
    need = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    have = os.fstat(fh.fileno()).st_size - fh.tell()
    if have < need:
        raise CorruptFileError(f"{path}: truncated .npy: header says shape {shape} {dtype} ({need} bytes) but the "
                               f"file holds {have} bytes")
    return shape, dtype


# the header numpy itself writes for a C-order 2-D numeric array (every .npy of the simulator and of OPV2V-R):
# parsed with one regex instead of ``ast.literal_eval`` (the dominant cost of reading six small radar files); any
# other header goes through numpy's parser (:func:`_check_npy`)
_SIMPLE_HEADER = re.compile(rb"\{'descr': '([<>|=])([fiu])([1248])', 'fortran_order': False, 'shape': \((\d+), (\d+)\), \} *\n")


def _read_simple(path: str, fh):
    """The array of a v1.0 ``.npy`` with numpy's own C-order 2-D header, read from the open file in one pass, or
    None when the header is anything else (then :func:`read_npy_points` takes numpy's route)."""
    head = fh.read(10)
    if len(head) < 10 or head[:8] != b"\x93NUMPY\x01\x00":
        return None
    hlen = int.from_bytes(head[8:10], "little")
    m = _SIMPLE_HEADER.fullmatch(fh.read(hlen))
    if m is None:
        return None
    order, kind, size = m.group(1).decode(), m.group(2).decode(), m.group(3).decode()
    if kind == "f" and size == "1":
        return None  # no such dtype: numpy's parser gives the error
    dtype = np.dtype(("|" if size == "1" else order) + kind + size)
    n, w = int(m.group(4)), int(m.group(5))
    need = n * w * dtype.itemsize
    have = os.fstat(fh.fileno()).st_size - fh.tell()
    if have < need:
        raise CorruptFileError(f"{path}: truncated .npy: header says shape {(n, w)} {dtype} ({need} bytes) but the "
                               f"file holds {have} bytes")
    arr = np.fromfile(fh, dtype=dtype, count=n * w)
    return arr.reshape(n, w)


def read_npy_points(path: str, width: int, what: str) -> np.ndarray:
    """A numeric (N, width) ``.npy`` -> float32, checked: magic, header, size, numeric dtype, exact width.

    Random bytes give "not a valid .npy file" (never numpy's "pickled data" message); an (N, width+1)
    array is an error, not its first ``width`` columns. The common header (numpy's, C order, 2-D) is read with
    the data in one open (:func:`_read_simple`); the result is the same array ``np.load`` gives (tested).
    """
    arr = None
    require_regular(path, ".npy file")  # a FIFO would block open() forever, a directory is no data
    with open(path, "rb") as fh:
        arr = _read_simple(path, fh)
        if arr is None:
            fh.seek(0)
            _check_npy(path, fh)
    if arr is None:
        try:
            arr = np.load(path, allow_pickle=False)
        except Exception as exc:
            raise CorruptFileError(f"{path}: cannot read .npy file ({type(exc).__name__}: {exc}); expected {what}") from exc
    arr = np.asarray(arr)
    if arr.size == 0 and arr.ndim <= 2 and (arr.ndim < 2 or arr.shape[1] in (0, width)):
        return np.zeros((0, width), np.float32)
    if arr.ndim != 2 or arr.shape[1] != width or not np.issubdtype(arr.dtype, np.number) or arr.dtype.kind == "c":
        raise CorruptFileError(f"{path}: array has shape {arr.shape} dtype {arr.dtype}; expected {what} "
                               f"(exactly {width} columns)")
    return arr.astype(np.float32)
