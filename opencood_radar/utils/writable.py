"""Output folders checked writable before the work starts: an evaluation that runs for an hour and then cannot
write ``eval.yaml`` has thrown that hour away.

:func:`require_writable_dir` creates the folder if needed and writes (then removes) a probe file in it, so every
reason a later write would fail -- permissions, a read-only mount, a full inode table, a file where a folder
should be -- shows up now, as one :class:`~opencood_radar.errors.OutputNotWritableError` naming the folder.
(A permission check with ``os.access`` would be wrong for root and for network file systems.)
"""
from __future__ import annotations

import os
import tempfile

from opencood_radar.errors import OutputNotWritableError


def require_writable_dir(folder: str, what: str = "output folder") -> str:
    """``folder`` (created when missing) after a probe write; raises :class:`OutputNotWritableError`."""
    folder = os.fspath(folder) or "."
    try:
        os.makedirs(folder, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write_probe.", suffix=".tmp", dir=folder)
        os.close(fd)
        os.remove(probe)
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise OutputNotWritableError(f"{what} {folder}: cannot write there ({reason.lower()}); refused before "
                                     "starting the work") from None
    return folder


def require_writable_file(path: str, what: str = "output file") -> str:
    """The folder of ``path`` checked with :func:`require_writable_dir`, and ``path`` itself not a folder."""
    path = os.fspath(path)
    if os.path.isdir(path):
        raise OutputNotWritableError(f"{what} {path}: is a folder; expected a file path")
    require_writable_dir(os.path.dirname(os.path.abspath(path)), what + "'s folder")
    return path
