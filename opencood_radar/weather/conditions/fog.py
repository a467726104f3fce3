"""``fog``: homogeneous LiDAR fog (LISA) and Koschmieder camera fog, from a fog model or a visibility."""
from __future__ import annotations

from opencood_radar.weather.camera import fog_image
from opencood_radar.weather.lidar import fog_lidar

from .base import Condition


class Fog(Condition):
    """Fog of ``fog_model`` (default moderate advection) or ``visibility`` (MOR, m); camera fog needs a depth."""

    name = "fog"
    label = "Fog"
    fog = True

    def lidar(self, points, cfg, rng, params):
        return fog_lidar(points, cfg["alpha_fog"], rng, params)

    def camera(self, image, depth, cfg, rng, airlight=0.8, **streak_kwargs):
        return fog_image(image, depth, cfg["alpha_fog"], airlight)
