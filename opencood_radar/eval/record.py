"""The ``eval.yaml`` record of one evaluation: the APs with their bootstrap intervals over scenarios, per split and
range band, the communication rate and the model latency.
"""
from __future__ import annotations

from typing import Any, Dict, Optional, Sequence

import numpy as np

from opencood_radar.eval.bootstrap import bootstrap_ap
from opencood_radar.eval.metrics import AP_KEYS, IOU_THRESHOLDS
from opencood_radar.eval.tables import few_scenarios_text
from opencood_radar.utils.atomic import atomic_write_text
from opencood_radar.utils.safe_yaml import dump_yaml


#: the ``units`` header of every ``eval.yaml``: APs are fractions in the file, per cent where a person reads them
UNITS = {"ap": "fraction in [0, 1] (ap_XX, ap_XX_ci; the terminal and the tables print x 100 with %)",
         "comm_rate": "fraction in [0, 1]: collaborators' BEV cells sent / all their cells",
         "latency_ms": "milliseconds"}


def _r6(v) -> Optional[float]:
    return None if v is None or not np.isfinite(v) else round(float(v), 6)


def ap_with_interval(scen_stats: Dict[str, dict], n: int, seed: int, level: float = 0.95,
                     global_sort: bool = False, keys: Sequence[str] = AP_KEYS) -> Dict[str, Any]:
    """``{ap_XX: value, ap_XX_ci: [lo, hi], gt: count}`` of one split's scenario stats (bootstrap over
    scenarios; the value is OpenCOOD's AP of the scenarios in dataset order, None without GT). With fewer than
    ``MIN_SCENARIOS`` scenarios the interval is ``[null, null]`` and ``ci_note`` says why (the one rule of every
    printer: :func:`opencood_radar.eval.tables.few_scenarios_text`)."""
    out: Dict[str, Any] = {}
    few = few_scenarios_text(len(scen_stats)) if scen_stats else None
    for k in keys:
        thr = IOU_THRESHOLDS[AP_KEYS.index(k)]
        b = bootstrap_ap(scen_stats, thr, n=n, seed=seed, level=level, global_sort=global_sort)
        out[k] = _r6(b["value"])
        out[f"{k}_ci"] = [None, None] if few else [_r6(b["lo"]), _r6(b["hi"])]
    if few:
        out["ci_note"] = few
    out["gt"] = int(sum(st[IOU_THRESHOLDS[0]]["gt"] for st in scen_stats.values()))
    return out


def eval_record(result: Dict[str, Any], bootstrap: int = 1000, bootstrap_seed: int = 0, level: float = 0.95,
                **meta) -> Dict[str, Any]:
    """The ``eval.yaml`` content: top-level ``ap_30/ap_50/ap_70`` of the combined split (OpenCOOD's keys)
    with ``ap_XX_ci: [lo, hi]`` (``level`` bootstrap interval over scenarios, ``bootstrap`` replicates,
    seeded; 0 = none), ``comm_rate`` (mean over frames), ``latency_ms`` (mean model forward), per-split APs
    with their intervals, ``ranges`` (per split and range band: AP, interval, GT count), ``bootstrap``
    (the settings and the resampling unit) and ``meta``."""
    c = result["splits"]["C"]
    rec: Dict[str, Any] = {k: round(float(c[k]), 6) for k in AP_KEYS}
    scen = result.get("scenario_stats") or {}
    gs = bool(result.get("global_sort", False))
    cis: Dict[str, Dict[str, Any]] = {}
    if bootstrap and scen:
        for tag, st in scen.items():
            cis[tag] = ap_with_interval(st, bootstrap, bootstrap_seed, level, gs)
        for k in AP_KEYS:
            rec[f"{k}_ci"] = list(cis["C"][f"{k}_ci"])
        if "ci_note" in cis["C"]:
            rec["ci_note"] = cis["C"]["ci_note"]
    rec["comm_rate"] = round(float(result["comm_rate"]), 6)
    lat = float(result["latency_ms"])
    rec["latency_ms"] = None if np.isnan(lat) else round(lat, 3)
    rec["frames"] = int(result["frames"])
    rec["units"] = dict(UNITS)
    splits = {}
    for t, s in result["splits"].items():
        d = {k: (round(float(v), 6) if k in AP_KEYS else int(v)) for k, v in s.items()}
        if t in cis:
            for k in AP_KEYS:
                d[f"{k}_ci"] = list(cis[t][f"{k}_ci"])
            d["scenarios"] = len(scen[t])
            if "ci_note" in cis[t]:
                d["ci_note"] = cis[t]["ci_note"]
        splits[t] = d
    rec["splits"] = splits
    rng = result.get("range_stats") or {}
    if rng:
        rec["ranges"] = {t: {b: ap_with_interval(st, bootstrap if bootstrap else 0, bootstrap_seed, level, gs)
                             for b, st in bands.items()} for t, bands in rng.items()}
    if scen:
        rec["bootstrap"] = {"replicates": int(bootstrap), "seed": int(bootstrap_seed), "level": float(level),
                            "unit": result.get("resample_unit", "scenario"),
                            "method": "percentile, scenarios drawn with replacement"}
    rec.update(meta)
    return rec


def write_eval_yaml(path: str, record: Dict[str, Any]) -> None:
    atomic_write_text(path, dump_yaml(record, sort_keys=False))
