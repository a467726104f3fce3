#!/usr/bin/env python
"""Four evaluation sweeps on simulated data, one figure each (docs/beyond_peers.md).

1. ``fleet``: Where2comm-LRA with a share of radar-equipped agents of 0 %, 50 %, 100 % (the hypes ``fleet``
   section, ``random: {radar: p}`` drawn per sample), Where2comm-L as the reference;
2. ``volume``: AP@0.5 against communication volume (Mbit/s at 10 Hz, from the models' ``comm_volume``) by
   sweeping Where2comm's confidence threshold (``model.comm_threshold``) for L, LR and LRA;
3. ``weather``: Where2comm-L and -LRA trained with ``lisa_weather`` (a fog / clear mix) against the same recipe
   without it, zero-shot on clear, fog at 30 m visibility and the weather converter's default fog;
4. ``artefacts``: Where2comm-LRA with ``radar_artefacts`` applied to the *test* frames (Doppler noise, point
   dropout), AP@0.5 against artefact strength.

Every AP has its 95 % scenario-bootstrap interval (:mod:`opencood_radar.eval.bootstrap`); the weather sweep also
gives the paired (same scenarios) difference weather-trained minus plain. Every step is cached under ``--out``
(a rerun skips what is done): ``data/`` (simulated clear train / validate / test and fog copies of test),
``runs/<model>/`` (training), ``evals/*.pkl`` (per-scenario AP stats), ``results.json``, ``tables.md`` and
``figures/*.png``. ``--figures_dir`` also copies the figures there (the docs use ``docs/figures``). Nothing is
chosen on the test sets (the epoch is chosen on the validate set).

    python scripts/beyond_peers.py --out /tmp/beyond --figures_dir docs/figures     # the docs' run (CPU)
    python scripts/beyond_peers.py --out /tmp/beyond_q --quick                      # plumbing check (< 1 min)

``--quick``: tiny data, 1 epoch, fewer sweep points; its numbers mean nothing.
"""
from __future__ import annotations

import argparse
import copy
import json
import os
import pickle
import shutil
import sys
import time
from typing import Any, Dict, List, Optional, Sequence

import numpy as np
import torch

from opencood_radar.paper.figures import pyplot, save_png
from opencood_radar.utils.atomic import atomic_path, atomic_write_text

#: model key -> (tiny YAML, lisa_weather at train time, label)
MODELS = {
    "l": ("where2comm_l", False, "Where2comm-L"),
    "lr": ("where2comm_lr", False, "Where2comm-LR"),
    "lra": ("where2comm_lra", False, "Where2comm-LRA"),
    "l_w": ("where2comm_l", True, "Where2comm-L + lisa_weather"),
    "lra_w": ("where2comm_lra", True, "Where2comm-LRA + lisa_weather"),
}
#: the train-time weather mix: clear half of the time, fog at the two test visibilities otherwise (LISA,
#: LiDAR only; radar untouched)
WEATHER_MIX = [{"NAME": "lisa_weather", "CAMERA": False, "CONDITIONS": [
    {"condition": "clear", "p": 0.5},
    {"condition": "fog", "p": 0.25, "visibility": 30.0},
    {"condition": "fog", "p": 0.25}]}]
#: test sets: clear and two fogs (None = the converter's default fog)
FOGS = {"fog30": 30.0, "fogdef": None}
SETS_LABEL = {"clear": "clear", "fog30": "fog 30 m", "fogdef": "fog (converter default)"}

FULL = dict(data={"train": (3, 3, 8, 2), "validate": (1, 1, 3, 2), "test": (6, 6, 4, 3)}, epochs=24, eval_freq=4,
            shares=(0.0, 0.5, 1.0), thresholds=(0.0, 0.01, 0.03, 0.1, 0.2, 0.3, 0.5),
            noise=(0.0, 0.25, 0.5, 1.0, 2.0, 4.0), dropout=(0.0, 0.25, 0.5, 0.75, 0.9), bootstrap=1000, seeds=2)
QUICK = dict(data={"train": (1, 0, 2, 2), "validate": (1, 0, 1, 2), "test": (1, 1, 1, 3)}, epochs=1, eval_freq=1,
             shares=(0.0, 0.5, 1.0), thresholds=(0.01, 0.3), noise=(0.0, 1.0), dropout=(0.5,), bootstrap=50, seeds=1)
FIGURES = ("beyond_peers_fleet.png", "beyond_peers_volume.png", "beyond_peers_weather.png",
           "beyond_peers_artefacts.png")


def log(*a):
    print(time.strftime("%H:%M:%S"), *a, flush=True)


def _dump_pickle(path: str, obj) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            pickle.dump(obj, fh)


# --------------------------------------------------------------------------------------------------------
# data
# --------------------------------------------------------------------------------------------------------
def make_data(out: str, sizes: Dict[str, Sequence[int]], seed: int) -> Dict[str, str]:
    """Simulated clear train / validate / test and fog copies of test (LiDAR degraded, radar untouched).
    Returns ``{set name: split folder}`` (``clear``, ``fog30``, ``fogdef``) plus ``root``."""
    from opencood_radar.paper.datasets import simulate_root
    from opencood_radar.paper.presets import SimSpec
    from opencood_radar.weather.convert import convert_dataset

    root = os.path.join(out, "data", "opv2v_r")
    sets = {"root": root, "clear": os.path.join(root, "test")}
    for name in FOGS:
        sets[name] = os.path.join(out, "data", name, "test")
    marker = os.path.join(out, "data", "done.json")
    if os.path.isfile(marker):
        return sets
    t0 = time.time()
    simulate_root(root, {k: SimSpec(*v) for k, v in sizes.items()}, seed=seed, image_size=(96, 64), cameras=False,
                  progress=False)
    info: Dict[str, Any] = {"sizes": {k: list(v) for k, v in sizes.items()}, "seed": seed, "fogs": {}}
    for name, vis in FOGS.items():
        dst = os.path.join(out, "data", name, "test")
        if os.path.isdir(dst):
            shutil.rmtree(dst)
        s = convert_dataset(sets["clear"], dst, "fog", seed=0, visibility=vis, progress=False, camera_weather="off")
        if s.failed:
            raise RuntimeError(f"fog {name}: {len(s.failed)} frame(s) failed")
        lid = s.lidar
        info["fogs"][name] = {"visibility_m": vis, "lidar_kept_pct": 100.0 * lid["kept"] / max(lid["points_in"], 1)}
    info["seconds"] = time.time() - t0
    atomic_write_text(marker, json.dumps(info, indent=1))
    log(f"data: {info}")
    return sets


# --------------------------------------------------------------------------------------------------------
# training
# --------------------------------------------------------------------------------------------------------
def model_hypes(key: str, data_root: str, epochs: int, eval_freq: int) -> dict:
    from opencood_radar.config import load_hypes
    from opencood_radar.config.hypes_files import resolve_hypes_path
    from opencood_radar.training.run_folder import override_data_dirs

    base, weather, _ = MODELS[key]
    h = load_hypes(resolve_hypes_path(f"tiny/{base}.yaml"))
    h["name"] = f"{h['name']}__{key}"
    h = override_data_dirs(h, data_root)
    if weather:
        h["data_augment"] = copy.deepcopy(WEATHER_MIX)
    h["train_params"].update(epoches=int(epochs), eval_freq=int(eval_freq), save_freq=int(epochs),
                             select_by="val_ap50")
    return h


def run_dir(out: str, key: str, seed: int = 0) -> str:
    return os.path.join(out, "runs", f"{key}_s{seed}")


def train_model(out: str, key: str, data_root: str, epochs: int, eval_freq: int, seed: int = 0) -> dict:
    from opencood_radar import training
    from opencood_radar.eval.runner import validation_ap50
    from opencood_radar.training.select import selected_epoch

    rd = run_dir(out, key, seed)
    marker = os.path.join(rd, "done.json")
    if os.path.isfile(marker):
        with open(marker) as fh:
            return json.load(fh)
    os.makedirs(rd, exist_ok=True)  # an unfinished run resumes from its newest checkpoint (train(model_dir=...))
    h = model_hypes(key, data_root, epochs, eval_freq)
    t0, c0 = time.time(), time.process_time()
    training.train(h, model_dir=rd, epochs=epochs, seed=seed, device="cpu", progress=False, log=lambda *a: None,
                   val_ap=validation_ap50)
    rec = {"model": key, "epochs": epochs, "seed": seed, "selected_epoch": selected_epoch(rd),
           "wall_s": round(time.time() - t0, 1), "cpu_s": round(time.process_time() - c0, 1)}
    atomic_write_text(marker, json.dumps(rec, indent=1))
    log(f"trained {key}: {rec}")
    return rec


# --------------------------------------------------------------------------------------------------------
# evaluation
# --------------------------------------------------------------------------------------------------------
@torch.no_grad()
def infer(model, hypes: dict, split_dir: str, test_augment: Optional[List[dict]] = None,
          threshold: Optional[float] = None, max_frames: Optional[int] = None) -> dict:
    """Frame-by-frame inference like :func:`opencood_radar.eval.runner.run_inference` (batch 1, the
    dataset's post-processing, TP/FP at IoU 0.3 / 0.5 / 0.7 per scenario), plus what the sweeps need:
    ``test_augment`` (a ``data_augment`` list applied to the *test* frames, seeded per frame like training),
    ``threshold`` (Where2comm's confidence threshold for this run) and the per-frame communication volume.

    Returns ``{scenario_stats, frames, mbit_per_s (mean over frames), bytes_per_frame, comm_rate}``."""
    from opencood_radar.data.augment import dataset_augmentor
    from opencood_radar.eval.metrics import IOU_THRESHOLDS, _ap, _extend
    from opencood_radar.eval.runner import _post_process, build_eval_dataset
    from opencood_radar.eval.splits import frame_scenario
    from opencood_radar.training.data import make_loader

    h = copy.deepcopy(hypes)
    h["data_augment"] = copy.deepcopy(test_augment or [])  # never the training-time list (lisa_weather)
    ds = build_eval_dataset(h, split_dir)
    if test_augment:
        dataset_augmentor(ds).train = True  # apply it although the dataset is in test mode
    loader = make_loader(ds, 1, train=False, collate="test")
    ap = _ap()
    old = model.comm_threshold
    if threshold is not None:
        model.comm_threshold = threshold
    model.eval()
    scen: Dict[str, dict] = {}
    mbit, nbytes, rates = [], [], []
    n = 0
    try:
        for i, batch in enumerate(loader):
            if max_frames is not None and i >= max_frames:
                break
            out = model(batch["ego"])
            pred, score, gt = _post_process(ds, batch, out)
            fs = ap.new_result_stat()
            for thr in IOU_THRESHOLDS:
                ap.calculate_tp_fp(pred, score, gt, fs, thr)
            sid = frame_scenario(ds, i) or f"frame{i:06d}"
            _extend(scen.setdefault(sid, ap.new_result_stat()), fs)
            cv = out.get("comm_volume") or {}
            if "mbit_per_s" in cv:
                mbit.append(float(cv["mbit_per_s"].float().mean()))
                nbytes.append(float(cv["bytes_per_frame"].float().mean()))
            rates.append(float(out["comm_rate"]))
            n += 1
    finally:
        if threshold is not None:
            model.comm_threshold = old
    return {"scenario_stats": scen, "frames": n, "mbit_per_s": float(np.mean(mbit)) if mbit else 0.0,
            "bytes_per_frame": float(np.mean(nbytes)) if nbytes else 0.0,
            "comm_rate": float(np.mean(rates)) if rates else 0.0}


class Evaluator:
    """Cached evaluations: ``get(name, model key, set, **options)`` -> the :func:`infer` record."""

    def __init__(self, out: str, sets: Dict[str, str], seeds: Sequence[int], max_frames: Optional[int] = None):
        self.out, self.sets, self.seeds, self.max_frames = out, sets, list(seeds), max_frames
        self._models: Dict[tuple, Any] = {}

    def model(self, key: str, seed: int):
        if (key, seed) not in self._models:
            from opencood_radar.training.checkpoint import load_trained

            self._models = {}  # one model in memory at a time
            self._models[(key, seed)] = load_trained(run_dir(self.out, key, seed), "cpu")
        return self._models[(key, seed)]

    def get(self, key: str, set_name: str = "clear", fleet: Optional[dict] = None,
            test_augment: Optional[List[dict]] = None, threshold: Optional[float] = None) -> List[dict]:
        """One evaluation per training seed (a list of :meth:`get_one` records)."""
        return [self.get_one(key, seed, set_name, fleet, test_augment, threshold) for seed in self.seeds]

    def get_one(self, key: str, seed: int, set_name: str = "clear", fleet: Optional[dict] = None,
                test_augment: Optional[List[dict]] = None, threshold: Optional[float] = None) -> dict:
        """One evaluation, cached under a name made of its settings (the same settings are evaluated once:
        the model's own threshold counts as no threshold, a fleet in which every vehicle has radar as none)."""
        import zlib

        hypes, model, ep = self.model(key, seed)
        if threshold is not None and abs(float(threshold) - float(model.comm_threshold)) < 1e-12:
            threshold = None
        if fleet == {"random": {"radar": 1.0}, "seed": 0}:
            fleet = None  # every vehicle radar-equipped (the simulated set has no RSU): the plain dataset
        name = f"{key}_s{seed}__{set_name}"
        if threshold is not None:
            name += f"__t{threshold:g}"
        for tag, opt in (("fleet", fleet), ("aug", test_augment)):
            if opt is not None:
                name += f"__{tag}{zlib.crc32(json.dumps(opt, sort_keys=True).encode()):08x}"
        path = os.path.join(self.out, "evals", f"{name}.pkl")
        if os.path.isfile(path):
            with open(path, "rb") as fh:
                return pickle.load(fh)
        h = copy.deepcopy(hypes)
        h.pop("fleet", None)
        if fleet is not None:
            h["fleet"] = fleet
        t0 = time.time()
        rec = infer(model, h, self.sets[set_name], test_augment, threshold, self.max_frames)
        rec.update(model=key, seed=seed, set=set_name, epoch=ep, fleet=fleet, test_augment=test_augment, threshold=threshold,
                   seconds=round(time.time() - t0, 1))
        _dump_pickle(path, rec)
        return rec


def _arm(recs: List[dict]):
    stats = [r["scenario_stats"] for r in recs]
    return stats[0] if len(stats) == 1 else stats


def ap_ci(recs: List[dict], n: int, iou: float = 0.5) -> dict:
    """AP (mean over the training seeds) with its 95 % bootstrap interval (scenarios and seeds resampled)."""
    from opencood_radar.eval.bootstrap import bootstrap_ap

    b = bootstrap_ap(_arm(recs), iou, n=n, seed=0)
    out = {"ap": b["value"], "lo": b["lo"], "hi": b["hi"]}
    if "per_seed" in b:
        out["per_seed"] = b["per_seed"]
    return out


def effect_ci(a: List[dict], b: List[dict], n: int, iou: float = 0.5) -> dict:
    """AP(a) - AP(b), paired over the same scenarios (and seeds), with its bootstrap interval."""
    from opencood_radar.eval.bootstrap import bootstrap_effect

    e = bootstrap_effect(_arm(b), _arm(a), "diff", iou, n=n, seed=0)  # bootstrap_effect(x, y) is y - x
    return {"diff": e["value"], "lo": e["lo"], "hi": e["hi"]}


def _mean(recs: List[dict], key: str) -> float:
    return float(np.mean([r[key] for r in recs]))


def fmt(c: dict, key: str = "ap") -> str:
    v = c.get(key)
    if v is None or not np.isfinite(v):
        return "n/a"
    return f"{100 * v:.1f} [{100 * c['lo']:.1f}, {100 * c['hi']:.1f}]"


# --------------------------------------------------------------------------------------------------------
# the sweeps
# --------------------------------------------------------------------------------------------------------
def sweep_fleet(E: Evaluator, shares: Sequence[float], n: int) -> dict:
    rows = []
    full = E.get("lra", "clear")  # every agent radar-equipped
    for p in shares:
        rec = E.get("lra", "clear", fleet={"random": {"radar": float(p)}, "seed": 0})
        rows.append(dict(share=float(p), **ap_ci(rec, n), frames=rec[0]["frames"], vs_full=effect_ci(rec, full, n)))
    ref = E.get("l", "clear")
    return {"rows": rows, "reference_l": ap_ci(ref, n)}


def sweep_volume(E: Evaluator, thresholds: Sequence[float], n: int) -> dict:
    out: Dict[str, list] = {}
    for key in ("l", "lr", "lra"):
        rows = []
        for t in thresholds:
            rec = E.get(key, "clear", threshold=float(t))
            rows.append(dict(threshold=float(t), mbit_per_s=_mean(rec, "mbit_per_s"),
                             bytes_per_frame=_mean(rec, "bytes_per_frame"), comm_rate=_mean(rec, "comm_rate"),
                             **ap_ci(rec, n)))
        out[key] = rows
    return out


def sweep_weather(E: Evaluator, n: int) -> dict:
    out: Dict[str, Any] = {"ap": {}, "effect": {}}
    for key in ("l", "l_w", "lra", "lra_w"):
        for s in ("clear",) + tuple(FOGS):
            out["ap"][f"{key}/{s}"] = ap_ci(E.get(key, s), n)
    for base in ("l", "lra"):
        for s in ("clear",) + tuple(FOGS):
            a, b = E.get(f"{base}_w", s), E.get(base, s)
            out["effect"][f"{base}/{s}"] = effect_ci(a, b, n)
        for key in (base, f"{base}_w"):
            for s in FOGS:
                out["effect"][f"{key}/{s}-clear"] = effect_ci(E.get(key, s), E.get(key, "clear"), n)
    return out


def sweep_artefacts(E: Evaluator, noise: Sequence[float], dropout: Sequence[float], n: int) -> dict:
    out: Dict[str, list] = {"noise": [], "dropout": []}
    clean = E.get("lra", "clear")
    for s in noise:
        aug = [{"NAME": "radar_artefacts", "DOPPLER_NOISE_STD": float(s)}] if s > 0 else None
        rec = E.get("lra", "clear", test_augment=aug)
        out["noise"].append(dict(strength=float(s), **ap_ci(rec, n), vs_clean=effect_ci(rec, clean, n)))
    for p in dropout:
        aug = [{"NAME": "radar_artefacts", "DROPOUT_PROB": float(p)}] if p > 0 else None
        rec = E.get("lra", "clear", test_augment=aug)
        out["dropout"].append(dict(strength=float(p), **ap_ci(rec, n), vs_clean=effect_ci(rec, clean, n)))
    ref = E.get("l", "clear")
    out["reference_l"] = ap_ci(ref, n)
    return out


# --------------------------------------------------------------------------------------------------------
# figures and tables
# --------------------------------------------------------------------------------------------------------
def _err(rows, key="ap"):
    v = np.array([100 * (r[key] if r[key] is not None else np.nan) for r in rows])
    lo = np.array([100 * r["lo"] for r in rows])
    hi = np.array([100 * r["hi"] for r in rows])
    return v, np.vstack([np.clip(v - lo, 0, None), np.clip(hi - v, 0, None)])


def _save(fig, path: str) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    save_png(fig, path, dpi=80, bbox_inches=None)


def figure_fleet(res: dict, path: str) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(4.6, 3.2))
    rows = res["rows"]
    x = np.array([100 * r["share"] for r in rows])
    v, e = _err(rows)
    ax.errorbar(x, v, yerr=e, marker="o", capsize=4, label="Where2comm-LRA")
    ref = res["reference_l"]
    ax.axhline(100 * ref["ap"], color="grey", ls="--", label="Where2comm-L (no radar)")
    ax.axhspan(100 * ref["lo"], 100 * ref["hi"], color="grey", alpha=0.15)
    ax.set_xlabel("radar-equipped agents (%)")
    ax.set_ylabel("AP@0.5 (%)")
    ax.set_xticks(x)
    ax.set_title("Mixed-sensor fleet (95 % scenario bootstrap)", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)


def figure_volume(res: dict, path: str) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(4.8, 3.3))
    sent = [r["mbit_per_s"] for key in ("l", "lr", "lra") for r in res[key] if r["mbit_per_s"] > 0]
    floor = 10 ** np.floor(np.log10(min(sent) / 3.0)) if sent else 1e-3  # where "nothing sent" is drawn
    for key, m in (("l", "o"), ("lr", "s"), ("lra", "^")):
        rows = sorted(res[key], key=lambda r: r["mbit_per_s"])
        x = np.array([r["mbit_per_s"] if r["mbit_per_s"] > 0 else floor for r in rows])
        v, e = _err(rows)
        ax.errorbar(x, v, yerr=e, marker=m, capsize=3, label=MODELS[key][2], alpha=0.85)
    ax.axvline(27.0, color="grey", ls=":", label="27 Mbit/s link")
    ax.axvline(floor, color="lightgrey", lw=6, alpha=0.5, zorder=0)
    ax.text(floor, ax.get_ylim()[0], " no message", fontsize=7, rotation=90, va="bottom")
    ax.set_xscale("log")
    ax.set_xlabel("communication volume (Mbit/s at 10 Hz)")
    ax.set_ylabel("AP@0.5 (%)")
    ax.set_title("AP vs volume, confidence threshold swept", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    _save(fig, path)


def figure_weather(res: dict, path: str) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.4, 3.3))
    sets = ("clear",) + tuple(FOGS)
    keys = ("l", "l_w", "lra", "lra_w")
    w = 0.2
    for k_i, key in enumerate(keys):
        rows = [res["ap"][f"{key}/{s}"] for s in sets]
        v, e = _err(rows)
        ax.bar(np.arange(len(sets)) + (k_i - 1.5) * w, v, w, yerr=e, capsize=2, label=MODELS[key][2],
               hatch="//" if key.endswith("_w") else None, alpha=0.85)
    ax.set_xticks(np.arange(len(sets)))
    ax.set_xticklabels([SETS_LABEL[s] for s in sets], fontsize=8)
    ax.set_ylabel("AP@0.5 (%)")
    ax.set_title("Train-time weather (lisa_weather) vs plain recipe", fontsize=9)
    ax.legend(fontsize=6.5)
    fig.tight_layout()
    _save(fig, path)


def figure_artefacts(res: dict, path: str) -> None:
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(6.4, 3.0), sharey=True)
    ref = res["reference_l"]
    for ax, key, xl in ((axes[0], "noise", "Doppler noise std (m/s)"), (axes[1], "dropout", "point dropout probability")):
        rows = res[key]
        x = np.array([r["strength"] for r in rows])
        v, e = _err(rows)
        ax.errorbar(x, v, yerr=e, marker="o", capsize=3, label="Where2comm-LRA")
        ax.axhline(100 * ref["ap"], color="grey", ls="--", label="Where2comm-L")
        ax.set_xlabel(xl)
    axes[0].set_ylabel("AP@0.5 (%)")
    axes[0].legend(fontsize=7)
    fig.suptitle("Radar artefacts at test time", fontsize=9)
    fig.tight_layout()
    _save(fig, path)


def tables_md(R: dict) -> str:
    L: List[str] = []
    f = R.get("fleet")
    if f:
        L += ["## Fleet sweep (Where2comm-LRA, clear test)", "",
              "| radar-equipped agents | AP@0.5 % [95 % CI] | minus 100 %, paired (points) |", "|---|---|---|"]
        L += [f"| {100 * r['share']:.0f} % | {fmt(r)} | {fmt(r['vs_full'], 'diff')} |" for r in f["rows"]]
        L += [f"| Where2comm-L (reference) | {fmt(f['reference_l'])} | |", ""]
    v = R.get("volume")
    if v:
        L += ["## AP vs communication volume (clear test)", "",
              "| model | threshold | Mbit/s at 10 Hz | bytes / frame | comm rate | AP@0.5 % [95 % CI] |",
              "|---|---|---|---|---|---|"]
        for key in ("l", "lr", "lra"):
            for r in v[key]:
                L.append(f"| {MODELS[key][2]} | {r['threshold']:g} | {r['mbit_per_s']:.3g} | {r['bytes_per_frame']:.4g} "
                         f"| {r['comm_rate']:.3f} | {fmt(r)} |")
        L.append("")
    w = R.get("weather")
    if w:
        sets = ("clear",) + tuple(FOGS)
        L += ["## Train-time weather", "", "| model | " + " | ".join(SETS_LABEL[s] for s in sets) + " |",
              "|---|" + "---|" * len(sets)]
        for key in ("l", "l_w", "lra", "lra_w"):
            L.append(f"| {MODELS[key][2]} | " + " | ".join(fmt(w["ap"][f"{key}/{s}"]) for s in sets) + " |")
        L += ["", "Paired effect lisa_weather-trained minus plain (AP@0.5 points, same scenarios):", "",
              "| model | " + " | ".join(SETS_LABEL[s] for s in sets) + " |", "|---|" + "---|" * len(sets)]
        for base in ("l", "lra"):
            L.append(f"| {MODELS[base][2]} | " + " | ".join(fmt(w["effect"][f"{base}/{s}"], "diff") for s in sets) + " |")
        L += ["", "Fog minus clear of each model (AP@0.5 points, paired):", "",
              "| model | " + " | ".join(SETS_LABEL[s] for s in FOGS) + " |", "|---|" + "---|" * len(FOGS)]
        for key in ("l", "l_w", "lra", "lra_w"):
            L.append(f"| {MODELS[key][2]} | " + " | ".join(fmt(w["effect"][f"{key}/{s}-clear"], "diff") for s in FOGS) + " |")
        L.append("")
    a = R.get("artefacts")
    if a:
        L += ["## Radar artefacts at test time (Where2comm-LRA, clear test)", "",
              "| artefact | strength | AP@0.5 % [95 % CI] | minus clean, paired (points) |", "|---|---|---|---|"]
        L += [f"| Doppler noise std (m/s) | {r['strength']:g} | {fmt(r)} | {fmt(r['vs_clean'], 'diff')} |" for r in a["noise"]]
        L += [f"| point dropout probability | {r['strength']:g} | {fmt(r)} | {fmt(r['vs_clean'], 'diff')} |"
              for r in a["dropout"]]
        L += [f"| Where2comm-L (reference) | - | {fmt(a['reference_l'])} | |", ""]
    return "\n".join(L)


# --------------------------------------------------------------------------------------------------------
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, help="output folder (cache of every step)")
    ap.add_argument("--quick", action="store_true", help="plumbing run: tiny data, 1 epoch, few sweep points")
    ap.add_argument("--sweeps", nargs="+", default=["fleet", "volume", "weather", "artefacts"],
                    choices=["fleet", "volume", "weather", "artefacts"])
    ap.add_argument("--epochs", type=int, default=None, help="epochs per model (default 24; --quick 1)")
    ap.add_argument("--bootstrap", type=int, default=None, help="bootstrap replicates (default 1000; --quick 50)")
    ap.add_argument("--max_frames", type=int, default=None, help="evaluate at most N frames per set")
    ap.add_argument("--figures_dir", default=None, help="also copy the figures here (e.g. docs/figures)")
    ap.add_argument("--seeds", type=int, default=None, help="training seeds 0..N-1 per model (default 2; --quick 1)")
    ap.add_argument("--seed_list", type=int, nargs="+", default=None, help="explicit training seeds")
    ap.add_argument("--train_only", nargs="*", default=None, choices=list(MODELS),
                    help="make the data, train these models (none: just the data) and stop (to spread the training "
                         "over several processes; a later full run reuses them)")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    cfg = dict(QUICK if a.quick else FULL)
    epochs = a.epochs if a.epochs is not None else cfg["epochs"]
    n_boot = a.bootstrap if a.bootstrap is not None else cfg["bootstrap"]
    t0, c0 = time.time(), time.process_time()
    sets = make_data(a.out, cfg["data"], seed=11)
    seeds = a.seed_list if a.seed_list else list(range(a.seeds if a.seeds is not None else cfg["seeds"]))
    if a.train_only is not None:
        for k in a.train_only:
            for sd in seeds:
                train_model(a.out, k, sets["root"], epochs, min(cfg["eval_freq"], epochs), sd)
        return 0
    need = set()
    for s in a.sweeps:
        need |= {"fleet": {"l", "lra"}, "volume": {"l", "lr", "lra"}, "weather": {"l", "l_w", "lra", "lra_w"},
                 "artefacts": {"l", "lra"}}[s]
    train = {f"{k}_s{sd}": train_model(a.out, k, sets["root"], epochs, min(cfg["eval_freq"], epochs), sd)
             for k in MODELS if k in need for sd in seeds}
    E = Evaluator(a.out, sets, seeds, a.max_frames)
    R: Dict[str, Any] = {}
    if "fleet" in a.sweeps:
        R["fleet"] = sweep_fleet(E, cfg["shares"], n_boot)
        figure_fleet(R["fleet"], os.path.join(a.out, "figures", FIGURES[0]))
    if "volume" in a.sweeps:
        R["volume"] = sweep_volume(E, cfg["thresholds"], n_boot)
        figure_volume(R["volume"], os.path.join(a.out, "figures", FIGURES[1]))
    if "weather" in a.sweeps:
        R["weather"] = sweep_weather(E, n_boot)
        figure_weather(R["weather"], os.path.join(a.out, "figures", FIGURES[2]))
    if "artefacts" in a.sweeps:
        R["artefacts"] = sweep_artefacts(E, cfg["noise"], cfg["dropout"], n_boot)
        figure_artefacts(R["artefacts"], os.path.join(a.out, "figures", FIGURES[3]))
    with open(os.path.join(a.out, "data", "done.json")) as fh:
        R["data"] = json.load(fh)
    R["train"] = train
    R["budget"] = {"wall_s_this_process": round(time.time() - t0, 1),
                   "cpu_s_this_process": round(time.process_time() - c0, 1),
                   "train_cpu_s": round(sum(r["cpu_s"] for r in train.values()), 1)}
    R["settings"] = {"quick": a.quick, "epochs": epochs, "bootstrap": n_boot, "weather_mix": WEATHER_MIX, "seeds": seeds,
                     **{k: list(v) for k, v in cfg.items() if k in ("shares", "thresholds", "noise", "dropout")}}
    atomic_write_text(os.path.join(a.out, "results.json"), json.dumps(R, indent=1, default=float))
    atomic_write_text(os.path.join(a.out, "tables.md"), tables_md(R))
    if a.figures_dir:
        os.makedirs(a.figures_dir, exist_ok=True)
        for name in FIGURES:
            src = os.path.join(a.out, "figures", name)
            if os.path.isfile(src):
                shutil.copyfile(src, os.path.join(a.figures_dir, name))
    log(f"tables: {os.path.join(a.out, 'tables.md')}  budget: {R['budget']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
