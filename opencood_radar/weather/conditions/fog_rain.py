"""``fog_rain``: fog, then rain (default 40 mm/h: the paper's combined fog and heavy rain set)."""
from __future__ import annotations

from opencood_radar.weather.camera import fog_image, rain_image
from opencood_radar.weather.lidar import LOST, fog_lidar, rain_lidar

from .base import Condition


class FogRain(Condition):
    """Fog as :class:`~opencood_radar.weather.conditions.fog.Fog`, then rain at ``rain_rate`` (default 40 mm/h);
    the rain drops see the fog's extinction too."""

    name = "fog_rain"
    label = "Fog+Rain"
    rain = True
    fog = True
    default_rate = 40.0

    def rain_rate(self, rain_rate):
        return self.default_rate if rain_rate is None else float(rain_rate)

    def lidar(self, points, cfg, rng, params):
        fogged, lab_f = fog_lidar(points, cfg["alpha_fog"], rng, params)
        rained, lab_r = rain_lidar(fogged, cfg["rain_rate"], rng, params, extra_alpha=cfg["alpha_fog"])
        labels = lab_f.copy()
        labels[lab_f != LOST] = lab_r
        return rained, labels

    def camera(self, image, depth, cfg, rng, airlight=0.8, **streak_kwargs):
        out = fog_image(image, depth, cfg["alpha_fog"], airlight)
        return rain_image(out, cfg["rain_rate"], cfg["alpha_rain"], rng, depth=depth, **streak_kwargs)
