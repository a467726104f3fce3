"""The paper's result tables (Tables 1, 3-6): variant labels, AP cell formatting, and a :class:`Table` rendered
as GitHub Markdown or CSV. AP values are fractions in [0, 1] in files; every printer shows per cent (tables say
"AP in %" in their title, the terminal writes the % sign). One rule for intervals: fewer than ``MIN_SCENARIOS``
scenarios get none, and the cell says so (``[2 scenarios: no interval]``), in tables and terminal alike.
"""
from __future__ import annotations

import csv
import io
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from opencood_radar.eval.bootstrap import MIN_SCENARIOS
from opencood_radar.eval.metrics import AP_KEYS
from opencood_radar.registry import CONDITIONS
from opencood_radar.utils.atomic import atomic_write_text

VARIANT_LABELS = {
    "bm2cp_lc": "BM2CP (LiDAR-camera)",
    "bm2cp_rc": "BM2CP-RC",
    "bm2cp_rca": "BM2CP-RCA",
    "where2comm_l": "Where2comm (LiDAR)",
    "where2comm_lr": "Where2comm-LR",
    "where2comm_lra": "Where2comm-LRA",
    "bm2cp_rc_a": "RC + A",
    "bm2cp_rc_vel_a": "RC + Vel + A",
    "where2comm_lr_a": "LR + A",
    "where2comm_lr_vel_a": "LR + Vel + A",
    "where2comm_r": "Where2comm-R (radar)",
    "where2comm_r_a": "Where2comm-R+A (radar)",
    "attfuse_lr_mdd": "AttFuse w/MDD (LiDAR-radar)",
    "slimcomm_lr": "SlimComm* (LiDAR-radar)",
    "scope_l": "Scope (LiDAR)",
    "scope_lr": "Scope (LiDAR-radar)",
}
# baselines built from their paper's abstract only (Table 4 marks them with * and says so)
SPEC_FROM_ABSTRACT = ("slimcomm_lr",)
# Table 4 baselines: Where2comm with another registered fuser (where2comm_<l|lr>_<fuser>)
FUSER_LABELS = {"attfuse": "AttFuse", "fcooper": "F-Cooper", "s_adafusion": "S-AdaFusion"}
for _f, _name in FUSER_LABELS.items():
    VARIANT_LABELS[f"where2comm_l_{_f}"] = f"{_name} (LiDAR)"
    VARIANT_LABELS[f"where2comm_lr_{_f}"] = f"{_name} (LiDAR-radar)"
VARIANT_MODALITY = {
    "bm2cp_lc": "LiDAR-camera", "bm2cp_rc": "radar-camera", "bm2cp_rca": "radar-camera",
    "where2comm_l": "LiDAR", "where2comm_lr": "LiDAR-radar", "where2comm_lra": "LiDAR-radar",
    "bm2cp_rc_a": "radar-camera", "bm2cp_rc_vel_a": "radar-camera",
    "where2comm_lr_a": "LiDAR-radar", "where2comm_lr_vel_a": "LiDAR-radar",
    "where2comm_r": "radar", "where2comm_r_a": "radar",
}
for _f in FUSER_LABELS:
    VARIANT_MODALITY[f"where2comm_l_{_f}"] = "LiDAR"
    VARIANT_MODALITY[f"where2comm_lr_{_f}"] = "LiDAR-radar"
VARIANT_MODALITY["attfuse_lr_mdd"] = "LiDAR-radar"
VARIANT_MODALITY["slimcomm_lr"] = "LiDAR-radar"
VARIANT_MODALITY["scope_l"] = "LiDAR"
VARIANT_MODALITY["scope_lr"] = "LiDAR-radar"
WEATHER_LABELS = {w: CONDITIONS.get(w).label for w in CONDITIONS.ordered("split")}  # Clear, Soft Rain, ..., Fog+Rain
# Table 5: (label, variant, Vel, A, Temp)
ABLATION_ROWS = (
    ("LC (LiDAR-camera baseline)", "bm2cp_lc", False, False, False),
    ("RC (radar-camera)", "bm2cp_rc", False, False, False),
    ("RC + A", "bm2cp_rc_a", False, True, False),
    ("RC + Vel + A", "bm2cp_rc_vel_a", True, True, False),
    ("RCA (Full Model)", "bm2cp_rca", True, True, True),
)


def label(variant: str) -> str:
    return VARIANT_LABELS.get(variant, variant)


def fmt_ap(v) -> str:
    """Fraction -> percentage with two decimals; missing -> ``n/a``."""
    if v is None or (isinstance(v, float) and np.isnan(v)):
        return "n/a"
    return f"{100.0 * float(v):.2f}"


def fmt_ap_ci(v, ci=None) -> str:
    """``61.63 [52.10, 70.02]`` (percentages) from a fraction and its ``[lo, hi]`` interval; without an
    interval just the value."""
    if v is None or (isinstance(v, float) and np.isnan(v)):
        return "n/a"
    if not ci or ci[0] is None or ci[1] is None or any(np.isnan(float(c)) for c in ci):
        return fmt_ap(v)
    return f"{fmt_ap(v)} [{fmt_ap(ci[0])}, {fmt_ap(ci[1])}]"


def few_scenarios_text(n) -> Optional[str]:
    """``"2 scenarios: no interval"`` below ``MIN_SCENARIOS`` scenarios, else None (the one rule of every printer)."""
    if n is None or int(n) >= MIN_SCENARIOS:
        return None
    return f"{int(n)} scenario{'s' if int(n) != 1 else ''}: no interval"


def fmt_pct_ci(v, ci=None, scenarios=None) -> str:
    """The terminal's AP: ``61.63 % [52.10, 70.02]``, ``1.44 % [1 scenario: no interval]`` or ``61.63 %``."""
    if v is None or (isinstance(v, float) and np.isnan(v)):
        return "n/a"
    few = few_scenarios_text(scenarios)
    if few:
        return f"{fmt_ap(v)} % [{few}]"
    txt = fmt_ap_ci(v, ci)
    head, sep, tail = txt.partition(" [")
    return f"{head} %{sep}{tail}"


def fmt_split_aps(s: Dict[str, Any]) -> str:
    """``AP@0.3 x % [lo, hi]  AP@0.5 ...  AP@0.7 ...`` of one split of an ``eval.yaml`` record."""
    return "  ".join(f"AP@0.{k[-2]} {fmt_pct_ci(s.get(k), s.get(f'{k}_ci'), s.get('scenarios'))}" for k in AP_KEYS)


def fmt_cell(v) -> str:
    """A table cell: a float (fraction) as ``fmt_ap``; an interval dict ``{value, lo, hi}`` (as
    :func:`opencood_radar.eval.bootstrap.bootstrap_ap` returns) as ``AP [lo, hi]``, with ``+- std`` of the
    per-seed APs when several seeds were pooled (``AP +- std [lo, hi]``)."""
    if isinstance(v, dict):
        val = v.get("value")
        if val is None or not np.isfinite(val):
            return "n/a"
        few = few_scenarios_text(v.get("n_scenarios"))
        if few and v.get("n", 0):
            return f"{fmt_ap(val)} [{few}]"
        txt = fmt_ap_ci(val, (v.get("lo"), v.get("hi")))
        if v.get("std") is not None and int(v.get("n_seeds", 1) or 1) > 1:
            head, _, tail = txt.partition(" [")
            txt = f"{head} +- {100.0 * float(v['std']):.2f}" + (f" [{tail}" if tail else "")
        return txt
    return fmt_ap(v)


def cell_value(v) -> Optional[float]:
    """The point value of a cell (float or interval dict)."""
    if isinstance(v, dict):
        v = v.get("value")
    return None if v is None or not np.isfinite(float(v)) else float(v)


def fmt_ms(v) -> str:
    if v is None or (isinstance(v, float) and np.isnan(v)):
        return "n/a"
    return f"{float(v):.1f}"


class Table:
    """A titled grid of strings, rendered as GitHub Markdown or CSV."""

    def __init__(self, title: str, header: Sequence[str], rows: Sequence[Sequence[str]], note: str = ""):
        self.title, self.header, self.rows, self.note = title, list(header), [list(r) for r in rows], note
        for r in self.rows:
            if len(r) != len(self.header):
                raise ValueError(f"table {title!r}: row {r} has {len(r)} cells, header has {len(self.header)}")

    def markdown(self) -> str:
        out = [f"### {self.title}", ""]
        out.append("| " + " | ".join(self.header) + " |")
        out.append("|" + "|".join(["---"] + [":---:"] * (len(self.header) - 1)) + "|")
        out += ["| " + " | ".join(r) + " |" for r in self.rows]
        if self.note:
            out += ["", self.note]
        return "\n".join(out) + "\n"

    def csv(self) -> str:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(self.header)
        w.writerows(self.rows)
        return buf.getvalue()

    def write(self, stem: str) -> List[str]:
        """Write ``<stem>.md`` and ``<stem>.csv`` atomically; returns both paths."""
        atomic_write_text(stem + ".md", self.markdown())
        atomic_write_text(stem + ".csv", self.csv())
        return [stem + ".md", stem + ".csv"]


def table1(results: Dict[str, Dict[str, float]], variants: Sequence[str], note: str = "") -> Table:
    """Table 1: clear test set, ``results[variant] = {ap_30, ap_50, ap_70}`` (combined split)."""
    rows = [[label(v)] + [fmt_cell(results.get(v, {}).get(k)) for k in AP_KEYS] for v in variants]
    return Table("Table 1: clear weather (OPV2V-R test split, combined), AP in %", ["Model Variant", "AP@0.3", "AP@0.5", "AP@0.7"],
                 rows, note)


def table3(results: Dict[str, Dict[str, Dict[str, float]]], variants: Sequence[str], weathers: Sequence[str],
           note: str = "") -> Table:
    """Table 3: zero-shot AP@0.5, ``results[variant][weather] = {"S": ap, "D": ap}`` -> cells ``S / D``."""
    rows = []
    for w in weathers:
        row = [WEATHER_LABELS.get(w, w)]
        for v in variants:
            cell = results.get(v, {}).get(w, {})
            row.append(f"{fmt_cell(cell.get('S'))} / {fmt_cell(cell.get('D'))}")
        rows.append(row)
    return Table("Table 3: zero-shot AP@0.5 (%) on the Adver-City-R-like sets (S / D)",
                 ["Weather"] + [f"{label(v)} S/D" for v in variants], rows, note)


def table_ranges(results: Dict[str, Dict[str, Dict[str, Any]]], variants: Sequence[str], weathers: Sequence[str],
                 bands: Sequence[str], note: str = "") -> Table:
    """Zero-shot AP@0.5 by range: ``results[variant][weather][band]`` (combined split; detections and GT both
    restricted to the band of BEV centre distance from the ego, matched within it)."""
    rows = []
    for v in variants:
        for w in weathers:
            cells = results.get(v, {}).get(w, {})
            rows.append([label(v), WEATHER_LABELS.get(w, w)] + [fmt_cell(cells.get(b)) for b in bands])
    return Table("Table 3 by range: zero-shot AP@0.5 (%, combined split) per band of distance from the ego",
                 ["Model", "Weather"] + [f"{b} m" for b in bands], rows, note)


def table4(results: Dict[str, Dict[str, float]], variants: Sequence[str], note: str = "") -> Table:
    """Table 4 (our variants): combined split AP@0.5 / AP@0.7 and mean model latency (ms)."""
    rows = [[label(v), VARIANT_MODALITY.get(v, "?"), fmt_cell(results.get(v, {}).get("ap_50")),
             fmt_cell(results.get(v, {}).get("ap_70")), fmt_ms(results.get(v, {}).get("latency_ms"))] for v in variants]
    return Table("Table 4: Adver-City-R-like, combined split (all weathers pooled), AP in %",
                 ["Method", "Modality", "AP@0.5", "AP@0.7", "Latency (ms)"], rows, note)


def table5(results: Dict[str, float], note: str = "", flags: Optional[Dict[str, Sequence[bool]]] = None) -> Table:
    """Table 5: ablation of the radar-camera pipeline, ``results[variant] = AP@0.5`` (rows of ABLATION_ROWS).

    ``flags[variant] = (Vel, A, Temp)`` as read from the configs actually trained; rows without flags show
    the paper's nominal marks."""
    ck = lambda b: "x" if b else ""  # noqa: E731
    flags = flags or {}
    rows = []
    for name, v, vel, a, temp in ABLATION_ROWS:
        vel, a, temp = flags.get(v, (vel, a, temp))
        rows.append([name, ck(vel), ck(a), ck(temp), fmt_cell(results.get(v))])
    return Table("Table 5: ablation (AP@0.5 in %, combined split, all weathers pooled)",
                 ["Variant", "Vel", "A", "Temp", "AP@0.5"], rows, note)


def table6(results: Dict[str, Dict[str, float]], variants: Sequence[Sequence[str]], note: str = "") -> Table:
    """Table 6: TruckScenes PP family, ``results[name] = {clear, foggy, latency_ms}``; ``variants`` = (name, label)."""
    rows = [[lab, fmt_cell(results.get(n, {}).get("clear")), fmt_cell(results.get(n, {}).get("foggy")),
             fmt_ms(results.get(n, {}).get("latency_ms"))] for n, lab in variants]
    return Table("Table 6: MAN TruckScenes (single vehicle, car, AP@0.5 in %)",
                 ["Model Variant", "Clear/Overcast", "Foggy", "Latency (ms)"], rows, note)
