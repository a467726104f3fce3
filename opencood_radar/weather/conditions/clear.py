"""``clear``: no weather; LiDAR and cameras unchanged (copies)."""
from __future__ import annotations

import numpy as np

from .base import Condition


class Clear(Condition):
    """No weather: every point KEPT, images copied."""

    name = "clear"
    label = "Clear"

    def lidar(self, points, cfg, rng, params):
        return points.astype(np.float32, copy=True), np.zeros(len(points), dtype=np.int8)

    def camera(self, image, depth, cfg, rng, airlight=0.8, **streak_kwargs):
        return image.copy()
