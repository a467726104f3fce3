"""Checked ``.npy`` point arrays (LiDAR and radar): magic, header, size, numeric dtype and exact width are
verified before numpy reads the data."""
from __future__ import annotations

import os
from typing import Tuple

import numpy as np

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
    need = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    have = os.fstat(fh.fileno()).st_size - fh.tell()
    if have < need:
        raise CorruptFileError(f"{path}: truncated .npy: header says shape {shape} {dtype} ({need} bytes) but the "
                               f"file holds {have} bytes")
    return shape, dtype


def read_npy_points(path: str, width: int, what: str) -> np.ndarray:
    """A numeric (N, width) ``.npy`` -> float32, checked: magic, header, size, numeric dtype, exact width.

    Random bytes give "not a valid .npy file" (never numpy's "pickled data" message); an (N, width+1)
    array is an error, not its first ``width`` columns.
    """
    try:
        with open(path, "rb") as fh:
            _check_npy(path, fh)
    except FileNotFoundError:
        raise
    try:
        arr = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise CorruptFileError(f"{path}: cannot read .npy file ({type(exc).__name__}: {exc}); expected {what}") from exc
    arr = np.asarray(arr)
    if arr.size == 0 and arr.ndim <= 2 and (arr.ndim < 2 or arr.shape[1] in (0, width)):
        return np.zeros((0, width), np.float32)
    if arr.ndim != 2 or arr.shape[1] != width or not np.issubdtype(arr.dtype, np.number):
        raise CorruptFileError(f"{path}: array has shape {arr.shape} dtype {arr.dtype}; expected {what} "
                               f"(exactly {width} columns)")
    return arr.astype(np.float32)
