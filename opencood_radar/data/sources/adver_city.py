"""Adver-City(-R) labels: object classes of its frame yamls (``class`` per object; pedestrians under
``walkers``) and the hypes ``classes:`` list. Its folder layout (nested run folders, ``<ts>_lidar.ply``) is
indexed by :mod:`opencood_radar.data.layout`; its LiDAR is read by :mod:`opencood_radar.data.io.ply`."""
from __future__ import annotations

from typing import Tuple

from opencood_radar.errors import ConfigError

#: object classes of Adver-City frame yamls (``class`` per object; pedestrians under ``walkers``, class ``walker``)
OBJECT_CLASSES = ("car", "van", "truck", "motorcycle", "bicycle", "pedestrian")
_CLASS_ALIASES = {"walker": "pedestrian"}


def object_class(obj: dict) -> str:
    """Class of one object of a frame yaml: its ``class`` (``walker`` -> ``pedestrian``); ``car`` when the
    object has none (OPV2V labels only cars)."""
    c = obj.get("class", "car") if isinstance(obj, dict) else "car"
    c = str(c)
    return _CLASS_ALIASES.get(c, c)


def parse_classes(value, where: str = "classes") -> Tuple[str, ...]:
    """``classes:`` of the hypes (a list of :data:`OBJECT_CLASSES`; default ``[car]``, the paper's)."""
    if value is None:
        return ("car",)
    if isinstance(value, str) or not isinstance(value, (list, tuple)) or not value:
        raise ConfigError(f"{where}: expected a non-empty list of {list(OBJECT_CLASSES)}, got {value!r}")
    out = []
    for v in value:
        c = _CLASS_ALIASES.get(str(v), str(v))
        if c not in OBJECT_CLASSES:
            raise ConfigError(f"{where}: unknown class {v!r}; expected some of {list(OBJECT_CLASSES)}")
        if c not in out:
            out.append(c)
    return tuple(out)


def frame_objects(meta: dict, classes=("car",)) -> dict:
    """``{id: object}`` of one frame yaml whose class is in ``classes``: ``vehicles`` and, when
    ``pedestrian`` is asked for, ``walkers``. With the default (cars) and no ``class`` labels the
    ``vehicles`` mapping itself is returned (OPV2V)."""
    veh = meta.get("vehicles") or {}
    want = set(classes)
    if want == {"car"} and not any(isinstance(o, dict) and "class" in o for o in veh.values()):
        return veh
    out = {k: o for k, o in veh.items() if object_class(o) in want}
    if "pedestrian" in want:
        for k, o in (meta.get("walkers") or {}).items():
            if isinstance(o, dict) and object_class(dict(o, **{"class": o.get("class", "walker")})) in want:
                out[k] = o
    return out
