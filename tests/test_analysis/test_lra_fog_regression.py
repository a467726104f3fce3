"""Regressions found by the LRA-in-fog analysis (docs/analysis/lra_fog.md) in files other helpers own.

Each test fails on the current behaviour and is marked ``xfail(strict=True)``: once the fix lands the test
passes, strict xfail turns that into a failure, and the marker is removed."""
import re

import pytest


def _default_fog_mor() -> float:
    from opencood_radar.weather.convert import resolve

    return float(resolve("fog", None, None, None, None)["visibility"])


def test_default_fog_is_the_lisa_moderate_advection_fog():
    # the fact the captions below must state: the converter's default fog under the default 'lisa' convention
    assert 75.0 < _default_fog_mor() < 85.0


@pytest.mark.xfail(strict=True, reason="reproduce.weather_note says the default fog is ~160 m (the physical "
                                       "convention's MOR); under the default 'lisa' convention it is ~80 m")
def test_reproduce_weather_note_names_the_real_default_fog(tmp_path):
    from opencood_radar.tools.reproduce import Plan, Reproduction

    r = Reproduction(Plan(preset="small", out=str(tmp_path), variants=["where2comm_lr"], weathers=["fog"]),
                     log=lambda *a: None)
    note = r.weather_note()
    stated = [float(x) for x in re.findall(r"~\s*(\d+(?:\.\d+)?)\s*m", note)]
    assert stated, note
    assert all(abs(v - _default_fog_mor()) < 5.0 for v in stated), (note, _default_fog_mor())
