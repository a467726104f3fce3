"""LISA-style LiDAR rain and fog (Kilic et al. 2021), vectorised over points.

Rain: every beam (one input point = one beam ending on a hard target at range R) holds a Poisson
number of drops in its cone; drop ranges r = R' u^(1/3) (uniform in the cone volume), diameters from
the Marshall-Palmer law truncated to [D_min, D_max] (an exponential, so drawn by inverting its CDF).
Drops beyond :func:`~opencood_radar.weather.physics.drop_critical_range` can never reach the detection
threshold, so only the cone up to R' = min(R, r_crit) is populated: the same statistics as populating
the whole cone, at a few drops per beam instead of thousands. All drops of all beams live in one flat
array (``np.repeat`` of the beam index) and per-beam maxima are segment reductions over that array.

Fog: homogeneous attenuation (no per-drop Monte Carlo), range noise and loss below threshold.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

import opencood_radar.weather.physics as ph

from .conditions.base import get_condition

KEPT, MOVED, LOST = 0, 1, 2
LABEL_NAMES = {KEPT: "kept", MOVED: "moved_to_drop", LOST: "lost"}
MODES = ("strongest", "last")
SAMPLINGS = ("thinned", "cone")


@dataclass(frozen=True)
class LidarParams:
    """LISA's sensor defaults (Kilic et al. 2021)."""
    wavelength_m: float = ph.WAVELENGTH_M
    water_index: float = ph.WATER_INDEX
    r_max: float = ph.R_MAX
    beam_divergence: float = ph.BEAM_DIVERGENCE
    d_min_mm: float = ph.D_MIN_RAIN
    d_max_mm: float = ph.D_MAX_RAIN
    range_accuracy: float = ph.RANGE_ACCURACY
    mode: str = "strongest"
    sampling: str = "thinned"

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"mode: unknown {self.mode!r}; known: {', '.join(MODES)}")
        if self.sampling not in SAMPLINGS:
            raise ValueError(f"sampling: unknown {self.sampling!r}; known: {', '.join(SAMPLINGS)}")


def _split(points: np.ndarray):
    xyz = points[:, :3].astype(np.float64)
    rho = np.clip(points[:, 3].astype(np.float64), 0.0, 1.0)
    rng_m = np.linalg.norm(xyz, axis=1)
    return xyz, rho, rng_m


def _rebuild(xyz, rng_m, new_range, new_intensity, keep):
    scale = np.where(rng_m > 0, new_range / np.where(rng_m > 0, rng_m, 1.0), 0.0)
    out = np.empty((int(keep.sum()), 4), dtype=np.float32)
    out[:, :3] = xyz[keep] * scale[keep, None]
    out[:, 3] = np.clip(new_intensity[keep], 0.0, 1.0)
    return out


def fog_lidar(points: np.ndarray, alpha: float, rng: np.random.Generator, params: LidarParams = LidarParams()):
    """Homogeneous fog of extinction ``alpha`` (m^-1): attenuation, loss below P_min, range noise.

    Returns (points_out (M, 4) float32 = the non-lost points in input order, labels (N,) int8).
    """
    xyz, rho, r = _split(points)
    valid = r > 1e-3
    rs = np.where(valid, r, 1.0)
    p_min = ph.detection_threshold(params.r_max)
    p0 = ph.received_power(rho, rs, alpha)
    seen = valid & (p0 >= p_min)
    sigma = ph.range_noise_sigma(p0, p_min, params.range_accuracy)
    new_r = np.maximum(rs + rng.standard_normal(len(rs)) * sigma, 1e-3)
    labels = np.where(seen, KEPT, LOST).astype(np.int8)
    return _rebuild(xyz, rs, new_r, p0 * rs ** 2, seen), labels


def _segment_best(owner: np.ndarray, key: np.ndarray, n: int):
    """Per beam (owner sorted ascending) index of the drop with the largest ``key``; -1 where none."""
    best = np.full(n, -1, dtype=np.int64)
    if owner.size == 0:
        return best
    order = np.lexsort((key, owner))           # by owner, then key ascending
    own_sorted = owner[order]
    last = np.ones(own_sorted.size, dtype=bool)
    last[:-1] = own_sorted[1:] != own_sorted[:-1]
    best[own_sorted[last]] = order[last]
    return best


def _truncated_exponential(lo_mm, d_max_mm: float, lam: float, u: np.ndarray) -> np.ndarray:
    """Inverse CDF of the Marshall-Palmer law restricted to [lo, d_max] (an exponential of rate lam)."""
    span = -np.expm1(-lam * (d_max_mm - lo_mm))
    return lo_mm - np.log1p(-u * span) / lam


def _drops_cone(rs, valid, rain_rate, p_min, params: LidarParams, rng):
    """All drops of each beam's cone up to R' = min(R, r_crit): Poisson(N_tot V(R')) per beam, r = R' u^(1/3),
    D ~ Marshall-Palmer on [D_min, D_max]. Returns flat (owner, r [m], D [mm]); owner sorted ascending."""
    r_crit = ph.drop_critical_range(params.d_max_mm * 1e-3, p_min, params.beam_divergence, params.water_index)
    r_cone = np.minimum(rs, r_crit)
    n_tot = ph.rain_drop_density(rain_rate, params.d_min_mm, params.d_max_mm)
    counts = rng.poisson(n_tot * ph.beam_cone_volume(r_cone, params.beam_divergence))
    counts[~valid] = 0
    owner = np.repeat(np.arange(len(rs)), counts)
    r_drop = np.maximum(r_cone[owner] * rng.random(owner.size) ** (1.0 / 3.0), 1e-3)
    d_mm = _truncated_exponential(params.d_min_mm, params.d_max_mm, ph.marshall_palmer_slope(rain_rate),
                                  rng.random(owner.size))
    return owner, r_drop, d_mm


def _drops_thinned(rs, valid, rain_rate, alpha_path, p_min, params: LidarParams, rng, n_grid: int = 4096):
    """Only the drops that can be detected, drawn exactly (a thinned Poisson process).

    A drop at range r is detectable iff D >= D*(r), where drop_power(D*, r) = P_min. Detectable drops
    along a beam form a Poisson process of intensity lambda(r) = N_tot dV/dr P(D >= D*(r)), dV/dr =
    pi (tan(theta) r / 2)^2. Per beam: count ~ Poisson(Lambda(min(R, r_crit))), Lambda the cumulative
    intensity (tabulated once per call); ranges by inverting Lambda; diameters from the Marshall-Palmer
    law conditioned on D >= D*(r) (memoryless: D*(r) plus a truncated exponential). Same statistics as
    :func:`_drops_cone` followed by the threshold, at ~1 % of the drops.
    """
    tan = math.tan(params.beam_divergence)
    rho_w = ph.water_reflectivity(params.water_index)
    lam = ph.marshall_palmer_slope(rain_rate)
    r_crit = ph.drop_critical_range(params.d_max_mm * 1e-3, p_min, params.beam_divergence, params.water_index)
    r = np.linspace(0.0, r_crit, n_grid)
    rr = np.maximum(r, 1e-6)
    need = p_min * rr ** 2 * np.exp(2.0 * alpha_path * rr) / rho_w          # (D / D_beam)^2 needed
    possible = need <= 1.0
    d_star = rr * tan * np.sqrt(np.minimum(need, 1.0)) * 1e3                # mm
    lo = np.clip(d_star, params.d_min_mm, params.d_max_mm)
    span_all = -math.expm1(-lam * (params.d_max_mm - params.d_min_mm))
    surv = np.where(possible, -np.expm1(-lam * (params.d_max_mm - lo)) * np.exp(-lam * (lo - params.d_min_mm))
                    / span_all, 0.0)
    n_tot = ph.rain_drop_density(rain_rate, params.d_min_mm, params.d_max_mm)
    intensity = n_tot * math.pi * (tan * r / 2.0) ** 2 * surv
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (intensity[1:] + intensity[:-1]) * np.diff(r))])
    mu = np.interp(np.minimum(rs, r_crit), r, cum)
    counts = rng.poisson(mu)
    counts[~valid] = 0
    owner = np.repeat(np.arange(len(rs)), counts)
    r_drop = np.interp(rng.random(owner.size) * mu[owner], cum, r)
    r_drop = np.maximum(r_drop, 1e-3)
    lo_d = np.clip(np.interp(r_drop, r, d_star), params.d_min_mm, params.d_max_mm)
    d_mm = _truncated_exponential(lo_d, params.d_max_mm, lam, rng.random(owner.size))
    return owner, r_drop, d_mm


def rain_lidar(points: np.ndarray, rain_rate: float, rng: np.random.Generator,
               params: LidarParams = LidarParams(), extra_alpha: float = 0.0):
    """Marshall-Palmer rain of ``rain_rate`` mm/h by per-beam Monte Carlo (LISA, Kilic et al. 2021).

    ``extra_alpha`` (m^-1) adds an already-applied homogeneous extinction (fog in fog_rain) to the drops'
    path attenuation; the targets' intensities are assumed to carry it already.
    Returns (points_out (M, 4) float32 = the non-lost points in input order, labels (N,) int8).
    """
    xyz, rho, r = _split(points)
    n = len(r)
    valid = r > 1e-3
    rs = np.where(valid, r, 1.0)
    alpha = ph.rain_extinction(float(rain_rate), params.water_index, params.wavelength_m,
                               params.d_min_mm, params.d_max_mm)
    p_min = ph.detection_threshold(params.r_max)
    p0 = ph.received_power(rho, rs, alpha)

    if params.sampling == "cone":
        owner, r_drop, d_drop_mm = _drops_cone(rs, valid, float(rain_rate), p_min, params, rng)
    else:
        owner, r_drop, d_drop_mm = _drops_thinned(rs, valid, float(rain_rate), alpha + extra_alpha, p_min, params, rng)
    p_drop = ph.drop_power(d_drop_mm * 1e-3, r_drop, alpha + extra_alpha, params.beam_divergence, params.water_index)
    det = p_drop >= p_min
    own_d, r_d, p_d = owner[det], r_drop[det], p_drop[det]

    target_seen = valid & (p0 >= p_min)
    if params.mode == "strongest":
        best = _segment_best(own_d, p_d, n)
        has = best >= 0
        best_p = np.where(has, p_d[np.maximum(best, 0)] if p_d.size else 0.0, 0.0)
        moved = has & (best_p > p0)
        kept = target_seen & ~moved
    else:  # last return: the target if detected, else the farthest detected drop
        best = _segment_best(own_d, r_d, n)
        has = best >= 0
        kept = target_seen
        moved = has & ~target_seen
    lost = ~(kept | moved)

    bi = np.maximum(best, 0)
    pr = np.where(moved, p_d[bi] if p_d.size else 0.0, p0)
    rr = np.where(moved, r_d[bi] if r_d.size else 0.0, rs)
    sigma = ph.range_noise_sigma(pr, p_min, params.range_accuracy)
    new_r = np.maximum(rr + rng.standard_normal(n) * sigma, 1e-3)
    labels = np.full(n, KEPT, dtype=np.int8)
    labels[moved] = MOVED
    labels[lost] = LOST
    return _rebuild(xyz, rs, new_r, pr * rr ** 2, ~lost), labels


def augment_lidar(points, condition: str, *, rain_rate: Optional[float] = None, fog_model: Optional[str] = None,
                  visibility: Optional[float] = None, seed: int = 0,
                  params: LidarParams = LidarParams(),
                  fog_convention: Optional[str] = None) -> Tuple[np.ndarray, np.ndarray]:
    """Apply a weather condition to a LiDAR scan (LISA, Kilic et al. 2021).

    Args:
        points: (N, 4) [x, y, z, intensity in [0, 1]] in the sensor frame (metres).
        condition: clear | soft_rain | heavy_rain | rain | fog | fog_rain (a name of
            :data:`opencood_radar.registry.CONDITIONS`; see conditions.base.resolve).
        rain_rate: mm/h (required for ``rain``, optional for ``fog_rain``, default 40).
        fog_model: strong_advection | moderate_advection | chu_hogg (default moderate_advection), or
        visibility: fog MOR in metres (alpha = ln 20 / visibility).
        fog_convention: ``lisa`` (default: the reference LISA code's fog extinction, as the paper's benchmark)
            or ``physical`` (half of it: the drop-size density per diameter with its dr/dD = 1/2); only used
            with ``fog_model``. See docs/weather.md.
        seed: RNG seed; same inputs and seed give the same output.
        params: sensor parameters (LISA defaults: 905 nm, m = 1.328, rmax 200 m, 3 mrad, D_min 0.05 mm,
            range accuracy 0.09 m, strongest return).
    Returns:
        points_out: (M, 4) float32, the input points that were not lost, in input order, with new
            range (noise, or the range of the drop that returned) and intensity;
        labels: (N,) int8 per input point: KEPT (0), MOVED (1, return from a rain drop), LOST (2).
        ``points_out`` corresponds to ``points[labels != LOST]``.
    """
    cond = get_condition(condition)
    cfg = cond.resolve(rain_rate, fog_model, visibility, fog_convention)
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 4:
        raise ValueError(f"points: expected an (N, 4) array [x, y, z, intensity], got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("points: contain NaN or inf values")
    return cond.lidar(pts, cfg, np.random.default_rng(seed), params)
