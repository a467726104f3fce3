"""Speed of the weather models: points per second per condition on one core.

``python -m opencood_radar.bench.weather_reference [N]`` prints the figures. Also holds a point-by-point reference
of the rain Monte Carlo in the style of LISA's own implementation (a Python loop over beams, drops drawn
over the whole beam cone), used to show the speed-up and, in the tests, that the vectorised truncated-cone
version gives the same statistics.
"""
from __future__ import annotations

import math
import os
import sys
import time

import numpy as np

import opencood_radar.weather.physics as ph
from opencood_radar.registry import CONDITIONS
from opencood_radar.weather.lidar import KEPT, LOST, MOVED, LidarParams

BENCH_CONDITIONS = tuple(CONDITIONS.ordered("split"))  # clear, soft_rain, heavy_rain, fog, fog_rain


def rain_point_by_point(points: np.ndarray, rain_rate: float, rng: np.random.Generator,
                        params: LidarParams = LidarParams()):
    """Reference rain (strongest return), one beam at a time, all drops of the full cone (as LISA does).

    Returns labels (N,) int8 and the new ranges (N,) (nan where lost). Slow by design.
    """
    alpha = ph.rain_extinction(float(rain_rate))
    p_min = ph.detection_threshold(params.r_max)
    lam = ph.marshall_palmer_slope(float(rain_rate))
    n_tot = ph.rain_drop_density(float(rain_rate), params.d_min_mm, params.d_max_mm)
    span = 1.0 - math.exp(-lam * (params.d_max_mm - params.d_min_mm))
    labels = np.zeros(len(points), np.int8)
    new_r = np.full(len(points), np.nan)
    for i, (x, y, z, rho) in enumerate(points):
        r = math.sqrt(x * x + y * y + z * z)
        p0 = rho * math.exp(-2 * alpha * r) / r ** 2
        k = rng.poisson(n_tot * float(ph.beam_cone_volume(r, params.beam_divergence)))
        best_p, best_r = 0.0, 0.0
        if k:
            rd = r * rng.random(k) ** (1 / 3)
            dd = params.d_min_mm - np.log1p(-rng.random(k) * span) / lam
            pd = ph.drop_power(dd * 1e-3, rd, alpha, params.beam_divergence, params.water_index)
            j = int(np.argmax(pd))
            best_p, best_r = float(pd[j]), float(rd[j])
        if best_p >= p_min and best_p > p0:
            labels[i] = MOVED
            new_r[i] = best_r + rng.normal() * float(ph.range_noise_sigma(best_p, p_min, params.range_accuracy))
        elif p0 >= p_min:
            labels[i] = KEPT
            new_r[i] = r + rng.normal() * float(ph.range_noise_sigma(p0, p_min, params.range_accuracy))
        else:
            labels[i] = LOST
    return labels, new_r


def _cloud(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = rng.uniform(1.0, 120.0, n)
    return np.c_[d * r[:, None], rng.uniform(0.05, 1.0, n)].astype(np.float32)


def bench_weather(n_points: int = 100000, repeats: int = 3, reference_points: int = 300, seed: int = 0) -> dict:
    """Points/s of :func:`augment_lidar` per condition (best of ``repeats``) on an ``n_points`` cloud with ranges
    U(1, 120) m, plus the point-by-point reference rain on ``reference_points`` points for the speed-up.

    Run it on one core (e.g. ``OMP_NUM_THREADS=1 taskset -c 0``); numpy here is single-threaded anyway
    (element-wise work and sorts only). Returns dict(condition -> points/s, ..., 'reference_heavy_rain',
    'speedup_heavy_rain', 'n_points').
    """
    from opencood_radar.weather import augment_lidar
    pts = _cloud(n_points, seed)
    augment_lidar(pts[:100], "fog_rain")   # warm the Mie table / caches
    out = {"n_points": n_points}
    for cond in BENCH_CONDITIONS:
        best = float("inf")
        for k in range(repeats):
            t = time.perf_counter()
            augment_lidar(pts, cond, seed=k)
            best = min(best, time.perf_counter() - t)
        out[cond] = n_points / best
    best = float("inf")
    for k in range(repeats):
        t = time.perf_counter()
        augment_lidar(pts, "heavy_rain", seed=k, params=LidarParams(sampling="cone"))
        best = min(best, time.perf_counter() - t)
    out["heavy_rain_cone_sampling"] = n_points / best
    ref = pts[:reference_points]
    t = time.perf_counter()
    rain_point_by_point(ref, 40.0, np.random.default_rng(seed))
    out["reference_heavy_rain"] = reference_points / (time.perf_counter() - t)
    out["speedup_heavy_rain"] = out["heavy_rain"] / out["reference_heavy_rain"]
    return out


def format_bench(res: dict) -> str:
    lines = [f"augment_lidar on {res['n_points']} points (ranges U(1,120) m), one process, best of repeats:"]
    for cond in BENCH_CONDITIONS:
        lines.append(f"  {cond:<11s} {res[cond]:>12,.0f} points/s  ({res['n_points'] / res[cond] * 1e3:8.1f} ms)")
    lines.append(f"  heavy_rain with sampling='cone' (all drops up to r_crit): "
                 f"{res['heavy_rain_cone_sampling']:,.0f} points/s")
    lines.append(f"  point-by-point reference heavy_rain (Python loop, full cone): "
                 f"{res['reference_heavy_rain']:,.0f} points/s -> vectorised speed-up x{res['speedup_heavy_rain']:.0f}")
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 100000
    print(f"cpu affinity: {len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else '?'} core(s)")
    print(format_bench(bench_weather(n)))
