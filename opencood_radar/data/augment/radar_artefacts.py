"""``radar_artefacts``: a ``data_augment`` entry beyond OpenCOOD's, radar measurement artefacts (docs/weather.md).

``radar_artefacts`` adds measurement artefacts to each CAV's radar features (the paper lists them as unmodelled)::

    - NAME: radar_artefacts
      DOPPLER_NOISE_STD: 0.1   # m/s, Gaussian noise on the measured radial speed v_rel
      DROPOUT_PROB: 0.05       # probability that a point is missing (per point)
      GHOST_RATE: 0.02         # ghost points per real current-frame point (Poisson mean = rate x N)
      GHOST_GEOMETRY: double_bounce   # double_bounce: 2x range and 2x v_rel on the same line of sight;
                                      # mirror: reflection in a vertical wall at |y| = GHOST_WALL_Y, same v_rel
      GHOST_WALL_Y: 4.0        # m, lateral distance of the mirror wall (mirror geometry only)
      ALIAS_SPEED: 0.0         # m/s, unambiguous radial speed v_u: v_rel wraps into [-v_u, v_u) (0 = off)

Flag-encoded radar (a ``radar_dynamic`` 0/1 flag instead of a measured speed, e.g. V2X-R): there is no speed to
perturb, so noise and aliasing are skipped; dropout and ghosts keep ``radar_dynamic`` row-aligned (a ghost
inherits its source's flag).

Consistency: noise and aliasing change the *measured* v_rel; Eq. (1) is re-applied with the point's own ego term
``v_ego . u = v_r - v_rel`` (kept exactly), (v_rx, v_ry) = u_xy v_r is recomputed with the point's line of sight
(exact from the old (v_rx, v_ry) where |v_r| > 1e-6, else from the position seen from the LiDAR origin), and a
history point (dt > 0) moved by Eq. (2) is moved again with its new v_r (un-moved and re-moved, with the dataset's
dynamic threshold). Ghosts get v_r = v_rel + v_ego . u with v_ego fitted by least squares to the scan's exact
ego terms.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from opencood_radar.errors import ConfigError

from .geometric import radar_cols

GHOST_GEOMETRIES = ("double_bounce", "mirror")


# ------------------------------------------------------------------------------------------------ radar artefacts
def _num(cfg, key, default, lo=0.0, hi=None):
    v = cfg.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v < lo or (hi is not None and v > hi):
        rng_txt = f">= {lo}" + (f" and <= {hi}" if hi is not None else "")
        raise ConfigError(f"data_augment[radar_artefacts].{key}: expected a number {rng_txt}, got {v!r}")
    return float(v)


def _artefact_check(cfg: dict) -> None:
    _num(cfg, "DOPPLER_NOISE_STD", 0.0)
    _num(cfg, "DROPOUT_PROB", 0.0, 0.0, 1.0)
    _num(cfg, "GHOST_RATE", 0.0)
    _num(cfg, "GHOST_WALL_Y", 4.0, 1e-3)
    _num(cfg, "ALIAS_SPEED", 0.0)
    g = cfg.get("GHOST_GEOMETRY", "double_bounce")
    if g not in GHOST_GEOMETRIES:
        raise ConfigError(f"data_augment[radar_artefacts].GHOST_GEOMETRY: expected one of {list(GHOST_GEOMETRIES)}, "
                          f"got {g!r}")


def line_of_sight_estimate(f: np.ndarray, c: dict) -> np.ndarray:
    """(N, 3) unit line of sight of radar features: the horizontal direction exactly from (v_rx, v_ry) / v_r where
    |v_r| > 1e-6 (its vertical part from |u| = 1 with the sign of z), else the direction of the point from the
    LiDAR origin (the radar's own mount offset is not stored in the features)."""
    xyz = f[:, [c["x"], c["y"], c["z"]]].astype(np.float64)
    n = np.linalg.norm(xyz, axis=1, keepdims=True)
    u = np.where(n > 1e-9, xyz / np.maximum(n, 1e-9), 0.0)
    vr = f[:, c["v_r"]].astype(np.float64)
    ok = np.abs(vr) > 1e-6
    if ok.any():
        uxy = f[ok][:, [c["v_rx"], c["v_ry"]]].astype(np.float64) / vr[ok, None]
        s = np.sum(uxy ** 2, axis=1)
        good = s <= 1.0 + 1e-4
        uz = np.sign(u[ok, 2]) * np.sqrt(np.clip(1.0 - s, 0.0, None))
        idx = np.flatnonzero(ok)[good]
        u[idx, 0], u[idx, 1], u[idx, 2] = uxy[good, 0], uxy[good, 1], uz[good]
    return u


def remeasure(f: np.ndarray, new_v_rel: np.ndarray, eps: float, history_compensation: bool = True) -> np.ndarray:
    """Features with the measured radial speed replaced by ``new_v_rel`` and everything derived re-derived:
    Eq. (1) v_r = v_rel + (old v_r - old v_rel), Eq. (3) (v_rx, v_ry) = u_xy v_r, Eq. (2) for history points."""
    from opencood_radar.data.doppler import dynamic_mask
    c = radar_cols()
    out = np.array(f, np.float32, copy=True)
    if out.shape[0] == 0:
        return out
    u = line_of_sight_estimate(out, c)
    vr_old = out[:, c["v_r"]].astype(np.float64)
    ego = vr_old - out[:, c["v_rel"]].astype(np.float64)
    vr_new = np.asarray(new_v_rel, np.float64) + ego
    dt = out[:, c["dt"]].astype(np.float64)
    xyz = out[:, [c["x"], c["y"], c["z"]]].astype(np.float64)
    if history_compensation:
        hist = dt > 0
        shift = (vr_new * dynamic_mask(vr_new, eps) - vr_old * dynamic_mask(vr_old, eps)) * dt * hist
        xyz = xyz + shift[:, None] * u
    out[:, [c["x"], c["y"], c["z"]]] = xyz.astype(np.float32)
    out[:, c["v_rel"]] = np.asarray(new_v_rel, np.float32)
    out[:, c["v_r"]] = vr_new.astype(np.float32)
    out[:, c["v_rx"]] = (u[:, 0] * vr_new).astype(np.float32)
    out[:, c["v_ry"]] = (u[:, 1] * vr_new).astype(np.float32)
    return out


def alias(v: np.ndarray, v_u: float) -> np.ndarray:
    """Velocity aliasing: a radial speed seen by a radar of unambiguous speed ``v_u`` (m/s) wraps into
    [-v_u, v_u): v -> ((v + v_u) mod 2 v_u) - v_u."""
    return np.mod(np.asarray(v, np.float64) + v_u, 2.0 * v_u) - v_u


def _fit_ego(u: np.ndarray, ego: np.ndarray) -> np.ndarray:
    if u.shape[0] < 3:
        return np.zeros(3)
    A = u.T @ u + 1e-6 * np.eye(3)
    return np.linalg.solve(A, u.T @ ego)


def ghosts(f: np.ndarray, rng: np.random.Generator, rate: float, geometry: str, wall_y: float,
           return_sources: bool = False):
    """Ghost / multipath returns built from the current-frame points (dt == 0) of one scan, Poisson(rate N) of
    them (see the module docstring for the geometries). ``return_sources``: also the source row of each."""
    c = radar_cols()
    cur = np.flatnonzero(f[:, c["dt"]] <= 0)
    none = np.zeros((0, f.shape[1]), np.float32)
    if rate <= 0 or cur.size == 0:
        return (none, np.zeros(0, np.int64)) if return_sources else none
    k = int(rng.poisson(rate * cur.size))
    if k == 0:
        return (none, np.zeros(0, np.int64)) if return_sources else none
    src_idx = rng.choice(cur, size=k, replace=True)
    src = f[src_idx].astype(np.float64)
    u_all = line_of_sight_estimate(f[cur], c)
    v_ego = _fit_ego(u_all, (f[cur, c["v_r"]] - f[cur, c["v_rel"]]).astype(np.float64))
    xyz = src[:, [c["x"], c["y"], c["z"]]]
    if geometry == "double_bounce":
        xyz = 2.0 * xyz
        v_rel = 2.0 * src[:, c["v_rel"]]
    else:
        side = np.where(rng.random(k) < 0.5, -1.0, 1.0) * wall_y
        xyz = xyz.copy()
        xyz[:, 1] = 2.0 * side - xyz[:, 1]
        v_rel = src[:, c["v_rel"]]
    g = np.zeros((k, f.shape[1]), np.float64)
    g[:, [c["x"], c["y"], c["z"]]] = xyz
    n = np.linalg.norm(xyz, axis=1, keepdims=True)
    u = np.where(n > 1e-9, xyz / np.maximum(n, 1e-9), 0.0)
    v_r = v_rel + u @ v_ego
    g[:, c["v_rel"]], g[:, c["v_r"]] = v_rel, v_r
    g[:, c["v_rx"]], g[:, c["v_ry"]] = u[:, 0] * v_r, u[:, 1] * v_r
    g[:, c["dt"]] = 0.0
    return (g.astype(np.float32), src_idx) if return_sources else g.astype(np.float32)


def radar_artefacts(sample: dict, rng: np.random.Generator, cfg: dict, ctx: Optional[dict] = None) -> dict:
    """Per CAV radar: Doppler noise, then aliasing, then dropout, then ghosts (appended at the end)."""
    ctx = ctx or {}
    eps = float(ctx.get("dynamic_eps", 0.5))
    comp = bool(ctx.get("history_compensation", True))
    sigma = _num(cfg, "DOPPLER_NOISE_STD", 0.0)
    p_drop = _num(cfg, "DROPOUT_PROB", 0.0, 0.0, 1.0)
    rate = _num(cfg, "GHOST_RATE", 0.0)
    wall = _num(cfg, "GHOST_WALL_Y", 4.0, 1e-3)
    v_u = _num(cfg, "ALIAS_SPEED", 0.0)
    geometry = cfg.get("GHOST_GEOMETRY", "double_bounce")
    c = radar_cols()
    for e in sample["cavs"]:
        f = e.get("radar")
        if f is None or len(f) == 0:
            continue
        f = np.asarray(f, np.float32)
        flag = e.get("radar_dynamic")            # flag-encoded radar: no measured speed, a 0/1 dynamic flag
        flag = None if flag is None else np.asarray(flag, bool)
        if flag is None:
            v_rel = f[:, c["v_rel"]].astype(np.float64)
            if sigma > 0:
                v_rel = v_rel + rng.normal(0.0, sigma, len(v_rel))
            if v_u > 0:
                v_rel = alias(v_rel, v_u)
            if sigma > 0 or v_u > 0:
                f = remeasure(f, v_rel, eps, comp)
        if p_drop > 0:
            keep = rng.random(len(f)) >= p_drop
            f = f[keep]
            flag = None if flag is None else flag[keep]
        if rate > 0 and len(f):
            g, src = ghosts(f, rng, rate, geometry, wall, return_sources=True)
            f = np.concatenate([f, g], axis=0)
            flag = None if flag is None else np.concatenate([flag, flag[src]])
        e["radar"] = np.ascontiguousarray(f, np.float32)
        if flag is not None:
            e["radar_dynamic"] = flag
    return sample


radar_artefacts.arg_keys = ("DOPPLER_NOISE_STD", "DROPOUT_PROB", "GHOST_RATE", "GHOST_GEOMETRY", "GHOST_WALL_Y",
                            "ALIAS_SPEED")
radar_artefacts.check = _artefact_check
