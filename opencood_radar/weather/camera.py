"""Camera fog and rain.

Fog follows Koschmieder's law per pixel, I = J t + A (1 - t), t = exp(-beta d), with beta taken from
the same visibility as the LiDAR fog (beta = ln 20 / MOR: fog droplets are much larger than both the
visible and the 905 nm wavelengths, so Q_ext ~ 2 at both) and d the simulator's metric depth map
(``<ts>_camera{i}_depth.npy``, 0 = sky / no hit, treated as infinitely far) or a given scalar depth.
Blending is done in linear light (sRGB decoded with gamma 2.2, re-encoded afterwards).

Rain: contrast loss by the same law with beta = alpha(rain rate) of the Marshall-Palmer extinction
(drops >> wavelength, so the 905 nm value is used for visible light too), then rain streaks: thin,
slanted, semi-transparent bright segments whose number grows linearly with the rain rate. The streak
model is an appearance heuristic (density, length and opacity are parameters, not measured physics).
Everything is seeded.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from .conditions.base import get_condition

GAMMA = 2.2


def transmission(depth, beta: float) -> np.ndarray:
    """Transmission t = exp(-beta d) of Koschmieder's law: beta (m^-1), d (m); d <= 0 or non-finite (sky / no hit)
    gives t = 0."""
    d = np.asarray(depth, dtype=np.float64)
    good = np.isfinite(d) & (d > 0)
    return np.where(good, np.exp(-beta * np.where(good, d, 0.0)), 0.0)


def koschmieder(radiance: np.ndarray, t: np.ndarray, airlight: float) -> np.ndarray:
    """Koschmieder's law (Koschmieder 1924) I = J t + A (1 - t): linear radiance J (H, W, 3), transmission
    t (H, W) from :func:`transmission`, airlight A (linear, [0, 1]) -> observed radiance I (H, W, 3)."""
    t3 = t[..., None] if t.ndim == 2 else t
    return radiance * t3 + airlight * (1.0 - t3)


def _to_linear(img: np.ndarray) -> np.ndarray:
    return (img.astype(np.float64) / 255.0) ** GAMMA


def _to_uint8(lin: np.ndarray) -> np.ndarray:
    return np.clip(np.round(np.clip(lin, 0.0, 1.0) ** (1.0 / GAMMA) * 255.0), 0, 255).astype(np.uint8)


def _check(image, depth):
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"image: expected an (H, W, 3) uint8 RGB array, got shape {img.shape} dtype {img.dtype}")
    if depth is None:
        return img, None
    d = np.asarray(depth, dtype=np.float64)
    if d.ndim == 0:
        d = np.full(img.shape[:2], float(d))
    if d.shape != img.shape[:2]:
        raise ValueError(f"depth: expected shape {img.shape[:2]} (the image's H x W), got {d.shape}")
    return img, d


def fog_image(image, depth, beta: float, airlight: float = 0.8) -> np.ndarray:
    """Fog an RGB uint8 image with Koschmieder's law; ``airlight`` in linear units [0, 1]."""
    img, d = _check(image, depth)
    if d is None:
        raise ValueError("depth: camera fog needs a depth map or a scalar depth")
    return _to_uint8(koschmieder(_to_linear(img), transmission(d, beta), airlight))


def rain_streaks(shape, rain_rate: float, rng: np.random.Generator, density: float = 4.0,
                 length_px: float = 0.04, slant_deg: float = 10.0, opacity: float = 0.25) -> np.ndarray:
    """Streak alpha layer (H, W) in [0, 1]: ``density`` streaks per 10^4 px per 10 mm/h, length a fraction of H."""
    h, w = shape
    n = int(round(density * rain_rate / 10.0 * h * w / 1e4))
    layer = np.zeros(h * w, dtype=np.float64)
    if n == 0:
        return layer.reshape(h, w)
    x0 = rng.uniform(0, w, n)
    y0 = rng.uniform(-0.1 * h, h, n)
    length = np.maximum(rng.uniform(0.5, 1.5, n) * length_px * h, 2.0)
    ang = np.deg2rad(slant_deg + rng.normal(0.0, 3.0, n))
    op = opacity * rng.uniform(0.4, 1.0, n)
    steps = int(np.ceil(length.max()))
    s = np.linspace(0.0, 1.0, steps)[None, :] * length[:, None]
    xs = np.round(x0[:, None] + np.sin(ang)[:, None] * s).astype(np.int64)
    ys = np.round(y0[:, None] + np.cos(ang)[:, None] * s).astype(np.int64)
    inside = (s <= length[:, None]) & (xs >= 0) & (xs < w) & (ys >= 0) & (ys < h)
    vals = np.broadcast_to(op[:, None], xs.shape)[inside]
    np.add.at(layer, ys[inside] * w + xs[inside], vals)
    layer = layer.reshape(h, w)
    # 1-px horizontal soften (motion blur across the streak)
    soft = layer.copy()
    soft[:, 1:] += 0.5 * layer[:, :-1]
    soft[:, :-1] += 0.5 * layer[:, 1:]
    return np.clip(soft / 2.0, 0.0, 1.0)


def rain_image(image, rain_rate: float, alpha_rain: float, rng: np.random.Generator, depth=None,
               airlight: float = 0.7, streak_brightness: float = 0.85, **streak_kwargs) -> np.ndarray:
    """Rain: Koschmieder contrast loss with beta = alpha_rain (needs depth; skipped without), then streaks."""
    img, d = _check(image, depth)
    lin = _to_linear(img)
    if d is not None:
        lin = koschmieder(lin, transmission(d, alpha_rain), airlight)
    s = rain_streaks(img.shape[:2], rain_rate, rng, **streak_kwargs)[..., None]
    lin = lin * (1.0 - s) + streak_brightness * s
    return _to_uint8(lin)


def augment_camera(image, condition: str, *, depth=None, rain_rate: Optional[float] = None,
                   fog_model: Optional[str] = None, visibility: Optional[float] = None, seed: int = 0,
                   airlight: float = 0.8, fog_convention: Optional[str] = None, **streak_kwargs) -> np.ndarray:
    """Weather for one RGB uint8 camera image (H, W, 3); ``depth`` (H, W) metres or a scalar.

    clear -> unchanged copy; fog -> Koschmieder fog (depth required); soft/heavy/rain -> rain;
    fog_rain -> fog then rain. Parameters resolve exactly as for the LiDAR (conditions.base.resolve); what a
    condition does is its class's ``camera`` method (:data:`opencood_radar.registry.CONDITIONS`).
    """
    cond = get_condition(condition)
    cfg = cond.resolve(rain_rate, fog_model, visibility, fog_convention)
    img, d = _check(image, depth)
    return cond.camera(img, d, cfg, np.random.default_rng(seed), airlight, **streak_kwargs)
