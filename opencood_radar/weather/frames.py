"""The converter's view of a source tree: frames (a timestamp's files in one folder) and the safety checks.

A *frame* is a timestamp ``<ts>`` (digits) of a folder that has a ``<ts>.pcd`` or ``<ts>.yaml``; its files are all
names starting with ``<ts>.`` or ``<ts>_``. See :mod:`opencood_radar.weather.convert` for the walk's rules.
"""
from __future__ import annotations

import hashlib
import os
import re
from dataclasses import dataclass
from typing import Dict, List, Optional, Tuple

from opencood_radar.errors import ConvertError

STATE_DIR = ".weather_state"
_TS_RE = re.compile(r"^(\d+)(\.|_)")
#: LiDAR file of a frame, in the dataset's order of preference: OPV2V ``.pcd``, Adver-City ``_lidar.ply``
LIDAR_NAMES = ("{ts}.pcd", "{ts}_lidar.ply", "{ts}.ply", "{ts}_lidar.pcd")


@dataclass
class Frame:
    rel_dir: str        # folder relative to the source root ('.' for the root itself)
    ts: str
    files: List[str]

    @property
    def key(self) -> str:
        return f"{self.rel_dir}/{self.ts}" if self.rel_dir != "." else self.ts


def lidar_name(frame: "Frame") -> Optional[str]:
    """The frame's LiDAR file name (first of :data:`LIDAR_NAMES` present), or None."""
    for pat in LIDAR_NAMES:
        name = pat.format(ts=frame.ts)
        if name in frame.files:
            return name
    return None


def frame_seed(seed: int, key: str) -> int:
    """Per-frame seed: first 8 bytes of sha256("<seed>/<frame key>") as a 63-bit int (deterministic, order-free)."""
    return int.from_bytes(hashlib.sha256(f"{int(seed)}/{key}".encode()).digest()[:8], "little") & ((1 << 63) - 1)


def check_paths(src: str, dst: str) -> Tuple[str, str]:
    """Real paths of src / dst; ConvertError if src is not a folder or dst equals / is inside / contains src."""
    if not os.path.isdir(src):
        raise ConvertError(f"--src {src}: not a folder")
    rs, rd = os.path.realpath(src), os.path.realpath(dst)
    if rs == rd:
        raise ConvertError(f"--dst {dst}: equals the source; choose a folder outside {src}")
    if os.path.commonpath([rs, rd]) == rs:
        raise ConvertError(f"--dst {dst}: lies inside the source {src}; the source is never written")
    if os.path.commonpath([rs, rd]) == rd:
        raise ConvertError(f"--dst {dst}: contains the source {src}; outputs could overwrite it")
    return rs, rd


def scan(src: str, dst: Optional[str] = None, left_out: Optional[List[dict]] = None) -> Tuple[List[Frame], List[str]]:
    """Walk ``src`` -> (frames sorted by key, other files as relative paths).

    Symlinked folders are followed and dot-prefixed folders read (as the dataset does); the converter's own
    ``.weather_state`` folder, dot-prefixed files and a symlink back to a folder already walked are left out
    and, when ``left_out`` is a list, appended to it as ``{"path", "why"}``. A followed folder that resolves
    inside ``dst`` raises ConvertError (the conversion would read its own output).
    """
    frames: List[Frame] = []
    others: List[str] = []
    notes = left_out if left_out is not None else []
    real_dst = os.path.realpath(dst) if dst else None
    seen = {os.path.realpath(src)}
    for root, dirs, files in os.walk(src, followlinks=True):
        rel = os.path.relpath(root, src)
        keep = []
        for d in sorted(dirs):
            full = os.path.join(root, d)
            rp = os.path.realpath(full)
            rel_d = os.path.normpath(os.path.join(rel, d))
            if d == STATE_DIR:
                notes.append({"path": rel_d, "why": "the converter's own state folder (not data)"})
                continue
            if real_dst is not None and (rp == real_dst or os.path.commonpath([rp, real_dst]) == real_dst):
                raise ConvertError(f"{full}: resolves to {rp}, inside the destination; the source may not link into it")
            if rp in seen:
                notes.append({"path": rel_d, "why": f"symlink to a folder already converted ({rp})"})
                continue
            seen.add(rp)
            keep.append(d)
        dirs[:] = keep
        groups: Dict[str, List[str]] = {}
        for name in sorted(files):
            if name.startswith("."):
                notes.append({"path": os.path.normpath(os.path.join(rel, name)),
                              "why": "dot-prefixed file (never a frame file)"})
                continue
            m = _TS_RE.match(name)
            if m:
                groups.setdefault(m.group(1), []).append(name)
            else:
                others.append(os.path.normpath(os.path.join(rel, name)))
        for ts, names in sorted(groups.items()):
            if f"{ts}.pcd" in names or f"{ts}.yaml" in names:
                frames.append(Frame(rel, ts, names))
            else:
                others.extend(os.path.normpath(os.path.join(rel, n)) for n in names)
    frames.sort(key=lambda f: f.key)
    return frames, sorted(others)
