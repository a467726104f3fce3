"""The CONDITIONS registry: one class per weather condition, one list of weather names everywhere."""
import sys

import numpy as np
import pytest

from opencood_radar.errors import RegistryError
from opencood_radar.registry import CONDITIONS, Registry
from opencood_radar.weather import augment_camera, augment_lidar
from opencood_radar.weather.conditions import Condition, get_condition, names, resolve

NEW_CONDITION = '''
from opencood_radar.weather.conditions.rain import Rain


class Drizzle(Rain):
    """Rain at 2 mm/h."""

    name = "drizzle"
    label = "Drizzle"
    preset = 2.0
'''


def test_names_order_and_split_tag():
    assert list(CONDITIONS) == ["clear", "soft_rain", "heavy_rain", "rain", "fog", "fog_rain"]
    assert names("split") == ["clear", "soft_rain", "heavy_rain", "fog", "fog_rain"]
    assert CONDITIONS.location("fog") == "opencood_radar.weather.conditions.fog:Fog"


def test_every_condition_is_one_class_named_as_registered():
    for name in CONDITIONS:
        cls = CONDITIONS.get(name)
        assert issubclass(cls, Condition) and cls.name == name and cls.label
        assert cls.__module__ == "opencood_radar.weather.conditions." + name
        assert resolve(name, 5.0 if name == "rain" else None)["condition"] == name


def test_one_list_of_weather_names():
    from opencood_radar.bench.weather_reference import BENCH_CONDITIONS
    from opencood_radar.data.layout import WEATHERS
    from opencood_radar.eval.tables import WEATHER_LABELS
    assert WEATHERS == ("clear", "soft_rain", "heavy_rain", "fog", "fog_rain", "glare")
    assert WEATHER_LABELS == {"clear": "Clear", "soft_rain": "Soft Rain", "heavy_rain": "Heavy Rain", "fog": "Fog",
                              "fog_rain": "Fog+Rain"}
    assert BENCH_CONDITIONS == tuple(names("split"))


def test_unknown_condition_lists_the_registry():
    for bad in ("snow", None, ["fog"]):
        with pytest.raises(ValueError, match="known: clear, soft_rain, heavy_rain, rain, fog, fog_rain"):
            get_condition(bad)


def test_lazy_locations_import_on_first_use():
    reg = Registry("thing", locations={"a": "opencood_radar.weather.conditions.fog:Fog"})
    assert reg.names() == ["a"] and "a" in reg and reg.get("a").name == "fog"
    with pytest.raises(RegistryError, match="package.module:Name"):
        reg.register_location("b", "no_colon")
    with pytest.raises(RegistryError, match="registered thing names: a"):
        reg.get("zzz")


def test_a_new_weather_effect_is_one_file_and_one_registration(tmp_path, monkeypatch):
    """The worked example of docs/extending.md: a file with one class, one register_location line."""
    (tmp_path / "my_drizzle.py").write_text(NEW_CONDITION)
    monkeypatch.syspath_prepend(str(tmp_path))
    saved = (dict(CONDITIONS._locations), dict(CONDITIONS._tags), list(CONDITIONS._order), dict(CONDITIONS._items))
    try:
        CONDITIONS.register_location("drizzle", "my_drizzle:Drizzle", tags=("split",))
        assert resolve("drizzle")["rain_rate"] == 2.0
        pts = np.array([[10.0, 0.0, 0.0, 0.5], [30.0, 5.0, 0.0, 0.2]], np.float32)
        out, labels = augment_lidar(pts, "drizzle", seed=1)
        ref = augment_lidar(pts, "rain", rain_rate=2.0, seed=1)
        assert np.array_equal(out, ref[0]) and np.array_equal(labels, ref[1])
        img = np.full((8, 8, 3), 100, np.uint8)
        assert np.array_equal(augment_camera(img, "drizzle", seed=0),
                              augment_camera(img, "rain", rain_rate=2.0, seed=0))
        assert "drizzle" in names("split")
    finally:
        CONDITIONS._locations, CONDITIONS._tags, CONDITIONS._order, CONDITIONS._items = saved
        sys.modules.pop("my_drizzle", None)
    assert "drizzle" not in CONDITIONS
