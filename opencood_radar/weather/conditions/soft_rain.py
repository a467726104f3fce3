"""``soft_rain``: the paper's light rain (§4.1), 12 mm/h."""
from __future__ import annotations

from .rain import Rain


class SoftRain(Rain):
    """Rain at 12 mm/h."""

    name = "soft_rain"
    label = "Soft Rain"
    preset = 12.0
