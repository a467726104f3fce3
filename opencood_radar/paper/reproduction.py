"""The paper's protocol (§4) end to end, every step cached (``opencood-radar reproduce``).

Steps (each writes its outputs and a ``done.json`` marker keyed by a hash of its configuration under
``<out>/steps/<step>/``; a rerun skips finished steps and resumes a half-finished training):

1. data: OPV2V-R (``--data_dir``) or, without it, a synthetic stand-in simulated here
   (``<out>/data/opv2v_r/{train,validate,test}``, sparse and dense scenarios), plus a clear-weather
   Adver-City-R-like source (``--adver_dir``, or a second simulated set with other seeds);
2. weather: Adver-City-R-like copies per condition (clear, soft_rain, heavy_rain, fog, fog_rain) made by the
   LISA-style converter (``opencood_radar.weather``: LiDAR and cameras degraded, radar untouched);
3. train: each variant on clear data (``<out>/steps/train_<variant>/run``, an OpenCOOD run folder);
4. eval: clear test split (Table 1) and zero-shot on every weather set, S / D / C (Tables 3, 4, 5);
5. sweeps: pose error 0-0.6 deg/m and latency 0-600 ms on the fog_rain set (Fig. 6);
6. tables (Markdown + CSV) and figures (PNG) under ``<out>/tables`` and ``<out>/figures``.

The rooms: :mod:`~opencood_radar.paper.presets` (how much), :mod:`~opencood_radar.paper.variants` (which models),
:mod:`~opencood_radar.paper.steps` (the cache), :mod:`~opencood_radar.paper.datasets` (data and weather steps),
:mod:`~opencood_radar.paper.runs` (train / eval steps, interval cells), :mod:`~opencood_radar.paper.sweeps`,
:mod:`~opencood_radar.paper.tables`, :mod:`~opencood_radar.paper.claims`, :mod:`~opencood_radar.paper.figures`.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional

from opencood_radar.eval.bootstrap import bootstrap_effect
from opencood_radar.eval.metrics import AP_KEYS, IOU_THRESHOLDS, band_label, range_bands
from opencood_radar.eval.tables import cell_value
from opencood_radar.paper.claims import claims_table, reproduction_claims
from opencood_radar.paper.datasets import DataSteps
from opencood_radar.paper.figures import paper_figures
from opencood_radar.paper.presets import PRESETS, WEATHERS, preset_hypes_dir
from opencood_radar.paper.runs import RunSteps
from opencood_radar.paper.steps import Steps, config_key
from opencood_radar.paper.sweeps import run_sweeps
from opencood_radar.paper.tables import TableNotes, paper_tables, sweep_table
from opencood_radar.paper.presets import with_radar_profile
from opencood_radar.paper.variants import (ALL_VARIANTS, baseline_variants, mdd_variants, radar_only_variants,
                                           variant_hypes)
from opencood_radar.training import resolve_device
from opencood_radar.utils.atomic import atomic_write_text


@dataclass
class Plan:
    preset: str
    out: str
    variants: List[str]
    weathers: List[str] = field(default_factory=lambda: list(WEATHERS))
    data_dir: Optional[str] = None
    adver_dir: Optional[str] = None
    seed: int = 0
    device: str = "cpu"
    epochs: Optional[int] = None
    sweeps: bool = True
    figures: bool = True
    progress: bool = True
    title: str = ""
    seeds: int = 1  # training seeds per variant: seed, seed + 1, ...
    bootstrap: int = 1000  # bootstrap replicates of every interval (0 = none)
    bootstrap_seed: int = 0
    range_edges: Optional[List[float]] = None  # None: the preset's
    split_map: Optional[str] = None  # YAML {scenario: {density, weather}} overriding labels / data_protocol.yaml
    camera_weather: str = "auto"  # auto | on | off: degrade camera images when synthesising weather
    radar_profile: str = "carla"  # the simulator's radar profile of the simulated data (carla | realistic)


def check_plan(plan: Plan) -> None:
    """Refuse an unknown preset, variant or weather and bad counts, naming the flag and the known values."""
    if plan.preset not in PRESETS:
        raise ValueError(f"--preset: unknown {plan.preset!r}; known: {', '.join(PRESETS)}")
    hdir = preset_hypes_dir(PRESETS[plan.preset])
    known = list(ALL_VARIANTS) + baseline_variants(hdir) + mdd_variants(hdir) + radar_only_variants(hdir)
    bad = [v for v in plan.variants if v not in known]
    if bad:
        raise ValueError(f"--variants: unknown {bad}; known: {', '.join(known)}")
    badw = [w for w in plan.weathers if w not in WEATHERS]
    if badw:
        raise ValueError(f"--weathers: unknown {badw}; known: {', '.join(WEATHERS)}")
    if plan.seeds < 1:
        raise ValueError(f"--seeds: expected a count >= 1, got {plan.seeds}")
    if plan.bootstrap < 0:
        raise ValueError(f"--bootstrap: expected a count >= 0, got {plan.bootstrap}")
    if plan.camera_weather not in ("auto", "on", "off"):
        raise ValueError(f"--camera_weather: expected auto, on or off, got {plan.camera_weather!r}")


class Reproduction(DataSteps, RunSteps, TableNotes):
    def __init__(self, plan: Plan, log=print):
        check_plan(plan)
        self.plan, self.log = plan, log
        self.preset = with_radar_profile(PRESETS[plan.preset], plan.radar_profile)  # in the data steps' keys
        self.seeds = [plan.seed + k for k in range(plan.seeds)]
        self.range_edges = list(plan.range_edges) if plan.range_edges else (
            list(self.preset.range_edges) if self.preset.range_edges else None)
        range_bands(self.range_edges)  # validate early
        self.split_map_key = None
        if plan.split_map:
            from opencood_radar.data.layout import read_split_map

            self.split_map_key = config_key(read_split_map(plan.split_map))  # errors name the file and key
        if self.preset.sim is None and not plan.data_dir:
            raise ValueError(f"--preset {plan.preset} runs on the real datasets: give --data_dir (OPV2V-R root)")
        self.hypes_dir = preset_hypes_dir(self.preset)
        self.steps = Steps(plan.out, log)
        self.device = resolve_device(plan.device)
        self.hypes = {v: variant_hypes(v, self.hypes_dir, self.preset.geometry) for v in plan.variants}
        self._models: Dict[str, Any] = {}
        self._stats: Dict[str, dict] = {}
        self.timing: Dict[str, float] = {}
        self.routes: List[str] = []  # how the weather sets were obtained (run log and table notes)
        self.set_keys: Dict[str, str] = {}  # set name -> key of its scenario selection (label route)

    def interval_cells(self, clear_all, zero_all, weathers) -> dict:
        """Every interval cell of the tables: ``t1`` (clear test, per AP key), ``zero_shot`` (per weather and
        split), ``pooled`` (AP@0.5 / 0.7 over every weather set, and mean latency), ``ranges`` (per band),
        ``bands`` (their labels) and ``pooled_arms`` (the claims' input)."""
        p = self.plan
        ious = dict(zip(AP_KEYS, IOU_THRESHOLDS))
        t1_cells = {v: {k: self.cell(self.arm(clear_all[v]), thr) for k, thr in ious.items()} for v in p.variants}
        zs_cells = {v: {w: {t: self.cell(self.arm(zero_all[v][w], t)) for t in ("S", "D", "C")} for w in weathers}
                    for v in p.variants}
        pooled_arms = {v: self.pooled_arm(zero_all[v]) for v in p.variants}
        pooled = {}
        for v in p.variants:
            lats = [r.get("latency_ms") for recs in zero_all[v].values() for r in recs if r.get("latency_ms") is not None]
            pooled[v] = {"ap_50": self.cell(pooled_arms[v], 0.5), "ap_70": self.cell(pooled_arms[v], 0.7),
                         "latency_ms": sum(lats) / len(lats) if lats else None}
        bands = [band_label(b) for b in range_bands(self.range_edges)]
        range_cells = {v: {w: {b: self.cell(self.arm(zero_all[v][w], "C", b)) for b in bands} for w in weathers}
                       for v in p.variants}
        return {"t1": t1_cells, "zero_shot": zs_cells, "pooled_arms": pooled_arms, "pooled": pooled,
                "ranges": range_cells, "bands": bands}

    def fog_effects(self, zero_all, weathers) -> dict:
        """Fog - clear AP@0.5 per variant, paired over the source scenarios (empty without both sets)."""
        p = self.plan
        fog_effect = {}
        fog_name = "fog" if "fog" in weathers else ("fog_rain" if "fog_rain" in weathers else None)
        if fog_name and "clear" in weathers:
            for v in p.variants:
                a, b = self.arm(zero_all[v]["clear"]), self.arm(zero_all[v][fog_name])
                if a and b:
                    fog_effect[v] = bootstrap_effect(a, b, "diff", n=p.bootstrap, seed=p.bootstrap_seed)
        return fog_effect

    def run(self) -> Dict[str, Any]:
        t_start = time.time()
        p = self.plan
        tables_dir, fig_dir = os.path.join(p.out, "tables"), os.path.join(p.out, "figures")
        os.makedirs(tables_dir, exist_ok=True)
        os.makedirs(fig_dir, exist_ok=True)
        opv2v, adver_src = self.data()
        wsets = self.weather_sets(adver_src)
        for line in self.routes:
            self.log(f"[weather] {line}")
        runs = {v: {s: self.train(v, opv2v, s) for s in self.seeds} for v in p.variants}
        first = {v: runs[v][self.seeds[0]] for v in p.variants}
        clear_all = {v: [self.evaluate(v, runs[v][s], "opv2v_test", os.path.join(opv2v, "test"), seed=s)
                         for s in self.seeds] for v in p.variants}
        zero_all = {v: {w: [self.evaluate(v, runs[v][s], f"adver_{w}", wsets[w], seed=s) for s in self.seeds]
                        for w in p.weathers if w in wsets} for v in p.variants}
        clear = {v: clear_all[v][0] for v in p.variants}
        zero = {v: {w: recs[0] for w, recs in zero_all[v].items()} for v in p.variants}
        weathers = [w for w in p.weathers if w in wsets]
        cells = self.interval_cells(clear_all, zero_all, weathers)
        tables, t3_res = paper_tables(self, wsets, weathers, cells)
        files = []
        sweep, sweep_arms = run_sweeps(self, runs, wsets)
        if sweep:
            tables["fig6_sweeps"] = sweep_table(self, sweep)
        fog_effect = self.fog_effects(zero_all, weathers)
        claim_rows = reproduction_claims(self, zero_all, cells["pooled_arms"], sweep_arms, clear_all, weathers)
        tables["claims"] = claims_table(claim_rows)
        if len(self.seeds) > 1:
            tables["seeds"] = self.seeds_table(clear_all, zero_all, weathers)
        for k, t in tables.items():
            files += t.write(os.path.join(tables_dir, k))
        if p.figures:
            pts = {v: {w: {t: cell_value(c) for t, c in d.items()} for w, d in ws.items()}
                   for v, ws in t3_res.items()}
            curves = {k: {v: {x: cell_value(c) for x, c in cv.items()} for v, cv in d.items()}
                      for k, d in sweep.items()}
            files += paper_figures(self, fig_dir, opv2v, wsets, first, curves, pts)
        all_md = "\n".join(t.markdown() for t in tables.values())
        atomic_write_text(os.path.join(tables_dir, "all_tables.md"), all_md)
        wall = time.time() - t_start
        return {"tables": tables, "files": files, "wall_seconds": wall, "steps_ran": list(self.steps.ran),
                "steps_cached": list(self.steps.cached), "clear": clear, "zero_shot": zero,
                "pooled": cells["pooled"], "sweeps": sweep, "markdown": all_md,
                "cells": {"table1": cells["t1"], "zero_shot": cells["zero_shot"], "ranges": cells["ranges"]},
                "claims": claim_rows, "routes": list(self.routes), "seeds": list(self.seeds),
                "fog_effect": fog_effect, "interval_note": self.interval_note()}
