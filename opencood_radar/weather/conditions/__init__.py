"""Weather conditions, one class per file, registered by name in :data:`opencood_radar.registry.CONDITIONS`.

``clear``, ``soft_rain`` (12 mm/h), ``heavy_rain`` (40 mm/h), ``rain`` (any rate), ``fog`` (a fog model or a
visibility), ``fog_rain`` (fog, then rain, default 40 mm/h). A new weather effect: one file here with one
:class:`~opencood_radar.weather.conditions.base.Condition` subclass, and its line in ``registry.py``.
"""
from .base import DEFAULT_FOG_MODEL, Condition, get_condition, names, resolve

__all__ = ["Condition", "DEFAULT_FOG_MODEL", "get_condition", "names", "resolve"]
