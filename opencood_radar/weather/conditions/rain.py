"""``rain``: LISA rain at a given rate (mm/h); camera contrast loss and streaks."""
from __future__ import annotations

from typing import Optional

from opencood_radar.weather.camera import rain_image
from opencood_radar.weather.lidar import rain_lidar

from .base import Condition


class Rain(Condition):
    """Rain at ``rain_rate`` mm/h (required, or the class's ``preset``, which ``rain_rate`` may only repeat)."""

    name = "rain"
    label = "Rain"
    rain = True
    preset: Optional[float] = None

    def rain_rate(self, rain_rate):
        if self.preset is not None:
            if rain_rate is not None and float(rain_rate) != self.preset:
                raise ValueError(f"rain_rate: {self.name} is {self.preset} mm/h; use condition 'rain' for "
                                 f"{rain_rate} mm/h")
            return self.preset
        if rain_rate is None:
            raise ValueError("rain_rate: condition 'rain' needs a rain rate in mm/h")
        return float(rain_rate)

    def lidar(self, points, cfg, rng, params):
        return rain_lidar(points, cfg["rain_rate"], rng, params)

    def camera(self, image, depth, cfg, rng, airlight=0.8, **streak_kwargs):
        return rain_image(image, cfg["rain_rate"], cfg["alpha_rain"], rng, depth=depth, **streak_kwargs)
