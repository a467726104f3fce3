"""Weather conditions and how their parameters are resolved (shared by LiDAR, cameras and the converter)."""
from __future__ import annotations

from typing import Optional

from . import physics as ph

RAIN_PRESETS = {"soft_rain": 12.0, "heavy_rain": 40.0}   # mm/h, the paper's light / heavy rain (§4.1)
FOG_RAIN_DEFAULT_RATE = 40.0                             # fog_rain: fog, then heavy rain (the paper's combined split)
DEFAULT_FOG_MODEL = "moderate_advection"
CONDITIONS = ("clear", "soft_rain", "heavy_rain", "rain", "fog", "fog_rain")


def resolve(condition: str, rain_rate: Optional[float] = None, fog_model: Optional[str] = None,
            visibility: Optional[float] = None, fog_convention: Optional[str] = None) -> dict:
    """Validate a condition and its options -> dict(condition, rain_rate, fog_model, visibility, fog_convention,
    alpha_rain, alpha_fog).

    - clear: no options allowed.
    - soft_rain / heavy_rain: 12 / 40 mm/h; ``rain_rate`` may only repeat that value.
    - rain: ``rain_rate`` required.
    - fog: ``fog_model`` (one of physics.FOG_MODELS) or ``visibility`` (MOR, m), not both; default moderate_advection.
    - fog_rain: fog as above, then rain at ``rain_rate`` (default 40 mm/h).
    - ``fog_convention`` (``lisa`` default | ``physical``, physics.FOG_CONVENTIONS): how a fog model's drop-size
      density becomes its extinction (``lisa`` = the reference LISA code, twice ``physical``). It only matters
      for ``fog_model``; a given ``visibility`` fixes alpha = ln 20 / visibility in both.
    Unknown names and contradictory options raise ValueError naming the option.
    """
    if condition not in CONDITIONS:
        raise ValueError(f"condition: unknown {condition!r}; known: {', '.join(CONDITIONS)}")
    has_rain = condition in ("soft_rain", "heavy_rain", "rain", "fog_rain")
    has_fog = condition in ("fog", "fog_rain")
    if not has_rain and rain_rate is not None:
        raise ValueError(f"rain_rate: not used by condition {condition!r}")
    if not has_fog and (fog_model is not None or visibility is not None):
        raise ValueError(f"fog_model/visibility: not used by condition {condition!r}")
    conv = ph.check_fog_convention(ph.DEFAULT_FOG_CONVENTION if fog_convention is None else fog_convention)
    out = dict(condition=condition, rain_rate=None, fog_model=None, visibility=None, fog_convention=None,
               alpha_rain=0.0, alpha_fog=0.0)
    if has_rain:
        if condition in RAIN_PRESETS:
            preset = RAIN_PRESETS[condition]
            if rain_rate is not None and float(rain_rate) != preset:
                raise ValueError(f"rain_rate: {condition} is {preset} mm/h; use condition 'rain' for {rain_rate} mm/h")
            rate = preset
        elif condition == "rain":
            if rain_rate is None:
                raise ValueError("rain_rate: condition 'rain' needs a rain rate in mm/h")
            rate = float(rain_rate)
        else:
            rate = FOG_RAIN_DEFAULT_RATE if rain_rate is None else float(rain_rate)
        ph.marshall_palmer_slope(rate)  # validates > 0
        out["rain_rate"] = rate
        out["alpha_rain"] = ph.rain_extinction(rate)
    if has_fog:
        if fog_model is not None and visibility is not None:
            raise ValueError("fog_model/visibility: give one of them, not both")
        if visibility is not None:
            out["alpha_fog"] = ph.visibility_to_extinction(float(visibility))
            out["visibility"] = float(visibility)
        else:
            model = DEFAULT_FOG_MODEL if fog_model is None else fog_model
            if model not in ph.FOG_MODELS:
                raise ValueError(f"fog_model: unknown {model!r}; known: {', '.join(sorted(ph.FOG_MODELS))}")
            out["fog_model"] = model
            out["fog_convention"] = conv
            out["alpha_fog"] = ph.fog_extinction(model, convention=conv)
            out["visibility"] = ph.extinction_to_visibility(out["alpha_fog"])
    return out
