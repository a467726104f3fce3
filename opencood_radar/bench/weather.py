"""Weather section: points/s per condition on a 100k-point cloud."""
from __future__ import annotations

import statistics
from typing import Dict
from .common import interleaved_times


# --------------------------------------------------------------------------------------------
# weather
# --------------------------------------------------------------------------------------------
def weather_cloud(n: int, seed: int = 0):
    """(n, 4) float32 cloud with directions uniform on the sphere and ranges U(1, 120) m, intensity U(0.05, 1)."""
    import numpy as np

    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = rng.uniform(1.0, 120.0, n)
    return np.c_[d * r[:, None], rng.uniform(0.05, 1.0, n)].astype(np.float32)


def section_weather(quick: bool, device: str, repeats: int, **_) -> Dict:
    """Points/s of ``augment_lidar`` per condition on a 100k-point cloud (median of ``repeats``; numpy on CPU)."""
    from opencood_radar.weather import augment_lidar
    from opencood_radar.bench.weather_reference import BENCH_CONDITIONS

    n = 100_000
    pts = weather_cloud(n)
    augment_lidar(pts[:100], "fog_rain")  # warm the Mie table / caches
    fns = {c: (lambda c=c: augment_lidar(pts, c, seed=0)) for c in BENCH_CONDITIONS}
    t = interleaved_times(fns, repeats=repeats, warmup=0)
    rows = [{"condition": c, "points_per_s": n / statistics.median(t[c]), "ms": 1000 * statistics.median(t[c]),
             "kept_points": int(len(augment_lidar(pts, c, seed=0)[0]))} for c in BENCH_CONDITIONS]
    return {"rows": rows, "n_points": n, "repeats": repeats, "note": "numpy, CPU only (same on --device cuda)"}

