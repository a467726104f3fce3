"""Regressions found by the LRA-in-fog analysis (docs/analysis/lra_fog.md) in files other helpers own.

Each test failed on the behaviour before its fix (they were written as ``xfail(strict=True)`` first)."""
import re

import pytest


def _default_fog_mor() -> float:
    from opencood_radar.weather.conditions import resolve

    return float(resolve("fog", None, None, None, None)["visibility"])


def test_default_fog_is_the_lisa_moderate_advection_fog():
    # the fact the captions below must state: the converter's default fog under the default 'lisa' convention
    assert 75.0 < _default_fog_mor() < 85.0


def test_reproduce_weather_note_names_the_real_default_fog(tmp_path):
    from opencood_radar.paper.reproduction import Plan, Reproduction

    r = Reproduction(Plan(preset="small", out=str(tmp_path), variants=["where2comm_lr"], weathers=["fog"]),
                     log=lambda *a: None)
    note = r.weather_note()
    stated = [float(x) for x in re.findall(r"~\s*(\d+(?:\.\d+)?)\s*m", note)]
    assert stated, note
    assert all(abs(v - _default_fog_mor()) < 5.0 for v in stated), (note, _default_fog_mor())


def _scen(rng, n_scen: int, quality: float) -> dict:
    """Scenario stats of one hand-made 'model': per scenario 10 GT, 12 detections, each a TP with
    probability ``quality`` (scores descending)."""
    out = {}
    for k in range(n_scen):
        tp = (rng.random(12) < quality).astype(int).tolist()
        rec = {"tp": tp, "fp": [1 - t for t in tp], "gt": 10, "score": sorted(rng.random(12).tolist(), reverse=True)}
        out[f"scene_{k:02d}"] = {0.3: dict(rec), 0.5: dict(rec), 0.7: dict(rec)}
    return out


def test_effect_of_identical_arms_is_exactly_zero_with_several_seeds():
    import numpy as np

    from opencood_radar.eval.bootstrap import bootstrap_effect

    rng = np.random.default_rng(0)
    seeds = [_scen(rng, 6, 0.3), _scen(rng, 6, 0.8)]  # two training seeds of very different quality
    eff = bootstrap_effect(seeds, list(seeds), "diff", 0.5, n=200, seed=0)
    assert eff["value"] == 0.0
    # the same models on the same scenarios: every replicate's difference is 0
    assert eff["lo"] == 0.0 and eff["hi"] == 0.0, eff
