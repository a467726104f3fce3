"""The Fig. 6 robustness sweeps of the reproduction: pose error and communication delay on the
:data:`~opencood_radar.paper.presets.SWEEP_SET` set, each point one cached evaluation per training seed
(the ``wild_setting`` overrides of :func:`opencood_radar.eval.sweeps.sweep_settings`)."""
from __future__ import annotations

from typing import Dict, Tuple

from opencood_radar.eval.sweeps import sweep_settings
from opencood_radar.paper.presets import SWEEP_SET
from opencood_radar.paper.variants import SWEEP_VARIANTS


def run_sweeps(rep, runs: Dict[str, Dict[int, str]], wsets: Dict[str, str]) -> Tuple[dict, dict]:
    """(``{kind: {variant: {value: cell}}}``, ``{kind: {variant: {value: arm}}}``) of the sweeps, both empty
    when the plan skips them or the sweep set was not made. The variants: :data:`SWEEP_VARIANTS` that the plan
    trains, else its first two."""
    p = rep.plan
    sweep, sweep_arms = {}, {}
    if not (p.sweeps and SWEEP_SET in wsets):
        return sweep, sweep_arms
    sv = [v for v in SWEEP_VARIANTS if v in p.variants] or p.variants[:2]
    for kind, values in (("pose", rep.preset.pose_errors), ("latency", rep.preset.latencies_ms)):
        sweep[kind], sweep_arms[kind] = {}, {}
        for v in sv:
            curve, arms = {}, {}
            for val, wild in sweep_settings(kind, values).items():
                recs = [rep.evaluate(v, runs[v][s], f"adver_{SWEEP_SET}", wsets[SWEEP_SET], wild,
                                     step_name=f"sweep_{v}_{kind}_{val:g}", seed=s) for s in rep.seeds]
                arms[val] = rep.arm(recs)
                curve[val] = rep.cell(arms[val])
            sweep[kind][v] = curve
            sweep_arms[kind][v] = arms
    return sweep, sweep_arms
