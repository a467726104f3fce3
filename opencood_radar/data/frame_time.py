"""Frame time from the data: which earlier / later frame a pose difference uses and how many seconds lie between.

The ego velocity of Eq. (1) comes from the pose difference of two frames divided by the time between them. The
time is taken from the timestamps (:func:`opencood_radar.data.layout.seconds_between`: the timestamp difference
over the scenario's step per frame -- OPV2V's 2, the most common difference of the scenario's sorted
timestamps -- times ``radar.frame_dt``), never from the position in the list, so a dropped frame
(``000000, 000002, 000006``) gives the right speed, not twice it.

A *repeated* frame (a recorder that wrote the previous frame's poses again under the next timestamp: the pose is
bit-identical to the previous frame's while the vehicle was moving before) carries no motion of its own: its ego
motion is the previous frame's, and the next frame measures from the last distinct pose over the true time. Each
such frame is counted (``DataIssues`` kind ``repeated_frame``). A vehicle standing still (several identical
poses in a row) is not a repeat: its speed is 0.

An ego speed beyond :data:`MAX_EGO_SPEED` cannot come from a road vehicle and is refused with a
:class:`~opencood_radar.errors.DataError` naming the frame (a pose jump or a wrong timestamp).
"""
from __future__ import annotations

import os
from typing import Callable, Optional, Tuple

import numpy as np

from opencood_radar.data.layout import seconds_between
from opencood_radar.errors import DataError

#: fastest plausible ego speed (m/s, 324 km/h); a faster pose difference is a data fault
MAX_EGO_SPEED = 90.0


def _same(a, b) -> bool:
    return a is not None and b is not None and list(a) == list(b)


def is_repeat(scen, cav: str, i: int, pose_of: Callable[[str], list]) -> bool:
    """Frame ``i`` of ``cav`` repeats frame ``i-1``: identical pose, while frame ``i-2`` had another pose."""
    ts = scen.timestamps
    if i < 2 or i >= len(ts) or not all(scen.has(cav, ts[k]) for k in (i, i - 1, i - 2)):
        return False
    p1 = pose_of(ts[i - 1])
    return _same(pose_of(ts[i]), p1) and not _same(p1, pose_of(ts[i - 2]))


def previous_frame(scen, cav: str, ti: int, pose_of: Callable[[str], list], frame_dt: float
                   ) -> Optional[Tuple[list, float, str]]:
    """``(pose, seconds, timestamp)`` of the frame the backward difference at ``ti`` starts from (the previous
    one present, or the one before it when that one is a repeat), None when there is none."""
    ts = scen.timestamps
    j = ti - 1
    if j < 0 or not scen.has(cav, ts[j]):
        return None
    if is_repeat(scen, cav, j, pose_of):
        j -= 1
    return pose_of(ts[j]), time_step(scen, cav, ts[j], ts[ti], frame_dt), ts[j]


def next_frame(scen, cav: str, ti: int, pose_of: Callable[[str], list], frame_dt: float
               ) -> Optional[Tuple[list, float, str]]:
    """``(pose, seconds, timestamp)`` of the next frame for a central difference (skipping a repeat of ``ti``)."""
    ts = scen.timestamps
    j = ti + 1
    if j >= len(ts) or not scen.has(cav, ts[j]):
        return None
    if is_repeat(scen, cav, j, pose_of):
        j += 1
        if j >= len(ts) or not scen.has(cav, ts[j]):
            return None
    return pose_of(ts[j]), time_step(scen, cav, ts[ti], ts[j], frame_dt), ts[j]


def time_step(scen, cav: str, ts_from: str, ts_to: str, frame_dt: float) -> float:
    """Seconds between two frames; a non-positive step (cannot happen with the layout's sorted, de-duplicated
    timestamps) is a DataError naming the frame."""
    dt = seconds_between(ts_from, ts_to, frame_dt, getattr(scen, "ts_step", 2))
    if not dt > 0:
        raise DataError(f"{frame_path(scen, cav, ts_to)}: time step {dt} s from frame {ts_from}; expected > 0 "
                        "(timestamps must increase)")
    return dt


def seconds_back(scen, ts_past: str, ts_now: str, frame_dt: float) -> float:
    """Age (s) of history frame ``ts_past`` at frame ``ts_now``: the ``dt`` of Eq. (2) from the timestamps (a
    dropped frame makes the previous scan 2 frame times old, not 1)."""
    return seconds_between(ts_past, ts_now, frame_dt, getattr(scen, "ts_step", 2))


def frame_path(scen, cav: str, ts: str) -> str:
    return os.path.join(scen.cav_dir(cav), f"{ts}.yaml")


def check_ego_speed(v, scen, cav: str, ts: str, how: str, limit: Optional[float] = None) -> None:
    """Refuse an ego velocity faster than ``limit`` (default :data:`MAX_EGO_SPEED`) naming the frame."""
    lim = MAX_EGO_SPEED if limit is None else limit
    speed = float(np.linalg.norm(np.asarray(v, np.float64)))
    if not np.isfinite(speed) or speed > lim:
        raise DataError(f"{frame_path(scen, cav, ts)}: ego velocity {speed:.2f} m/s ({how}) is beyond the plausible "
                        f"{lim:g} m/s; check this frame's lidar_pose / ego_speed and its timestamp")
