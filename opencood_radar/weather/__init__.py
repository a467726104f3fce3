"""LISA-style weather for LiDAR (rain, fog, fog+rain), camera fog / rain, and the Adver-City-R-like converter.

Public API: :func:`augment_lidar`, :func:`augment_camera`, labels ``KEPT`` / ``MOVED`` / ``LOST``,
``CONDITIONS`` (the condition registry :data:`opencood_radar.registry.CONDITIONS`; iterating it gives the names in
order).
Radar is deliberately left untouched (paper §4.1; see docs/weather.md). Modules of this package import each
other directly, never through this file.
"""
from __future__ import annotations

from opencood_radar.registry import CONDITIONS

from .camera import augment_camera
from .lidar import KEPT, LABEL_NAMES, LOST, MOVED, LidarParams, augment_lidar

__all__ = ["augment_lidar", "augment_camera", "CONDITIONS", "KEPT", "MOVED", "LOST", "LABEL_NAMES", "LidarParams"]
