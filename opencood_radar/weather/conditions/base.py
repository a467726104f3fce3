"""The weather condition base class and the option resolver (shared by LiDAR, cameras and the converter).

Each condition is one class (a :class:`Condition`) in its own file of this package, registered by name with a
lazy location in :data:`opencood_radar.registry.CONDITIONS`, the one list of weather names. A condition says
which options it takes (``rain`` / ``fog``), how its rain rate resolves, and what it does to a LiDAR scan
(:meth:`Condition.lidar`) and to a camera image (:meth:`Condition.camera`).
"""
from __future__ import annotations

from typing import List, Optional, Tuple

import numpy as np

import opencood_radar.weather.physics as ph
from opencood_radar.registry import CONDITIONS

DEFAULT_FOG_MODEL = "moderate_advection"


class Condition:
    """One weather condition. Class attributes: ``name`` (its registry name), ``label`` (its name in the paper's
    tables), ``rain`` / ``fog`` (whether it has a rain / a fog part, i.e. takes ``rain_rate`` / ``fog_model`` or
    ``visibility``)."""

    name = ""
    label = ""
    rain = False
    fog = False

    def rain_rate(self, rain_rate: Optional[float]) -> float:
        """The rain rate (mm/h) of a condition with a rain part, from the ``rain_rate`` option (None: not given)."""
        raise NotImplementedError(f"condition {self.name!r} has no rain part")

    def resolve(self, rain_rate: Optional[float] = None, fog_model: Optional[str] = None,
                visibility: Optional[float] = None, fog_convention: Optional[str] = None) -> dict:
        """Validate the options -> dict(condition, rain_rate, fog_model, visibility, fog_convention, alpha_rain,
        alpha_fog); see :func:`resolve`."""
        if not self.rain and rain_rate is not None:
            raise ValueError(f"rain_rate: not used by condition {self.name!r}")
        if not self.fog and (fog_model is not None or visibility is not None):
            raise ValueError(f"fog_model/visibility: not used by condition {self.name!r}")
        conv = ph.check_fog_convention(ph.DEFAULT_FOG_CONVENTION if fog_convention is None else fog_convention)
        out = dict(condition=self.name, rain_rate=None, fog_model=None, visibility=None, fog_convention=None,
                   alpha_rain=0.0, alpha_fog=0.0)
        if self.rain:
            rate = self.rain_rate(rain_rate)
            ph.marshall_palmer_slope(rate)  # validates > 0
            out["rain_rate"] = rate
            out["alpha_rain"] = ph.rain_extinction(rate)
        if self.fog:
            out.update(_resolve_fog(fog_model, visibility, conv))
        return out

    def lidar(self, points: np.ndarray, cfg: dict, rng: np.random.Generator, params) -> Tuple[np.ndarray, np.ndarray]:
        """(N, 4) finite points, the :meth:`resolve` dict, the RNG, the sensor's ``LidarParams`` -> (points_out
        (M, 4) float32, labels (N,) int8 KEPT / MOVED / LOST), as :func:`~opencood_radar.weather.lidar.augment_lidar`."""
        raise NotImplementedError

    def camera(self, image: np.ndarray, depth, cfg: dict, rng: np.random.Generator, airlight: float = 0.8,
               **streak_kwargs) -> np.ndarray:
        """(H, W, 3) uint8 image, its depth (H, W) metres or None, the :meth:`resolve` dict, the RNG -> the degraded
        image, as :func:`~opencood_radar.weather.camera.augment_camera`."""
        raise NotImplementedError


def _resolve_fog(fog_model: Optional[str], visibility: Optional[float], conv: str) -> dict:
    if fog_model is not None and visibility is not None:
        raise ValueError("fog_model/visibility: give one of them, not both")
    if visibility is not None:
        return dict(alpha_fog=ph.visibility_to_extinction(float(visibility)), visibility=float(visibility))
    model = DEFAULT_FOG_MODEL if fog_model is None else fog_model
    if model not in ph.FOG_MODELS:
        raise ValueError(f"fog_model: unknown {model!r}; known: {', '.join(sorted(ph.FOG_MODELS))}")
    alpha = ph.fog_extinction(model, convention=conv)
    return dict(fog_model=model, fog_convention=conv, alpha_fog=alpha, visibility=ph.extinction_to_visibility(alpha))


def names(tag: Optional[str] = None) -> List[str]:
    """Condition names in display order (``tag="split"``: the fixed conditions that name a weather test set)."""
    return CONDITIONS.ordered(tag)


def get_condition(name: str) -> Condition:
    """The :class:`Condition` registered as ``name``; ValueError listing the known names otherwise."""
    if not isinstance(name, str) or name not in CONDITIONS:
        raise ValueError(f"condition: unknown {name!r}; known: {', '.join(CONDITIONS)}")
    return CONDITIONS.get(name)()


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
    return get_condition(condition).resolve(rain_rate, fog_model, visibility, fog_convention)
