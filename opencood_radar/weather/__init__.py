"""LISA-style weather for LiDAR (rain, fog, fog+rain), camera fog / rain, and the Adver-City-R-like converter.

Public API: :func:`augment_lidar`, :func:`augment_camera`, labels ``KEPT`` / ``MOVED`` / ``LOST``,
``CONDITIONS``. Radar is deliberately left untouched (paper §4.1; see docs/weather.md).
"""
from __future__ import annotations

from typing import Optional, Tuple

import numpy as np

from .conditions import CONDITIONS, resolve
from .lidar import KEPT, LABEL_NAMES, LOST, MOVED, LidarParams, fog_lidar, rain_lidar

__all__ = ["augment_lidar", "augment_camera", "CONDITIONS", "KEPT", "MOVED", "LOST", "LABEL_NAMES", "LidarParams"]


def augment_lidar(points, condition: str, *, rain_rate: Optional[float] = None, fog_model: Optional[str] = None,
                  visibility: Optional[float] = None, seed: int = 0,
                  params: LidarParams = LidarParams(),
                  fog_convention: Optional[str] = None) -> Tuple[np.ndarray, np.ndarray]:
    """Apply a weather condition to a LiDAR scan (LISA, Kilic et al. 2021).

    Args:
        points: (N, 4) [x, y, z, intensity in [0, 1]] in the sensor frame (metres).
        condition: clear | soft_rain | heavy_rain | rain | fog | fog_rain (see conditions.resolve).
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
    cfg = resolve(condition, rain_rate, fog_model, visibility, fog_convention)
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 4:
        raise ValueError(f"points: expected an (N, 4) array [x, y, z, intensity], got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("points: contain NaN or inf values")
    rng = np.random.default_rng(seed)
    n = len(pts)
    if cfg["condition"] == "clear":
        return pts.astype(np.float32, copy=True), np.zeros(n, dtype=np.int8)
    if cfg["condition"] == "fog":
        return fog_lidar(pts, cfg["alpha_fog"], rng, params)
    if cfg["condition"] == "fog_rain":
        fogged, lab_f = fog_lidar(pts, cfg["alpha_fog"], rng, params)
        rained, lab_r = rain_lidar(fogged, cfg["rain_rate"], rng, params, extra_alpha=cfg["alpha_fog"])
        labels = lab_f.copy()
        labels[lab_f != LOST] = lab_r
        return rained, labels
    return rain_lidar(pts, cfg["rain_rate"], rng, params)


def augment_camera(image, condition: str, *, depth=None, rain_rate: Optional[float] = None,
                   fog_model: Optional[str] = None, visibility: Optional[float] = None, seed: int = 0,
                   fog_convention: Optional[str] = None, **kwargs):
    """Camera counterpart of :func:`augment_lidar`; see :mod:`opencood_radar.weather.camera`."""
    from .camera import augment_camera as _aug
    return _aug(image, condition, depth=depth, rain_rate=rain_rate, fog_model=fog_model,
                visibility=visibility, seed=seed, fog_convention=fog_convention, **kwargs)
