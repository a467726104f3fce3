"""The check every reader makes before it opens a data file: the path must be a regular file.

A FIFO in place of a ``.npy`` blocks ``open`` forever, a directory raises ``IsADirectoryError`` (not a data
error, so ``--skip_bad_frames`` could not skip it), a socket or device file is no data either. All of them are
refused here with a :class:`~opencood_radar.errors.CorruptFileError` naming the path, before anything is opened.
"""
from __future__ import annotations

import os
import stat

from opencood_radar.errors import CorruptFileError
from opencood_radar.utils.safe_yaml import describe_mode


def require_regular(path: str, what: str = "data file") -> os.stat_result:
    """``os.stat(path)`` of a regular file; ``FileNotFoundError`` naming ``what`` when absent, a
    :class:`CorruptFileError` for a directory, FIFO, socket or device."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: {what} not found") from None
    if not stat.S_ISREG(st.st_mode):
        raise CorruptFileError(f"{path}: expected a regular {what}, found a {describe_mode(st.st_mode)}; refused "
                               "(nothing was opened)")
    return st
