"""The GPU check's report (:mod:`opencood_radar.bench.gpu_check`): the Markdown table, the failures, and the
validation of a ``gpu_check.json`` (``python -m opencood_radar.bench.gpu_report FILE``: exit 1 on a problem)."""
from __future__ import annotations

import json
import math
import sys
from typing import Dict, List

PART_NAMES = ("latency", "train", "equality", "voxelize_on", "ddp")
MODES = ("gpu", "cpu fallback")
#: the paper's inference times (ms), RTX 4090 (Sec. 4, comparison with the state of the art)
PAPER_MS = {"where2comm_lra": 58.0, "attfuse_lr_mdd": 108.0}
LATENCY_VARIANTS = ("where2comm_l", "where2comm_lr", "where2comm_lra", "bm2cp_lc", "bm2cp_rc", "bm2cp_rca",
                    "attfuse_lr_mdd")
#: one variant per model family for the CPU-vs-GPU equality
FAMILIES = {"where2comm": "where2comm_lra", "bm2cp": "bm2cp_rca", "pointpillar": "pp_lr_a_vel_temp",
            "scope": "scope_lr", "slimcomm": "slimcomm_lr", "attfuse_mdd": "attfuse_lr_mdd"}
#: GPU against CPU, fp32 with TF32 off: sigmoid scores absolute, decoded boxes relative to (1 + |CPU box|)
TOLERANCES = {"scores_abs": 1e-3, "boxes_rel": 1e-3}


def _f(v, fmt="{:.1f}") -> str:
    return "-" if v is None else (fmt.format(v) if isinstance(v, (int, float)) else str(v))


def markdown(res: Dict) -> str:
    """The Markdown report of :func:`run_gpu_check`'s results."""
    lines = [f"# GPU check: {res['mode']}", "", f"device: {res['device']}; torch {res['torch']}; "
             f"{res['started_utc']} UTC; {res.get('seconds', 0):.0f} s", ""]
    if res["mode"] != "gpu":
        lines += ["**cpu fallback**: no CUDA device; tiny grid, few steps, AMP as bf16 autocast, equality CPU vs "
                  "CPU. These figures say nothing about a GPU.", ""]
    lines += ["| variant | grid | CAVs | fp32 ms | AMP ms | paper ms (RTX 4090) | peak MB fp32 / AMP | host syncs |",
              "|---|---|---|---|---|---|---|---|"]
    for r in res.get("latency") or []:
        if "error" in r:
            lines.append(f"| {r['variant']} | error: {r['error'][:120]} | | | | | | |")
            continue
        lines.append(f"| {r['variant']} | {r['grid']} | {r['cavs']} | {_f(r['fp32_ms'])} | {_f(r['amp_ms'])} | "
                     f"{_f(r['paper_ms'], '{:.0f}')} | {_f(r['peak_fp32_mb'])} / {_f(r['peak_amp_mb'])} | "
                     f"{r['host_syncs_per_forward']} |")
    t = res.get("train") or {}
    if "error" in t:
        lines += ["", f"train: error: {t['error']}"]
    elif t:
        lines += ["", f"train ({t['variant']}, {t['amp']}, {t['steps']} steps, batch {t['batch_size']}, "
                  f"{t['workers']} workers): median step {t['median_step_ms']:.1f} ms, loader wait share "
                  f"{t['wait_share']:.3f} (median wait {t['median_wait_ms']:.1f} ms), host syncs per step "
                  f"{t['host_syncs_per_step']}, peak {_f(t['peak_mb'])} MB, losses finite: {t['finite_losses']}"]
    tol = res["tolerances"]
    lines += ["", f"equality (scores abs <= {tol['scores_abs']}, boxes rel <= {tol['boxes_rel']}):", "",
              "| family | variant | compared | scores max abs | boxes max rel | within |", "|---|---|---|---|---|---|"]
    for r in res.get("equality") or []:
        if "error" in r:
            lines.append(f"| {r['family']} | {r['variant']} | error: {r['error'][:120]} | | | |")
        else:
            lines.append(f"| {r['family']} | {r['variant']} | {r['compared']} | {r['scores_max_abs']:.2e} | "
                         f"{r['boxes_max_rel']:.2e} | {r['equal_within_tolerance']} |")
    v = res.get("voxelize_on") or {}
    lines += ["", "voxelize_on: " + (f"error: {v['error']}" if "error" in v else
                                     f"dataset {v['dataset_fp32_ms']:.1f} ms, device {v['device_fp32_ms']:.1f} ms "
                                     f"(forward incl. voxelising), scores max abs diff {v['scores_max_abs']:.2e}")]
    d = res.get("ddp") or {}
    lines += ["", "ddp: " + (f"skipped ({d['reason']})" if not d.get("ran") else
                             (f"2 steps ok, losses {d.get('losses')}" if d.get("ok") else f"failed: {d.get('error')}"))]
    return "\n".join(lines) + "\n"


def check_failures(res: Dict) -> List[str]:
    """One line per part that failed or broke a tolerance (empty: everything ran and agreed)."""
    bad = []
    for name in PART_NAMES:
        part = res.get(name)
        rows = part if isinstance(part, list) else [part or {"error": "missing"}]
        for r in rows:
            label = name + (f" {r.get('variant')}" if isinstance(part, list) else "")
            if "error" in r:
                bad.append(f"{label}: {r['error']}")
            elif name == "equality" and not r.get("equal_within_tolerance"):
                bad.append(f"{label}: scores {r['scores_max_abs']:.2e} / boxes {r['boxes_max_rel']:.2e} beyond "
                           f"{res['tolerances']}")
            elif name == "train" and not r.get("finite_losses"):
                bad.append(f"{label}: a non-finite loss")
            elif name == "ddp" and r.get("ran") and not r.get("ok"):
                bad.append(f"{label}: {r.get('error')}")
    return bad


def _finite_positive(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0


def validate_report(res: Dict, variants=None, families=None) -> List[str]:
    """Problems of a parsed ``gpu_check.json`` (empty: valid): the mode, every part present, one latency row per
    variant with positive finite fp32 / AMP medians and a host-sync count, the train part's steps and wait share
    in [0, 1], one equality row per family within its tolerances, peak memory on a GPU, and the failures."""
    variants = LATENCY_VARIANTS if variants is None else variants
    families = FAMILIES if families is None else families
    bad = []
    if res.get("mode") not in MODES:
        return [f"mode: expected one of {MODES}, got {res.get('mode')!r}"]
    gpu = res["mode"] == "gpu"
    missing = [p for p in PART_NAMES if p not in res]
    if missing:
        return [f"parts missing: {missing}"]
    rows = {r.get("variant"): r for r in res["latency"] if isinstance(r, dict)}
    for v in variants:
        r = rows.get(v)
        if r is None or "error" in r:
            bad.append(f"latency {v}: {'no row' if r is None else r['error']}")
            continue
        for k in ("fp32_ms", "amp_ms"):
            if not _finite_positive(r.get(k)):
                bad.append(f"latency {v}.{k}: expected a positive finite median, got {r.get(k)!r}")
        if not isinstance(r.get("host_syncs_per_forward"), int) or r["host_syncs_per_forward"] < 0:
            bad.append(f"latency {v}.host_syncs_per_forward: expected a count, got {r.get('host_syncs_per_forward')!r}")
        if gpu and not _finite_positive(r.get("peak_fp32_mb")):
            bad.append(f"latency {v}.peak_fp32_mb: expected the peak GPU memory, got {r.get('peak_fp32_mb')!r}")
    t = res["train"]
    if "error" not in t:
        if t.get("steps") != res["settings"]["train_steps"]:
            bad.append(f"train.steps: expected {res['settings']['train_steps']}, got {t.get('steps')!r}")
        if not (isinstance(t.get("wait_share"), float) and 0.0 <= t["wait_share"] <= 1.0):
            bad.append(f"train.wait_share: expected a share in [0, 1], got {t.get('wait_share')!r}")
    eq = {r.get("family"): r for r in res["equality"] if isinstance(r, dict)}
    bad += [f"equality {f}: no row" for f in families if f not in eq]
    return bad + check_failures(res)


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m opencood_radar.bench.gpu_report GPU_CHECK_JSON", file=sys.stderr)
        return 2
    try:
        with open(args[0]) as f:
            res = json.load(f)
    except (OSError, ValueError) as exc:
        print(f"{args[0]}: expected the JSON that bench --gpu-check writes ({exc})", file=sys.stderr)
        return 2
    bad = validate_report(res)
    for line in bad:
        print(f"{args[0]}: {line}", file=sys.stderr)
    print(f"{args[0]}: {res.get('mode')}, {'valid' if not bad else f'{len(bad)} problem(s)'}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
