"""Printing, machine description and the targets table of ``opencood-radar bench``."""
from __future__ import annotations

import os
import platform
import sys
from typing import Dict, List
from .common import (TARGET_DOPPLER_OVERHEAD, TARGET_GETITEM_COLD, TARGET_LOADER_WAIT, TARGET_OFFICIAL_STEP,
                     TARGET_VOXELISER_RATIO)


# --------------------------------------------------------------------------------------------
# printing, machine, targets
# --------------------------------------------------------------------------------------------
def _fmt(v) -> str:
    if isinstance(v, bool):
        return "yes" if v else "NO"
    if isinstance(v, float):
        return f"{v:.3g}" if abs(v) < 1000 else f"{v:,.0f}"
    if isinstance(v, int) and abs(v) >= 10000:
        return f"{v:,}"
    return str(v)


def format_table(title: str, rows: List[Dict]) -> str:
    """A Markdown table of ``rows`` (union of their keys, in first-seen order) under ``## title``."""
    if not rows:
        return ""
    keys: List[str] = []
    for r in rows:
        for k in r:
            if k not in keys:
                keys.append(k)
    widths = {k: max(len(k), *(len(_fmt(r.get(k, ""))) for r in rows)) for k in keys}
    lines = [f"\n## {title}", "| " + " | ".join(k.ljust(widths[k]) for k in keys) + " |",
             "|" + "|".join("-" * (widths[k] + 2) for k in keys) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r.get(k, "")).ljust(widths[k]) for k in keys) + " |")
    return "\n".join(lines)


def print_table(title: str, rows: List[Dict]) -> None:
    text = format_table(title, rows)
    if text:
        print(text, flush=True)


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def describe_machine(device: str, threads: int) -> Dict:
    import torch

    info = {"cpu": _cpu_model(), "nproc": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
            else os.cpu_count(), "loadavg_1m": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
            "python": platform.python_version(), "torch": torch.__version__, "torch_threads": threads,
            "platform": platform.platform()}
    try:
        import spconv

        info["spconv"] = getattr(spconv, "__version__", "?")
    except Exception:
        info["spconv"] = "not installed"
    if device == "cuda" and torch.cuda.is_available():
        info["gpu"] = torch.cuda.get_device_name(0)
    return info


def evaluate_targets(results: Dict) -> List[Dict]:
    """The speed targets with the measured figure and whether each is met (only for the sections that ran)."""
    out = []
    vox = results.get("voxeliser") or {}
    if "max_ratio" in vox:
        r = vox["max_ratio"]
        row = {"target": f"voxeliser: ours/spconv time <= {TARGET_VOXELISER_RATIO} at every size (worst: "
                         f"{vox.get('max_ratio_at', '?')})", "measured": r,
               "met": r <= TARGET_VOXELISER_RATIO and bool(vox.get("all_voxel_sets_equal", True))}
        if "max_cpu_ratio" in vox:
            row["cpu time ratio"] = vox["max_cpu_ratio"]
        out.append(row)
    elif "voxeliser" in results and "error" not in vox:
        out.append({"target": f"voxeliser: ours/spconv time <= {TARGET_VOXELISER_RATIO} at every size",
                    "measured": "no spconv", "met": "not measured"})
    models = results.get("models") or {}
    for k, v in (models.get("ratios") or {}).items():
        row = {"target": f"models: {k} <= {TARGET_DOPPLER_OVERHEAD}", "measured": v,
               "met": v <= TARGET_DOPPLER_OVERHEAD}
        for col, src in (("cpu time ratio", "ratios_cpu"), ("same input", "ratios_same_input")):
            v2 = (models.get(src) or {}).get(k)
            if v2 is not None:
                row[col] = v2
        out.append(row)
    data = results.get("data") or {}
    if "getitem_cold_samples_per_s" in data:
        v = data["getitem_cold_samples_per_s"]
        prof = data.get("radar_profile", "simulator default")
        out.append({"target": f"data: __getitem__ cold >= {TARGET_GETITEM_COLD} samples/s on one core (paper geometry, "
                              f"5 CAVs, {prof} radar)", "measured": v, "met": v >= TARGET_GETITEM_COLD})
        if "getitem_cold_realistic_samples_per_s" in data:
            v = data["getitem_cold_realistic_samples_per_s"]
            out.append({"target": f"data: __getitem__ cold >= {TARGET_GETITEM_COLD} samples/s (the same, realistic radar)",
                        "measured": v, "met": v >= TARGET_GETITEM_COLD})
    for route, what in (("dataset", "voxels made in the workers"), ("device", "voxelize_on: device")):
        k = f"loader_cold_{route}_samples_per_s"
        if k in data:
            w = data.get("loader_cold_workers", 2)
            out.append({"target": f"data: cold loader >= {TARGET_GETITEM_COLD} samples/s with {w} workers on {w} "
                                  f"cores ({what})", "measured": data[k], "met": data[k] >= TARGET_GETITEM_COLD})
    if "wait_share" in data:
        out.append({"target": f"data: loader wait share of a step <= {TARGET_LOADER_WAIT}",
                    "measured": data["wait_share"], "met": data["wait_share"] <= TARGET_LOADER_WAIT})
    off = results.get("official") or {}
    if "step_ratio_cpu" in off:
        out.append({"target": f"official: Where2comm-L train step <= {TARGET_OFFICIAL_STEP}x the official code's "
                              f"(same weights and batch, {off.get('cavs', '?')} CAVs, paper grid)",
                    "measured": off["step_ratio_wall"], "met": off["step_ratio_wall"] <= TARGET_OFFICIAL_STEP,
                    "cpu time ratio": off["step_ratio_cpu"]})
    elif "official" in results and (off.get("skipped") or off.get("where2comm")):
        out.append({"target": f"official: Where2comm-L train step <= {TARGET_OFFICIAL_STEP}x the official code's",
                    "measured": "no checkout", "met": "not measured"})
    if "bm2cp_step_ratio_wall" in off:
        out.append({"target": f"official: BM2CP-LC train step <= {TARGET_OFFICIAL_STEP}x the official code's "
                              f"(same weights and batch, {off.get('bm2cp_cavs', '?')} CAVs, bench grid "
                              f"{off.get('bm2cp_grid', '?')})",
                    "measured": off["bm2cp_step_ratio_wall"], "met": off["bm2cp_step_ratio_wall"] <= TARGET_OFFICIAL_STEP,
                    "cpu time ratio": off["bm2cp_step_ratio_cpu"]})
    elif off.get("bm2cp_skipped"):
        out.append({"target": f"official: BM2CP-LC train step <= {TARGET_OFFICIAL_STEP}x the official code's",
                    "measured": "skipped (see the section)", "met": "not measured"})
    return out


_SKIP_SCALARS = ("rows", "traceback")


def report_section(name: str, res: Dict) -> None:
    if "error" in res:
        print(f"\n## {name}: FAILED: {res['error']}", flush=True)
        if res.get("traceback"):
            print(res["traceback"], file=sys.stderr)
        return
    if "rows" in res:
        ok = [{k: v for k, v in r.items() if k not in ("error", "batch")} for r in res["rows"] if "error" not in r]
        print_table(name, ok)
        notes = [{"variant": r.get("variant", "?"), "note": r["batch"]} for r in res["rows"] if r.get("batch")]
        print_table(f"{name}: notes", notes)
        errors = [{"row": r.get("variant", r.get("cloud", "?")), "error": r["error"]} for r in res["rows"] if "error" in r]
        print_table(f"{name}: FAILED rows", errors)
    scalars = {k: v for k, v in res.items() if k not in _SKIP_SCALARS and not isinstance(v, (list, dict))}
    print_table(f"{name} (summary)" if "rows" in res else name,
                [{"figure": k, "value": v} for k, v in scalars.items()])
    if isinstance(res.get("ratios"), dict) and res["ratios"]:
        cols = (("wall: paired median", "ratios"), ("wall: of medians", "ratios_of_medians"),
                ("wall: of minima", "ratios_of_min"), ("cpu: paired median", "ratios_cpu"),
                ("same input wall: paired", "ratios_same_input"), ("same input cpu: paired", "ratios_same_input_cpu"))
        print_table(f"{name}: Doppler overhead ratios (same run, interleaved repeats)",
                    [{"ratio": k, **{c: (res.get(src) or {}).get(k, "") for c, src in cols}} for k in res["ratios"]])
    if res.get("breakdown"):
        print_table(f"{name}: where the Doppler variants' extra CPU time goes (hooks, after the timed pass; "
                    "added_share = added ms / the baseline's forward)", res["breakdown"])
    if isinstance(res.get("baseline_ratios"), dict) and res["baseline_ratios"]:
        print_table(f"{name}: full radar models vs their baselines (same run, interleaved, paired medians)",
                    [{"ratio": k, "wall": v, "cpu": (res.get("baseline_ratios_cpu") or {}).get(k, "")}
                     for k, v in res["baseline_ratios"].items()])

