"""Vectorised ray casting against oriented boxes and the ground plane (numpy only).

Rays come as a grid ``dirs`` (rows x cols x 3, unit vectors, world frame) sharing one origin, where every
column lies in one vertical half-plane of known world azimuth ``col_az`` (true for a level rotating LiDAR,
a level radar scan and a level pinhole camera). Each box is tested only against the columns whose azimuth
falls inside the box's azimuth interval seen from the origin, so the cost grows with the boxes' angular
size, not with rays x boxes. The nearest hit wins (occlusion).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GROUND = -2  # hit index of the ground plane z = 0
MISS = -1


@dataclass
class Hits:
    """Result of :func:`cast_grid`: per ray ``t`` (m, inf = no hit), ``index`` (box index, GROUND or MISS)
    and ``cos_incidence`` = |n . d| of the surface hit (1 = head-on)."""

    t: np.ndarray
    index: np.ndarray
    cos_incidence: np.ndarray


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def cast_grid(origin, dirs: np.ndarray, col_az: np.ndarray, boxes: np.ndarray, max_range: float,
              skip=None, ground: bool = True) -> Hits:
    """Cast the ray grid ``dirs`` (R, C, 3) from ``origin`` (3,) against ``boxes`` (M, 7)
    [x, y, z_centre, half_l, half_w, half_h, yaw] and the ground plane; ``skip`` (M,) bool excludes boxes
    (e.g. the sensor's own vehicle). Hits beyond ``max_range`` (m) are dropped.
    """
    o = np.asarray(origin, dtype=np.float64)
    rows, cols, _ = dirs.shape
    t_best = np.full((rows, cols), np.inf)
    idx = np.full((rows, cols), MISS, dtype=np.int64)
    cosi = np.zeros((rows, cols))
    if ground and o[2] > 0:
        dz = dirs[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            tg = np.where(dz < -1e-9, -o[2] / np.where(dz < -1e-9, dz, -1.0), np.inf)
        ok = tg <= max_range
        t_best[ok] = tg[ok]
        idx[ok] = GROUND
        cosi[ok] = -dz[ok]
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    step = float(np.max(np.abs(np.diff(col_az)))) if cols > 1 else np.pi
    # per-row elevation bounds (exact rows of a spherical grid; a camera's rows vary a little by column)
    el = np.arcsin(np.clip(dirs[..., 2], -1.0, 1.0))
    row_lo, row_hi = el.min(axis=1), el.max(axis=1)
    row_step = float(np.max(np.abs(np.diff(row_lo)))) if rows > 1 else np.pi
    m_all = boxes.shape[0]
    if m_all == 0:
        return Hits(t=t_best, index=idx, cos_incidence=cosi)
    # --- vectorised culling of every box: origin in box coordinates, range, azimuth and elevation intervals
    cx, cy, cz, hl, hw, hh, yaw = boxes.T
    c, s = np.cos(yaw), np.sin(yaw)
    rx, ry, rz = o[0] - cx, o[1] - cy, o[2] - cz
    ox, oy, oz = c * rx + s * ry, -s * rx + c * ry, rz
    dxy = np.hypot(np.maximum(np.abs(ox) - hl, 0.0), np.maximum(np.abs(oy) - hw, 0.0))
    inside = (np.abs(ox) <= hl + 0.05) & (np.abs(oy) <= hw + 0.05)
    keep = dxy <= max_range
    if skip is not None:
        keep &= ~np.asarray(skip, dtype=bool)
    sx = np.array([1.0, 1.0, -1.0, -1.0])
    sy = np.array([1.0, -1.0, -1.0, 1.0])
    wx = cx[:, None] + c[:, None] * (sx * hl[:, None]) - s[:, None] * (sy * hw[:, None]) - o[0]
    wy = cy[:, None] + s[:, None] * (sx * hl[:, None]) + c[:, None] * (sy * hw[:, None]) - o[1]
    ac = np.arctan2(cy - o[1], cx - o[0])
    dcorner = _wrap(np.arctan2(wy, wx) - ac[:, None])
    dlo, dhi = dcorner.min(axis=1) - step, dcorner.max(axis=1) + step
    far = np.hypot(np.abs(ox) + hl, np.abs(oy) + hw)
    near = np.where(inside, 1e-6, np.maximum(dxy, 1e-6))
    top, bot = cz + hh - o[2], cz - hh - o[2]
    el_hi = np.arctan2(top, np.where(top > 0, near, far))
    el_lo = np.arctan2(bot, np.where(bot < 0, near, far))
    row_ok = (row_hi[None] >= (el_lo - row_step)[:, None]) & (row_lo[None] <= (el_hi + row_step)[:, None])
    keep &= row_ok.any(axis=1)
    dc = _wrap(col_az[None] - ac[keep][:, None])
    col_ok = np.zeros((m_all, cols), dtype=bool)
    col_ok[keep] = ((dc >= dlo[keep][:, None]) & (dc <= dhi[keep][:, None])) | inside[keep][:, None]
    keep &= col_ok.any(axis=1)
    for m in np.nonzero(keep)[0]:
        sel = np.nonzero(col_ok[m])[0]
        rsel = np.nonzero(row_ok[m])[0]
        c_m, s_m = c[m], s[m]
        d = dirs[rsel[:, None], sel[None, :]]  # R' x S x 3
        lx = c_m * d[..., 0] + s_m * d[..., 1]
        ly = -s_m * d[..., 0] + c_m * d[..., 1]
        lz = d[..., 2]
        tnear = np.full(lx.shape, -np.inf)
        tfar = np.full(lx.shape, np.inf)
        axis = np.zeros(lx.shape, dtype=np.int8)
        for a, (dl, ol, h) in enumerate(((lx, ox[m], hl[m]), (ly, oy[m], hw[m]), (lz, oz[m], hh[m]))):
            safe = np.where(np.abs(dl) < 1e-12, 1e-12, dl)
            t1 = (-h - ol) / safe
            t2 = (h - ol) / safe
            lo = np.minimum(t1, t2)
            hi = np.maximum(t1, t2)
            upd = lo > tnear
            axis = np.where(upd, a, axis)
            tnear = np.maximum(tnear, lo)
            tfar = np.minimum(tfar, hi)
        cur = t_best[rsel[:, None], sel[None, :]]
        hit = (tnear <= tfar) & (tnear > 1e-3) & (tnear < cur) & (tnear <= max_range)
        if not hit.any():
            continue
        rr_i, s_i = np.nonzero(hit)
        r_i = rsel[rr_i]
        cols_i = sel[s_i]
        t_best[r_i, cols_i] = tnear[rr_i, s_i]
        idx[r_i, cols_i] = m
        comp = np.stack([lx, ly, lz])[axis[rr_i, s_i], rr_i, s_i]
        cosi[r_i, cols_i] = np.abs(comp)
    return Hits(t=t_best, index=idx, cos_incidence=cosi)


def spherical_grid(az_deg: np.ndarray, el_deg: np.ndarray, yaw: float):
    """Unit ray grid (len(el), len(az), 3) in the world for a level sensor with world yaw ``yaw`` (rad);
    returns ``(dirs, col_az_world)``."""
    az = np.radians(np.asarray(az_deg, dtype=np.float64)) + yaw
    el = np.radians(np.asarray(el_deg, dtype=np.float64))
    ce = np.cos(el)[:, None]
    dirs = np.stack([ce * np.cos(az)[None], ce * np.sin(az)[None], np.broadcast_to(np.sin(el)[:, None],
                                                                                   (el.size, az.size))], -1)
    return dirs, _wrap(az)
