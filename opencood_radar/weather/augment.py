"""``lisa_weather``: the train-time weather entry of ``data_augment`` (registered by its lazy location in
:data:`opencood_radar.data.augment.AUGMENTATIONS`; docs/weather.md).

It degrades each CAV's LiDAR (LISA, :func:`opencood_radar.weather.lidar.augment_lidar`) and camera images
(:func:`opencood_radar.weather.camera.augment_camera`, depth from the frame's clear LiDAR projected into the image
and densified) with one condition per sample drawn from the YAML's list; radar is left untouched (paper §4.1)::

    - NAME: lisa_weather
      CONDITIONS:                      # probabilities p sum to 1; options as for the weather converter
        - {condition: clear, p: 0.4}
        - {condition: heavy_rain, p: 0.3}
        - {condition: fog, p: 0.3, visibility: 60.0}    # or fog_model: strong_advection
      FOG_CONVENTION: lisa             # lisa (default) | physical
      CAMERA: true                     # degrade the cameras too (default true)
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from opencood_radar.errors import ConfigError

from .camera import augment_camera
from .conditions.base import resolve
from .depth import densify_depth, project_depth_optical
from .lidar import augment_lidar

_WEATHER_OPTIONS = ("condition", "p", "rain_rate", "fog_model", "visibility")


def _weather_check(cfg: dict) -> None:
    conds = cfg.get("CONDITIONS")
    if not isinstance(conds, list) or not conds:
        raise ConfigError("data_augment[lisa_weather].CONDITIONS: expected a non-empty list of "
                          "{condition: ..., p: ...} entries")
    total = 0.0
    for i, c in enumerate(conds):
        where = f"data_augment[lisa_weather].CONDITIONS[{i}]"
        if not isinstance(c, dict) or "condition" not in c or "p" not in c:
            raise ConfigError(f"{where}: expected a mapping with 'condition' and 'p', got {c!r}")
        extra = sorted(set(c) - set(_WEATHER_OPTIONS))
        if extra:
            raise ConfigError(f"{where}: unknown key(s) {extra}; allowed: {list(_WEATHER_OPTIONS)}")
        p = c["p"]
        if isinstance(p, bool) or not isinstance(p, (int, float)) or not 0.0 <= float(p) <= 1.0:
            raise ConfigError(f"{where}.p: expected a probability in [0, 1], got {p!r}")
        total += float(p)
        try:
            resolve(c["condition"], c.get("rain_rate"), c.get("fog_model"), c.get("visibility"),
                    cfg.get("FOG_CONVENTION"))
        except ValueError as exc:
            raise ConfigError(f"{where}: {exc}") from exc
    if abs(total - 1.0) > 1e-6:
        raise ConfigError(f"data_augment[lisa_weather].CONDITIONS: the probabilities p sum to {total:g}, expected 1")
    if not isinstance(cfg.get("CAMERA", True), bool):
        raise ConfigError(f"data_augment[lisa_weather].CAMERA: expected true or false, got {cfg.get('CAMERA')!r}")


def _camera_weather(cam: dict, lidar_clear: Optional[np.ndarray], lidar_new: Optional[np.ndarray], opts: dict,
                    condition: str, seeds, depth_from_lidar: bool) -> dict:
    """Degrade the normalised images of one CAV's camera dict; rebuild its sparse LiDAR depth from the
    degraded scan (what the converter's output would give the dataset)."""
    out = dict(cam)
    imgs = np.asarray(cam["imgs"], np.float32)
    mean = np.asarray(opts["mean"], np.float32).reshape(1, 3, 1, 1)
    std = np.asarray(opts["std"], np.float32).reshape(1, 3, 1, 1)
    rgb = np.clip(np.round((imgs * std + mean) * 255.0), 0, 255).astype(np.uint8).transpose(0, 2, 3, 1)
    n, h, w = rgb.shape[:3]
    new = np.empty_like(rgb)
    depth_new = np.array(cam["depth_map"], np.float32, copy=True)
    for i in range(n):
        if lidar_clear is not None:
            dense = densify_depth(project_depth_optical(lidar_clear, cam["extrinsics"][i], cam["intrins"][i], h, w))
        else:
            dense = densify_depth(np.asarray(cam["depth_map"][i, 0], np.float64))
        new[i] = augment_camera(rgb[i], condition, depth=dense, seed=[int(seeds[0]), int(seeds[1]), 1 + i],
                                **opts["weather"])
        if depth_from_lidar and lidar_new is not None:
            depth_new[i, 0] = project_depth_optical(lidar_new, cam["extrinsics"][i], cam["intrins"][i], h, w)
    out["imgs"] = ((new.transpose(0, 3, 1, 2).astype(np.float32) / 255.0 - mean) / std).astype(np.float32)
    out["depth_map"] = depth_new
    return out


def lisa_weather(sample: dict, rng: np.random.Generator, cfg: dict, ctx: Optional[dict] = None) -> dict:
    """One weather condition per sample (drawn with the CONDITIONS probabilities), applied to every CAV's LiDAR
    and (``CAMERA: true``) cameras with seeds drawn from ``rng``; radar untouched. Records
    ``sample['weather']``."""
    ctx = ctx or {}
    conds = cfg["CONDITIONS"]
    probs = np.asarray([float(c["p"]) for c in conds], np.float64)
    k = int(rng.choice(len(conds), p=probs / probs.sum()))
    chosen = conds[k]
    wopts = {key: chosen[key] for key in ("rain_rate", "fog_model", "visibility") if chosen.get(key) is not None}
    wopts["fog_convention"] = cfg.get("FOG_CONVENTION")
    base = int(rng.integers(0, 2 ** 62))
    sample["weather"] = {"condition": chosen["condition"], **{k_: v for k_, v in wopts.items() if v is not None}}
    if chosen["condition"] == "clear":
        return sample
    for j, e in enumerate(sample["cavs"]):
        clear = e.get("lidar")
        new = None
        if clear is not None:
            new, _ = augment_lidar(np.asarray(clear, np.float32)[:, :4], chosen["condition"], seed=[base, j, 0],
                                   **wopts)
            e["lidar"] = new
        if cfg.get("CAMERA", True) and e.get("camera") is not None:
            e["camera"] = _camera_weather(
                e["camera"], clear, new, {"mean": ctx.get("img_mean", (0.485, 0.456, 0.406)),
                                          "std": ctx.get("img_std", (0.229, 0.224, 0.225)), "weather": wopts},
                chosen["condition"], (base, j), ctx.get("depth_source", "lidar") == "lidar")
    return sample


lisa_weather.arg_keys = ("CONDITIONS", "FOG_CONVENTION", "CAMERA")
lisa_weather.check = _weather_check
