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


def _ground(o: np.ndarray, dirs: np.ndarray, max_range: float, t_best, idx, cosi) -> None:
    """Hits of ``dirs`` (..., 3) on the ground plane z = 0 written into the result arrays (in place)."""
    dz = dirs[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        tg = np.where(dz < -1e-9, -o[2] / np.where(dz < -1e-9, dz, -1.0), np.inf)
    ok = tg <= max_range
    t_best[ok] = tg[ok]
    idx[ok] = GROUND
    cosi[ok] = -dz[ok]


@dataclass
class _Bounds:
    """Every box seen from one origin: the origin in box coordinates (``ox, oy, oz``), the box's rotation
    (``c, s``) and half sizes, the azimuth of its centre ``ac`` with the corner interval ``[dlo, dhi]`` around
    it, its elevation interval ``[el_lo, el_hi]``, ``inside`` (origin over its footprint) and ``keep``."""

    ox: np.ndarray
    oy: np.ndarray
    oz: np.ndarray
    c: np.ndarray
    s: np.ndarray
    half: np.ndarray
    ac: np.ndarray
    dlo: np.ndarray
    dhi: np.ndarray
    el_lo: np.ndarray
    el_hi: np.ndarray
    inside: np.ndarray
    keep: np.ndarray


def _bounds(o: np.ndarray, boxes: np.ndarray, max_range: float, skip, step: float) -> _Bounds:
    """Vectorised culling data of every box (conservative by ``step`` rad in azimuth)."""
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
    far = np.hypot(np.abs(ox) + hl, np.abs(oy) + hw)
    near = np.where(inside, 1e-6, np.maximum(dxy, 1e-6))
    top, bot = cz + hh - o[2], cz - hh - o[2]
    return _Bounds(ox, oy, oz, c, s, np.stack([hl, hw, hh], 1), ac, dcorner.min(axis=1) - step,
                   dcorner.max(axis=1) + step, np.arctan2(bot, np.where(bot < 0, near, far)),
                   np.arctan2(top, np.where(top > 0, near, far)), inside, keep)


def _slab(d: np.ndarray, bd: _Bounds, m: int):
    """Slab test of rays ``d`` (..., 3) against box ``m``: entry distance ``tnear``, exit ``tfar``, the axis of
    the entry face and the rays in box coordinates (lx, ly, lz)."""
    c_m, s_m = bd.c[m], bd.s[m]
    lx = c_m * d[..., 0] + s_m * d[..., 1]
    ly = -s_m * d[..., 0] + c_m * d[..., 1]
    lz = d[..., 2]
    tnear = np.full(lx.shape, -np.inf)
    tfar = np.full(lx.shape, np.inf)
    axis = np.zeros(lx.shape, dtype=np.int8)
    for a, (dl, ol, h) in enumerate(((lx, bd.ox[m], bd.half[m, 0]), (ly, bd.oy[m], bd.half[m, 1]),
                                     (lz, bd.oz[m], bd.half[m, 2]))):
        safe = np.where(np.abs(dl) < 1e-12, 1e-12, dl)
        t1 = (-h - ol) / safe
        t2 = (h - ol) / safe
        lo = np.minimum(t1, t2)
        hi = np.maximum(t1, t2)
        upd = lo > tnear
        axis = np.where(upd, a, axis)
        tnear = np.maximum(tnear, lo)
        tfar = np.minimum(tfar, hi)
    return tnear, tfar, axis, (lx, ly, lz)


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
        _ground(o, dirs, max_range, t_best, idx, cosi)
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    step = float(np.max(np.abs(np.diff(col_az)))) if cols > 1 else np.pi
    # per-row elevation bounds (exact rows of a spherical grid; a camera's rows vary a little by column)
    el = np.arcsin(np.clip(dirs[..., 2], -1.0, 1.0))
    row_lo, row_hi = el.min(axis=1), el.max(axis=1)
    row_step = float(np.max(np.abs(np.diff(row_lo)))) if rows > 1 else np.pi
    m_all = boxes.shape[0]
    if m_all == 0:
        return Hits(t=t_best, index=idx, cos_incidence=cosi)
    bd = _bounds(o, boxes, max_range, skip, step)
    row_ok = (row_hi[None] >= (bd.el_lo - row_step)[:, None]) & (row_lo[None] <= (bd.el_hi + row_step)[:, None])
    keep = bd.keep & row_ok.any(axis=1)
    dc = _wrap(col_az[None] - bd.ac[keep][:, None])
    col_ok = np.zeros((m_all, cols), dtype=bool)
    col_ok[keep] = ((dc >= bd.dlo[keep][:, None]) & (dc <= bd.dhi[keep][:, None])) | bd.inside[keep][:, None]
    keep &= col_ok.any(axis=1)
    for m in np.nonzero(keep)[0]:
        sel = np.nonzero(col_ok[m])[0]
        rsel = np.nonzero(row_ok[m])[0]
        d = dirs[rsel[:, None], sel[None, :]]  # R' x S x 3
        tnear, tfar, axis, local = _slab(d, bd, m)
        cur = t_best[rsel[:, None], sel[None, :]]
        hit = (tnear <= tfar) & (tnear > 1e-3) & (tnear < cur) & (tnear <= max_range)
        if not hit.any():
            continue
        rr_i, s_i = np.nonzero(hit)
        r_i = rsel[rr_i]
        cols_i = sel[s_i]
        t_best[r_i, cols_i] = tnear[rr_i, s_i]
        idx[r_i, cols_i] = m
        comp = np.stack(local)[axis[rr_i, s_i], rr_i, s_i]
        cosi[r_i, cols_i] = np.abs(comp)
    return Hits(t=t_best, index=idx, cos_incidence=cosi)


def cast_rays(origin, dirs: np.ndarray, boxes: np.ndarray, max_range: float, skip=None, ground: bool = True) -> Hits:
    """Cast an unordered batch of rays ``dirs`` (N, 3) (e.g. a radar's random rays) from ``origin``: the rays
    are sorted by azimuth once, so each box is tested (vectorised) only against the contiguous run of rays
    inside its azimuth interval that also fall inside its elevation interval. Same rules as
    :func:`cast_grid` (nearest hit wins); results in the input order, shape (N,)."""
    o = np.asarray(origin, dtype=np.float64)
    dirs = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
    n = dirs.shape[0]
    t_best = np.full(n, np.inf)
    idx = np.full(n, MISS, dtype=np.int64)
    cosi = np.zeros(n)
    if ground and o[2] > 0:
        _ground(o, dirs, max_range, t_best, idx, cosi)
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    if n == 0 or boxes.shape[0] == 0:
        return Hits(t=t_best, index=idx, cos_incidence=cosi)
    az = np.arctan2(dirs[:, 1], dirs[:, 0])
    mean = float(np.arctan2(np.sin(az).mean(), np.cos(az).mean()))
    order = np.argsort(_wrap(az - mean), kind="stable")  # no +-pi seam inside one sensor's field of view
    rel = _wrap(az - mean)[order]
    el = np.arcsin(np.clip(dirs[order, 2], -1.0, 1.0))
    bd = _bounds(o, boxes, max_range, skip, 0.0)
    for m in np.nonzero(bd.keep)[0]:
        if bd.inside[m]:
            sel = np.arange(n)
        else:
            lo = float(_wrap(bd.ac[m] + bd.dlo[m] - mean))
            hi = lo + float(bd.dhi[m] - bd.dlo[m])
            sel = np.arange(np.searchsorted(rel, lo), np.searchsorted(rel, hi, side="right"))
            if hi > np.pi:
                sel = np.concatenate([sel, np.arange(0, np.searchsorted(rel, hi - 2 * np.pi, side="right"))])
        sel = sel[(el[sel] >= bd.el_lo[m]) & (el[sel] <= bd.el_hi[m])]
        if sel.size == 0:
            continue
        ray = order[sel]
        tnear, tfar, axis, local = _slab(dirs[ray], bd, m)
        hit = (tnear <= tfar) & (tnear > 1e-3) & (tnear < t_best[ray]) & (tnear <= max_range)
        if not hit.any():
            continue
        k = np.nonzero(hit)[0]
        t_best[ray[k]] = tnear[k]
        idx[ray[k]] = m
        cosi[ray[k]] = np.abs(np.stack(local)[axis[k], k])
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

