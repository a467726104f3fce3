"""``heavy_rain``: the paper's heavy rain (§4.1), 40 mm/h."""
from __future__ import annotations

from .rain import Rain


class HeavyRain(Rain):
    """Rain at 40 mm/h."""

    name = "heavy_rain"
    label = "Heavy Rain"
    preset = 40.0
