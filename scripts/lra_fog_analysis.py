#!/usr/bin/env python
"""Why does Where2comm-LRA lose more AP in fog than Where2comm-LR?  A diagnosis on simulated data.

Runs, each step cached under ``--out DIR`` (a rerun skips what is finished):

1. data: a simulated OPV2V-R-like train / validate / test set at the tiny geometry (x +-32 m, y +-16 m), and
   fog copies (LiDAR degraded, radar untouched) of test and validate at 30 m visibility and at the weather
   converter's default fog (``lisa`` convention: moderate advection fog, MOR ~80 m);
2. train: the Where2comm ablation ladder (L, LR, LR+A, LR+Vel+A, LRA), the three gates of A alone on LR
   (in-memory edits of ``where2comm_lr_a``: the other two gate sections removed) and LRA with a
   batch-independent Eq. (7) Norm (``gn`` / ``none``), same recipe for all, ``--seeds`` seeds each, the epoch
   chosen on the validate set (``select_by: val_ap50``);
3. eval: every run on clear test, fog30 and the default fog: AP@0.5 per scenario and per range band (for the
   scenario bootstrap), plus test-time modality ablations (LiDAR / radar pillar features zeroed) and BatchNorm
   re-estimation on *unlabelled fog validate frames* (AdaBN: the Eq. (7) Norm alone, or every BatchNorm);
4. attention: the maps of Eq. (6)-(8) and the channel-gate weights on the same test frames clear vs fog,
   the learned gains, the Norm's running statistics vs the fog batches' statistics, one figure;
5. tables (Markdown + CSV + JSON) with 95 % scenario-bootstrap intervals (seeds pooled), paired clear -> fog
   effects and paired LRA - LR effects.

Nothing is chosen on the test sets. ``--quick``: a few-minute plumbing run (tiny data, 1 epoch, 1 seed);
its numbers mean nothing.

The analysis run of docs/analysis/lra_fog.md:

    python scripts/lra_fog_analysis.py --out DIR --seed_list 0 1 --epochs 24 --eval_freq 2

    python scripts/lra_fog_analysis.py --out /tmp/lra_fog            # the analysis (CPU, ~1 h)
    python scripts/lra_fog_analysis.py --out /tmp/lra_fog_q --quick  # plumbing check
"""
from __future__ import annotations

import argparse
import copy
import json
import os
import pickle
import sys
import time
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch

from opencood_radar.config.validate import delete_dotted, set_dotted
from opencood_radar.utils.atomic import atomic_path, atomic_write_text

_DELETE = object()

# variant -> (base YAML in hypes_yaml/tiny, in-memory edits {dotted key: value | _DELETE}, label)
_A = "model.args.attention"
VARIANTS: Dict[str, Tuple[str, Dict[str, Any], str]] = {
    "l": ("where2comm_l", {}, "Where2comm-L"),
    "lr": ("where2comm_lr", {}, "LR"),
    "lr_pre": ("where2comm_lr_a", {f"{_A}.channel_gate": _DELETE, f"{_A}.spatial_attention": _DELETE},
               "LR + pre-fusion gate (Eq. 6) only"),
    "lr_ch": ("where2comm_lr_a", {f"{_A}.pre_fusion_gate": _DELETE, f"{_A}.spatial_attention": _DELETE},
              "LR + channel gate only"),
    "lr_sp": ("where2comm_lr_a", {f"{_A}.pre_fusion_gate": _DELETE, f"{_A}.channel_gate": _DELETE},
              "LR + spatial attention (Eq. 7-8) only"),
    "lr_a": ("where2comm_lr_a", {}, "LR+A"),
    "lr_vel_a": ("where2comm_lr_vel_a", {}, "LR+Vel+A"),
    "lra": ("where2comm_lra", {}, "LRA"),
    "lra_gn": ("where2comm_lra", {f"{_A}.spatial_attention.norm": "gn"}, "LRA, Eq. (7) Norm = GroupNorm"),
    "lra_nonorm": ("where2comm_lra", {f"{_A}.spatial_attention.norm": "none"}, "LRA, Eq. (7) Norm = none"),
    # the three gains start at 1 instead of 0 (ReZero start): is a gate that stays at g ~ 0 the reason A does nothing?
    "lra_g1": ("where2comm_lra", {f"{_A}.pre_fusion_gate.init_gamma": 1.0, f"{_A}.channel_gate.init_gamma": 1.0,
                                  f"{_A}.spatial_attention.init_gamma": 1.0}, "LRA, gains start at 1"),
    "lr_a_g1": ("where2comm_lr_a", {f"{_A}.pre_fusion_gate.init_gamma": 1.0, f"{_A}.channel_gate.init_gamma": 1.0,
                                    f"{_A}.spatial_attention.init_gamma": 1.0}, "LR+A, gains start at 1"),
}
DEFAULT_VARIANTS = ("lr", "lr_a", "lr_vel_a", "lra", "lr_sp", "lra_gn", "lra_g1", "lr_a_g1")
CONDITIONS = ("clear", "fog30", "fogdef")
COND_LABEL = {"clear": "clear", "fog30": "fog 30 m", "fogdef": "fog (converter default)"}
RANGE_EDGES = (0.0, 15.0, 25.0, 40.0)
MODALITY_VARIANTS = ("lr", "lra", "lra_g1")
GATES_OFF_VARIANTS = ("lr_a", "lra", "lra_g1", "lr_a_g1")
ADABN_VARIANTS = ("lra", "lr_sp", "lr_a", "lr", "lra_g1")

# data sizes: {split: (sparse scenarios, dense scenarios, frames, cavs)}
FULL_DATA = {"train": (6, 6, 5, 2), "validate": (2, 2, 3, 2), "test": (4, 4, 4, 2)}
QUICK_DATA = {"train": (1, 1, 2, 2), "validate": (1, 1, 1, 2), "test": (2, 1, 2, 2)}


def log(*a):
    print(time.strftime("%H:%M:%S"), *a, flush=True)


# --------------------------------------------------------------------------------------------------------
# hypes
# --------------------------------------------------------------------------------------------------------
def edit_hypes(hypes: dict, edits: Dict[str, Any], where: str) -> dict:
    """Apply ``{dotted key: value}`` to a copy of ``hypes``; ``_DELETE`` removes the key. Every key must exist
    (a clear error naming the first missing part otherwise)."""
    h = copy.deepcopy(hypes)
    for dotted, value in edits.items():
        if value is _DELETE:
            delete_dotted(h, dotted, where, note="edit: delete")
        else:
            set_dotted(h, dotted, value, where, note="edit: set")
    return h


def variant_hypes(variant: str, data_root: str, epochs: int, eval_freq: int) -> dict:
    from opencood_radar.config import load_hypes
    from opencood_radar.config.hypes_files import resolve_hypes_path
    from opencood_radar.training.run_folder import override_data_dirs

    if variant not in VARIANTS:
        raise ValueError(f"--variants: unknown {variant!r}; known: {', '.join(VARIANTS)}")
    base, edits, _ = VARIANTS[variant]
    path = resolve_hypes_path(f"hypes_yaml/tiny/{base}.yaml")
    h = edit_hypes(load_hypes(path), edits, path)
    h["name"] = f"{h['name']}__{variant}"
    h = override_data_dirs(h, data_root)
    tp = h["train_params"]
    tp.update(epoches=int(epochs), eval_freq=int(eval_freq), save_freq=int(epochs), select_by="val_ap50")
    return h


# --------------------------------------------------------------------------------------------------------
# data
# --------------------------------------------------------------------------------------------------------
def make_data(out: str, sizes: Dict[str, Tuple[int, int, int, int]], seed: int) -> Dict[str, str]:
    """Simulated clear set + fog copies; returns {name: split folder} with names clear, fog30, fogdef
    (test) and val_fog30, val_fogdef (validate, unlabelled use only: AdaBN)."""
    from opencood_radar.paper.datasets import simulate_root
    from opencood_radar.paper.presets import SimSpec
    from opencood_radar.weather.conditions import resolve
    from opencood_radar.weather.convert import convert_dataset

    root = os.path.join(out, "data", "opv2v_r")
    marker = os.path.join(out, "data", "done.json")
    sets = {"clear": os.path.join(root, "test"), "val_clear": os.path.join(root, "validate")}
    fogs = {"fog30": 30.0, "fogdef": None}
    for name in fogs:
        sets[name] = os.path.join(out, "data", name, "test")
        sets["val_" + name] = os.path.join(out, "data", name, "validate")
    if os.path.isfile(marker):
        return sets
    t0 = time.time()
    specs = {k: SimSpec(*v) for k, v in sizes.items()}
    simulate_root(root, specs, seed=seed, image_size=(96, 64), cameras=False, progress=False)
    info = {"sizes": sizes, "seed": seed, "fogs": {}}
    for name, vis in fogs.items():
        cfg = resolve("fog", None, None, vis, None)
        for split in ("test", "validate"):
            s = convert_dataset(os.path.join(root, split), os.path.join(out, "data", name, split), "fog", seed=0,
                                visibility=vis, progress=False, camera_weather="off")
            if s.failed:
                raise RuntimeError(f"fog {name} {split}: {len(s.failed)} frame(s) failed")
            lid = s.lidar
            info["fogs"][f"{name}/{split}"] = {
                "visibility_m": cfg["visibility"], "fog_model": cfg["fog_model"],
                "fog_convention": cfg["fog_convention"] or "lisa (visibility given: convention-free)",
                "lidar_kept_pct": 100.0 * lid["kept"] / max(lid["points_in"], 1)}
    info["seconds"] = time.time() - t0
    atomic_write_text(marker, json.dumps(info, indent=1))
    log(f"data: {info}")
    return sets


def lidar_retention(clear_dir: str, fog_dir: str, edges=RANGE_EDGES + (200.0,)) -> Dict[str, float]:
    """Share of LiDAR returns a fog copy keeps, by horizontal range from the sensor (every CAV's ``.pcd``)."""
    from opencood_radar.data.io.pcd import read_pcd_fields

    n_c = np.zeros(len(edges) - 1)
    n_f = np.zeros(len(edges) - 1)
    for dp, _, files in os.walk(clear_dir):
        for f in files:
            if not f.endswith(".pcd"):
                continue
            rel = os.path.relpath(os.path.join(dp, f), clear_dir)
            for arr, acc in ((os.path.join(dp, f), n_c), (os.path.join(fog_dir, rel), n_f)):
                xyz = read_pcd_fields(arr, ("x", "y"))
                r = np.hypot(xyz[:, 0], xyz[:, 1])
                acc += np.histogram(r, bins=edges)[0]
    return {f"{edges[i]:g}-{edges[i + 1]:g}": float(n_f[i] / n_c[i]) if n_c[i] else float("nan")
            for i in range(len(edges) - 1)}


# --------------------------------------------------------------------------------------------------------
# training
# --------------------------------------------------------------------------------------------------------
def run_dir_of(out: str, variant: str, seed: int) -> str:
    return os.path.join(out, "runs", f"{variant}_s{seed}")


def train_run(out: str, variant: str, seed: int, epochs: int, eval_freq: int) -> str:
    from opencood_radar import training
    from opencood_radar.eval.runner import validation_ap50

    rd = run_dir_of(out, variant, seed)
    marker = os.path.join(rd, "done.json")
    if os.path.isfile(marker):
        return rd
    h = variant_hypes(variant, os.path.join(out, "data", "opv2v_r"), epochs, eval_freq)
    os.makedirs(rd, exist_ok=True)
    t0, c0 = time.time(), time.process_time()
    training.train(h, model_dir=rd, epochs=epochs, seed=seed, device="cpu", progress=False, log=lambda *a: None,
                   val_ap=validation_ap50)
    from opencood_radar.training.select import selected_epoch
    rec = {"variant": variant, "seed": seed, "epochs": epochs, "selected_epoch": selected_epoch(rd),
           "wall_s": time.time() - t0, "cpu_s": time.process_time() - c0}
    atomic_write_text(marker, json.dumps(rec, indent=1))
    log(f"trained {variant} seed {seed}: {rec}")
    return rd


# --------------------------------------------------------------------------------------------------------
# test-time interventions
# --------------------------------------------------------------------------------------------------------
class ZeroBranch:
    """Context: the pillar features of one branch (``lidar`` / ``radar``) are zeroed before the scatter, i.e.
    that modality's BEV channels are empty (the Doppler mask, computed from the raw radar points, is kept)."""

    def __init__(self, model, kind: Optional[str]):
        self.model, self.kind = model, kind

    def __enter__(self):
        if self.kind is None:
            return self
        br = self.model.branches[self.kind]
        orig = br.pillars

        def zeroed(batch):
            f, c = orig(batch)
            return f * 0.0, c

        br.pillars = zeroed
        self._orig = orig
        return self

    def __exit__(self, *exc):
        if self.kind is not None:
            del self.model.branches[self.kind].pillars  # back to the class method
        return False


def bn_modules(model, scope: str) -> List[torch.nn.Module]:
    """BatchNorm modules of ``scope``: ``attention`` (the Eq. (7) Norm) or ``all``."""
    bns = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    if scope == "all":
        return bns
    sp = getattr(model.pipeline.attention, "spatial", None)
    return [sp.norm] if sp is not None and isinstance(sp.norm, torch.nn.modules.batchnorm._BatchNorm) else []


@torch.no_grad()
def adabn(model, hypes: dict, split_dir: str, scope: str, max_frames: int = 64) -> int:
    """AdaBN: reset the running statistics of the ``scope`` BatchNorms and re-estimate them (cumulative
    average) from unlabelled frames of ``split_dir`` -- those modules in train mode, everything else in eval
    mode (Where2comm's training-time random communication stays off). Returns the frames used."""
    from opencood_radar.eval.runner import build_eval_dataset
    from opencood_radar.training.data import make_loader
    from opencood_radar.training.ddp import to_device

    bns = bn_modules(model, scope)
    if not bns:
        return 0
    model.eval()
    for m in bns:
        m.reset_running_stats()
        m.momentum = None
        m.train()
    ds = build_eval_dataset(hypes, split_dir)
    loader = make_loader(ds, 1, train=False, collate="test")
    n = 0
    for i, batch in enumerate(loader):
        if i >= max_frames:
            break
        model(to_device(batch, "cpu")["ego"])
        n += 1
    model.eval()
    return n


# --------------------------------------------------------------------------------------------------------
# evaluation
# --------------------------------------------------------------------------------------------------------
def eval_one(out: str, variant: str, seed: int, cond: str, mode: str, sets: Dict[str, str]) -> dict:
    """Cached AP stats of one run on one set under one test-time mode (``full``, ``lidar0``, ``radar0``,
    ``adabn_att``, ``adabn_all``)."""
    from opencood_radar.eval.runner import evaluate_split
    from opencood_radar.training.checkpoint import load_trained

    path = os.path.join(out, "evals", f"{variant}_s{seed}__{cond}__{mode}.pkl")
    if os.path.isfile(path):
        with open(path, "rb") as fh:
            return pickle.load(fh)
    hypes, model, ep = load_trained(run_dir_of(out, variant, seed), "cpu")
    extra = {}
    if mode.startswith("adabn_"):
        extra["adabn_frames"] = adabn(model, hypes, sets["val_" + cond], mode.split("_", 1)[1])
    if mode == "gates_off":  # every gain g = 0: each gate of Eq. (6)-(8) is then exactly the identity
        with torch.no_grad():
            for m in (model.pipeline.attention.pre, model.pipeline.attention.channel, model.pipeline.attention.spatial):
                if m is not None:
                    m.gamma_raw.zero_()
    kind = {"lidar0": "lidar", "radar0": "radar"}.get(mode)
    with ZeroBranch(model, kind):
        res = evaluate_split(model, hypes, sets[cond], "cpu", progress=False, range_edges=RANGE_EDGES)
    rec = {"scenario_stats": res["scenario_stats"]["C"], "range_stats": res["range_stats"]["C"],
           "ap_50": res["splits"]["C"]["ap_50"], "frames": res["frames"], "epoch": ep, **extra}
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            pickle.dump(rec, fh)
    return rec


# --------------------------------------------------------------------------------------------------------
# attention probes
# --------------------------------------------------------------------------------------------------------
class Probe:
    """Forward hooks recording, per frame, the Eq. (6)-(8) quantities of one Where2comm model."""

    def __init__(self, model):
        self.model = model
        self.rec: Dict[str, List] = {}
        self.hooks = []
        att = model.pipeline.attention
        self.att = att
        if model.doppler is not None:
            self.hooks.append(model.doppler.register_forward_hook(lambda m, i, o: self._add("M", o)))
        if att.spatial is not None:
            sp = att.spatial
            self.hooks.append(sp.conv.register_forward_hook(lambda m, i, o: self._add("conv", o)))
            self.hooks.append(sp.register_forward_hook(lambda m, i, o: self._add("spatial_in", i[0])))
        if att.channel is not None:
            ch = att.channel
            self.hooks.append(ch.register_forward_hook(lambda m, i, o: self._add("w", ch.channel_weights(i[0]))))
        for kind, br in model.branches.items():
            self.hooks.append(br.vfe.register_forward_hook(lambda m, i, o, k=kind: self._add(f"pillars_{k}", o)))

    def _add(self, key, t):
        self.rec.setdefault(key, []).append(t.detach().float().clone())

    def reset(self):
        self.rec = {}

    def close(self):
        for h in self.hooks:
            h.remove()


def gains(model) -> Dict[str, float]:
    att = model.pipeline.attention
    out = {}
    for name in ("pre", "channel", "spatial"):
        m = getattr(att, name)
        if m is not None:
            out[name] = float(m.gamma)
    return out


def gt_cells(batch_ego: dict, hw: Tuple[int, int], lidar_range) -> np.ndarray:
    """Boolean (H, W) map of the output-grid cells holding a GT object centre (the ego's boxes)."""
    H, W = hw
    cen = batch_ego["object_bbx_center"][0].numpy()
    mask = batch_ego["object_bbx_mask"][0].numpy().astype(bool)
    x0, y0, x1, y1 = lidar_range[0], lidar_range[1], lidar_range[3], lidar_range[4]
    out = np.zeros((H, W), bool)
    for x, y in cen[mask][:, :2]:
        i = int((y - y0) / (y1 - y0) * H)
        j = int((x - x0) / (x1 - x0) * W)
        if 0 <= i < H and 0 <= j < W:
            out[max(i - 1, 0):i + 2, max(j - 1, 0):j + 2] = True
    return out


@torch.no_grad()
def probe_run(out: str, variant: str, seed: int, sets: Dict[str, str], max_frames: int = 16,
              conds: Sequence[str] = CONDITIONS) -> dict:
    """Attention statistics of one run on the same test frames in each condition (cached)."""
    from opencood_radar.eval.runner import build_eval_dataset
    from opencood_radar.training.checkpoint import load_trained
    from opencood_radar.training.data import make_loader
    from opencood_radar.training.ddp import to_device

    path = os.path.join(out, "probes", f"{variant}_s{seed}.pkl")
    if os.path.isfile(path):
        with open(path, "rb") as fh:
            return pickle.load(fh)
    hypes, model, ep = load_trained(run_dir_of(out, variant, seed), "cpu")
    model.eval()
    rng = hypes["preprocess"]["cav_lidar_range"]
    probe = Probe(model)
    sp = model.pipeline.attention.spatial
    res: Dict[str, Any] = {"gains": gains(model), "epoch": ep, "cond": {}}
    if sp is not None and isinstance(sp.norm, torch.nn.BatchNorm2d):
        res["bn_running"] = {"mean": float(sp.norm.running_mean[0]), "var": float(sp.norm.running_var[0]),
                             "weight": float(sp.norm.weight[0]), "bias": float(sp.norm.bias[0])}
    example = {}
    for cond in conds:
        ds = build_eval_dataset(hypes, sets[cond])
        loader = make_loader(ds, 1, train=False, collate="test")
        acc: Dict[str, List[float]] = {}

        def put(k, v):
            acc.setdefault(k, []).append(float(v))

        for fi, batch in enumerate(loader):
            if fi >= max_frames:
                break
            probe.reset()
            b = to_device(batch, "cpu")["ego"]
            model(b)
            r = probe.rec
            nl = r.get("pillars_lidar", [torch.zeros(0)])[0].shape[0]
            put("lidar_pillars", nl)
            if "M" in r:
                M = r["M"][0]
                occ = M > 0
                put("M_mean", M.mean())
                put("M_occupied_frac", occ.float().mean())
                put("M_gt0.5_frac", (M > 0.5).float().mean())
            g = res["gains"]
            if "M" in r and "pre" in g:
                mult = 1.0 + g["pre"] * r["M"][0]
                put("pre_mult_mean_on_radar_cells", mult[r["M"][0] > 0].mean() if (r["M"][0] > 0).any() else 1.0)
                put("pre_mult_max", mult.max())
            if "w" in r:
                w = torch.cat([x.flatten() for x in r["w"]])
                put("w_mean", w.mean())
                put("w_sat_frac", ((w > 0.95) | (w < 0.05)).float().mean())
            if "conv" in r and sp is not None:
                # calls: [0] single-agent maps (N CAVs), [1] fused map (ego)
                for ci, tag in enumerate(("single", "fused")):
                    if ci >= len(r["conv"]):
                        continue
                    z = r["conv"][ci]
                    a = sp.norm(z) if not isinstance(sp.norm, torch.nn.Identity) else z
                    A = torch.sigmoid(a)
                    A0 = A[0, 0].numpy()  # the ego's map
                    put(f"A_mean_{tag}", A.mean())
                    put(f"A_sat_frac_{tag}", ((A > 0.95) | (A < 0.05)).float().mean())
                    put(f"conv_mean_{tag}", z.mean())
                    put(f"conv_std_{tag}", z.std())
                    if "bn_running" in res:
                        rm, rv = res["bn_running"]["mean"], res["bn_running"]["var"]
                        put(f"bn_z_mean_{tag}", (z.mean() - rm) / np.sqrt(rv + 1e-5))
                        put(f"bn_var_ratio_{tag}", z.var() / (rv + 1e-5))
                    gt = gt_cells(b, A0.shape, rng)
                    if gt.any() and (~gt).any():
                        put(f"A_obj_{tag}", A0[gt].mean())
                        put(f"A_bg_{tag}", A0[~gt].mean())
                    if "spatial" in g:
                        put(f"sp_mult_mean_{tag}", (1.0 + g["spatial"] * A).mean())
                    if fi == 0 and tag == "single":
                        example[cond] = {"A": A0.copy(), "gt": gt}
            if fi == 0:
                ex = example.setdefault(cond, {})
                if "M" in r:
                    ex["M"] = r["M"][0][0, 0].numpy().copy()
                if "spatial_in" in r:
                    ex["F"] = r["spatial_in"][0][0].abs().sum(0).numpy().copy()
        res["cond"][cond] = {k: (float(np.mean(v)), float(np.std(v)), len(v)) for k, v in acc.items()}
    probe.close()
    res["example"] = example
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            pickle.dump(res, fh)
    return res


# --------------------------------------------------------------------------------------------------------
# tables
# --------------------------------------------------------------------------------------------------------
def _cell(c: Optional[dict], pct: bool = True) -> str:
    if not c or c.get("value") is None or not np.isfinite(c.get("value", float("nan"))):
        return "n/a"
    f = 100.0 if pct else 1.0
    s = f"{f * c['value']:.1f}"
    if np.isfinite(c.get("lo", float("nan"))):
        s += f" [{f * c['lo']:.1f}, {f * c['hi']:.1f}]"
    return s


class Tables:
    def __init__(self, out: str, seeds: Sequence[int], n_boot: int):
        self.out, self.seeds, self.n = out, list(seeds), n_boot
        self.md: List[str] = []
        self.csv: Dict[str, List[List[str]]] = {}
        self.js: Dict[str, Any] = {}

    def seeds_of(self, variant, cond, mode="full"):
        return [s for s in self.seeds
                if os.path.isfile(os.path.join(self.out, "evals", f"{variant}_s{s}__{cond}__{mode}.pkl"))]

    def arm(self, variant, cond, mode="full", band=None, seeds=None):
        arms = []
        for s in (self.seeds if seeds is None else seeds):
            p = os.path.join(self.out, "evals", f"{variant}_s{s}__{cond}__{mode}.pkl")
            if not os.path.isfile(p):
                continue
            with open(p, "rb") as fh:
                rec = pickle.load(fh)
            arms.append(rec["scenario_stats"] if band is None else rec["range_stats"][band])
        return arms or None

    def ap(self, arm):
        from opencood_radar.eval.bootstrap import bootstrap_ap
        return None if not arm else bootstrap_ap(arm, 0.5, n=self.n, seed=0)

    def eff(self, a, b):
        from opencood_radar.eval.bootstrap import bootstrap_effect
        if not a or not b or len(a) != len(b):
            return None
        return bootstrap_effect(a, b, "diff", 0.5, n=self.n, seed=0)

    def within(self, va, ca, ma, vb, cb, mb):
        """Effect (b - a) of a test-time change on the *same* trained models: per seed AP_b - AP_a, averaged over
        the seeds both have; scenarios resampled (one draw for all arms), seeds held fixed (each seed is paired
        with itself). The interval is the test-set uncertainty of the effect on these trained models."""
        from opencood_radar.eval.bootstrap import bootstrap_statistic

        common = [s for s in self.seeds_of(va, ca, ma) if s in self.seeds_of(vb, cb, mb)]
        if not common:
            return None
        arms = {}
        for s in common:
            arms[f"a{s}"] = self.arm(va, ca, ma, seeds=[s])[0]
            arms[f"b{s}"] = self.arm(vb, cb, mb, seeds=[s])[0]
        return bootstrap_statistic(arms, lambda x: float(np.mean([x[f"b{s}"] - x[f"a{s}"] for s in common])),
                                   0.5, n=self.n, seed=0)

    def paired(self, va, ca, ma, vb, cb, mb, band=None):
        """Paired effect (b - a) over the seeds both arms have (seed k of a paired with seed k of b)."""
        common = [s for s in self.seeds_of(va, ca, ma) if s in self.seeds_of(vb, cb, mb)]
        if not common:
            return None
        return self.eff(self.arm(va, ca, ma, band, common), self.arm(vb, cb, mb, band, common))

    def table(self, name: str, title: str, header: List[str], rows: List[List[str]], note: str = ""):
        self.csv[name] = [header] + rows
        md = [f"### {title}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        md += ["| " + " | ".join(r) + " |" for r in rows]
        if note:
            md += ["", note]
        self.md += md + [""]

    def write(self):
        d = os.path.join(self.out, "tables")
        os.makedirs(d, exist_ok=True)
        atomic_write_text(os.path.join(d, "tables.md"), "\n".join(self.md) + "\n")
        for name, rows in self.csv.items():
            atomic_write_text(os.path.join(d, f"{name}.csv"),
                              "\n".join(",".join('"' + c.replace('"', "'") + '"' for c in r) for r in rows) + "\n")
        atomic_write_text(os.path.join(d, "tables.json"), json.dumps(self.js, indent=1, default=float))


def build_tables(out: str, variants: Sequence[str], seeds: Sequence[int], n_boot: int,
                 probes: Dict[str, List[dict]]) -> Tables:
    from opencood_radar.eval.metrics import band_label, range_bands

    T = Tables(out, seeds, n_boot)
    # ---- ladder
    rows, js = [], {}
    for v in variants:
        arms = {c: T.arm(v, c) for c in CONDITIONS}
        cells = {c: T.ap(arms[c]) for c in CONDITIONS}
        d30, ddef = T.within(v, "clear", "full", v, "fog30", "full"), T.within(v, "clear", "full", v, "fogdef", "full")
        nseed = len(arms["clear"] or [])
        per = cells["clear"].get("per_seed") if cells["clear"] else None
        rows.append([VARIANTS[v][2], str(nseed), _cell(cells["clear"]), _cell(cells["fog30"]), _cell(d30),
                     _cell(cells["fogdef"]), _cell(ddef)])
        js[v] = {"cells": cells, "drop_fog30": d30, "drop_fogdef": ddef, "per_seed_clear": per}
    T.js["ladder"] = js
    T.table("ladder", "AP@0.5 (%) clear vs fog, 95 % scenario-bootstrap interval (seeds pooled and resampled); "
            "fog - clear: "
            "the drop of the same trained models (per seed, averaged; scenarios paired, seeds held fixed)",
            ["variant", "seeds", "clear", "fog 30 m", "fog30 - clear", "fog default", "fogdef - clear"], rows)
    # ---- per seed
    rows = []
    for v in variants:
        for s in seeds:
            row = [VARIANTS[v][2], str(s)]
            for c in CONDITIONS:
                p = os.path.join(out, "evals", f"{v}_s{s}__{c}__full.pkl")
                if os.path.isfile(p):
                    with open(p, "rb") as fh:
                        row.append(f"{100 * pickle.load(fh)['ap_50']:.1f}")
                else:
                    row.append("n/a")
            sel = os.path.join(run_dir_of(out, v, s), "done.json")
            row.append(str(json.load(open(sel)).get("selected_epoch")) if os.path.isfile(sel) else "n/a")
            rows.append(row)
    T.table("per_seed", "AP@0.5 (%) per training seed (point estimates) and the epoch chosen on validate",
            ["variant", "seed", "clear", "fog 30 m", "fog default", "selected epoch"], rows)
    # ---- paired vs LR
    if "lr" in variants:
        rows = []
        for v in variants:
            if v == "lr":
                continue
            row = [VARIANTS[v][2]]
            for c in CONDITIONS:
                row.append(_cell(T.paired("lr", c, "full", v, c, "full")))
            rows.append(row)
        T.table("vs_lr", "AP@0.5 difference (points) variant - LR: scenarios paired, seeds of each model resampled "
            "(between-model comparison: the interval covers training-seed variation)",
                ["variant", "clear", "fog 30 m", "fog default"], rows)
    # ---- relative drop, and how it compares with LR's ("does LRA lose more than LR?")
    from opencood_radar.eval.bootstrap import bootstrap_statistic

    def ratio(x, a, b):
        return x[b] / x[a] - 1.0 if x[a] > 0 else float("nan")

    rows = []
    for v in variants:
        row = [VARIANTS[v][2]]
        for c in ("fog30", "fogdef"):
            arms = {"c": T.arm(v, "clear"), "f": T.arm(v, c)}
            row.append(_cell(bootstrap_statistic(arms, lambda x: ratio(x, "c", "f"), 0.5, n=n_boot, seed=0)
                             if all(arms.values()) else None))
            if v != "lr" and "lr" in variants:
                arms.update(lc=T.arm("lr", "clear"), lf=T.arm("lr", c))
                ok = all(arms.values())
                row.append(_cell(bootstrap_statistic(
                    arms, lambda x: ratio(x, "c", "f") - ratio(x, "lc", "lf"), 0.5, n=n_boot, seed=0) if ok else None))
            else:
                row.append("-")
        rows.append(row)
    T.table("relative_drop", "Relative AP@0.5 change in fog (fog / clear - 1, %) and its difference from LR's "
            "(points of %; < 0: loses a larger share than LR); scenarios paired, seeds resampled",
            ["variant", "fog 30 m", "minus LR's", "fog default", "minus LR's"], rows)
    # ---- ranges
    bands = [band_label(b) for b in range_bands(list(RANGE_EDGES))]
    rows = []
    for v in variants:
        for c in CONDITIONS:
            rows.append([VARIANTS[v][2], COND_LABEL[c]] + [_cell(T.ap(T.arm(v, c, band=b))) for b in bands])
    T.table("ranges", "AP@0.5 (%) by BEV range band (detections and GT restricted to the band)",
            ["variant", "set"] + bands, rows)
    # ---- modality
    rows = []
    for v in MODALITY_VARIANTS:
        if v not in variants:
            continue
        for c in CONDITIONS:
            rows.append([VARIANTS[v][2], COND_LABEL[c]] +
                        [_cell(T.ap(T.arm(v, c, m))) for m in ("full", "lidar0", "radar0")])
    T.table("modality", "Test-time modality ablation: AP@0.5 (%) with the LiDAR / radar pillar features zeroed",
            ["variant", "set", "both", "LiDAR zeroed (radar only)", "radar zeroed (LiDAR only)"], rows)
    # ---- gates off
    rows = []
    for v in GATES_OFF_VARIANTS:
        if v not in variants:
            continue
        for c in CONDITIONS:
            rows.append([VARIANTS[v][2], COND_LABEL[c], _cell(T.ap(T.arm(v, c))), _cell(T.ap(T.arm(v, c, "gates_off"))),
                         _cell(T.within(v, c, "full", v, c, "gates_off"))])
    T.table("gates_off", "What A contributes: AP@0.5 (%) as trained vs every learned gain set to 0 at test time "
            "(the three gates then are exactly the identity)",
            ["variant", "set", "as trained", "gains = 0", "effect"], rows)
    # ---- norm
    rows = []
    for v in ADABN_VARIANTS:
        if v not in variants:
            continue
        for c in ("fog30", "fogdef"):
            row = [VARIANTS[v][2], COND_LABEL[c], _cell(T.ap(T.arm(v, c)))]
            for m in ("adabn_att", "adabn_all"):
                a = T.arm(v, c, m)
                row += [_cell(T.ap(a)), _cell(T.within(v, c, "full", v, c, m))]
            rows.append(row)
    for v in ("lra_gn", "lra_nonorm", "lr_a_g1"):
        if v in variants:
            for c in CONDITIONS:
                rows.append([VARIANTS[v][2], COND_LABEL[c], _cell(T.ap(T.arm(v, c)))] + ["-"] * 4)
    T.table("norm", "Eq. (7) Norm: BatchNorm running statistics vs re-estimated on unlabelled fog *validate* frames "
            "(AdaBN), and batch-independent norms trained from scratch",
            ["variant", "set", "as trained", "AdaBN Eq.7 Norm only", "effect", "AdaBN every BN", "effect"], rows)
    # ---- attention
    keys = ["lidar_pillars", "M_mean", "w_mean", "w_sat_frac", "A_mean_single", "A_sat_frac_single",
            "A_obj_single", "A_bg_single", "A_mean_fused", "A_obj_fused", "A_bg_fused", "bn_z_mean_single",
            "bn_var_ratio_single", "bn_z_mean_fused", "sp_mult_mean_single", "pre_mult_mean_on_radar_cells"]
    rows = []
    for v, recs in probes.items():
        for c in CONDITIONS:
            row = [VARIANTS[v][2], COND_LABEL[c]]
            for k in keys:
                vals = [r["cond"][c][k][0] for r in recs if c in r["cond"] and k in r["cond"][c]]
                row.append(f"{np.mean(vals):.3g}" if vals else "-")
            rows.append(row)
        gs = {}
        for r in recs:
            for k, g in r["gains"].items():
                gs.setdefault(k, []).append(g)
        T.js.setdefault("gains", {})[v] = gs
    T.table("attention", "Attention on the same test frames, clear vs fog (means over frames and seeds)",
            ["variant", "set"] + keys, rows,
            "lidar_pillars: LiDAR pillars per frame (all CAVs); M: Doppler mask; w: channel-gate weights, sat = "
            "share < 0.05 or > 0.95; A: Eq. (7) map (single = per-CAV maps before communication, fused = the ego's "
            "fused map), obj / bg = mean A at GT centre cells / elsewhere (ego); bn_z_mean: (batch mean of the conv "
            "output - BN running mean) / running std; bn_var_ratio: batch var / running var; sp_mult: mean of "
            "1 + g A (Eq. 8); pre_mult: mean of 1 + g_pre M on radar cells (Eq. 6).")
    rows = [[VARIANTS[v][2]] + [", ".join(f"{x:.3g}" for x in T.js["gains"][v].get(k, [])) or "-"
                                for k in ("pre", "channel", "spatial")] for v in probes]
    T.table("gains", "Learned gains per seed (g_pre Eq. 6, g channel gate, g Eq. 8)",
            ["variant", "g_pre", "g_channel", "g_spatial"], rows)
    return T


def attention_figure(out: str, probe: dict, path: str, label: str = "LRA") -> None:
    """One test frame (the ego CAV), each condition a row: |F| (channel sum of the Eq. (7) input), the Doppler
    mask M, the attention map A (GT centre cells dotted) and the histogram of A against clear, with the
    learned gain g and the resulting Eq. (8) factor 1 + g A in the titles."""
    from opencood_radar.paper.figures import pyplot

    plt = pyplot()

    ex = probe["example"]
    g = probe["gains"]
    gs = g.get("spatial", float("nan"))
    conds = [c for c in CONDITIONS if c in ex]
    fig, axes = plt.subplots(len(conds), 4, figsize=(11, 1.7 * len(conds) + 0.7), squeeze=False,
                             gridspec_kw={"width_ratios": [3, 3, 3, 2]})
    for i, c in enumerate(conds):
        e = ex[c]
        for j, (k, title, cmap) in enumerate((("F", "|F| (Eq. 7 input)", "viridis"), ("M", "Doppler mask M", "magma"),
                                              ("A", "A (Eq. 7)", "coolwarm"))):
            ax = axes[i, j]
            if k in e:
                kw = {"vmin": 0, "vmax": 1} if k in ("M", "A") else {}
                ax.imshow(e[k], origin="lower", cmap=cmap, aspect="auto", **kw)
                if k == "A" and "gt" in e:
                    yy, xx = np.nonzero(e["gt"])
                    ax.scatter(xx, yy, s=2, c="k")
                if k == "A":
                    title += f", 1+gA in [{1 + gs * e[k].min():.3f}, {1 + gs * e[k].max():.3f}]"
            ax.set_title(f"{COND_LABEL[c]}: {title}", fontsize=7)
            ax.set_xticks([])
            ax.set_yticks([])
        ax = axes[i, 3]
        if "A" in e:
            ax.hist(e["A"].ravel(), bins=30, range=(0, 1), color="tab:red", alpha=0.7, label=COND_LABEL[c])
            if c != "clear" and "A" in ex.get("clear", {}):
                ax.hist(ex["clear"]["A"].ravel(), bins=30, range=(0, 1), histtype="step", color="k", label="clear")
            ax.legend(fontsize=6)
        ax.tick_params(labelsize=6)
        ax.set_title("histogram of A", fontsize=7)
    nan = float("nan")
    fig.suptitle(f"{label}: g_pre = {g.get('pre', nan):.3g}, g_channel = {g.get('channel', nan):.3g}, "
                 f"g_spatial = {gs:.3g}", fontsize=8)
    fig.tight_layout()
    os.makedirs(os.path.dirname(path), exist_ok=True)
    fig.savefig(path, dpi=60)
    plt.close(fig)


def ladder_figure(ladder: Dict[str, Any], path: str) -> None:
    """AP@0.5 of every variant in clear / fog 30 m / default fog with the 95 % intervals (bars)."""
    from opencood_radar.paper.figures import pyplot

    plt = pyplot()

    vs = [v for v in ladder if ladder[v]["cells"]["clear"]]
    fig, ax = plt.subplots(figsize=(max(4.0, 0.9 * len(vs) + 1.5), 2.6))
    w = 0.27
    for k, (c, col) in enumerate(zip(CONDITIONS, ("tab:blue", "tab:gray", "tab:orange"))):
        xs, ys, lo, hi = [], [], [], []
        for i, v in enumerate(vs):
            cell = ladder[v]["cells"][c]
            if not cell:
                continue
            xs.append(i + (k - 1) * w)
            ys.append(100 * cell["value"])
            lo.append(100 * (cell["value"] - cell["lo"]) if np.isfinite(cell["lo"]) else 0.0)
            hi.append(100 * (cell["hi"] - cell["value"]) if np.isfinite(cell["hi"]) else 0.0)
        ax.bar(xs, ys, w, yerr=[lo, hi], color=col, label=COND_LABEL[c], capsize=2, error_kw={"lw": 0.8})
    ax.set_xticks(range(len(vs)))
    ax.set_xticklabels([VARIANTS[v][2].replace(", ", "\n").replace(" only", "\nonly") for v in vs], fontsize=6)
    ax.set_ylabel("AP@0.5 (%)", fontsize=7)
    ax.tick_params(labelsize=6)
    ax.legend(fontsize=6, ncol=3)
    fig.tight_layout()
    os.makedirs(os.path.dirname(path), exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)


# --------------------------------------------------------------------------------------------------------
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, help="output folder (cache of every step)")
    ap.add_argument("--quick", action="store_true", help="plumbing run: tiny data, 1 epoch, 1 seed, LR / LR+A / LRA")
    ap.add_argument("--variants", nargs="+", default=None, help=f"default: {' '.join(DEFAULT_VARIANTS)}")
    ap.add_argument("--seeds", type=int, default=2, help="training seeds 0..N-1")
    ap.add_argument("--seed_list", type=int, nargs="+", default=None, help="explicit seeds (overrides --seeds)")
    ap.add_argument("--epochs", type=int, default=None, help="epochs per run, the best validate epoch is kept "
                    "(default 24; --quick 1)")
    ap.add_argument("--eval_freq", type=int, default=2, help="validate every N epochs (selection candidates)")
    ap.add_argument("--bootstrap", type=int, default=None, help="replicates (default 1000; --quick 100)")
    ap.add_argument("--runs", nargs="+", default=None,
                    help="explicit training order variant:seed ... (train stage; overrides --variants x seeds)")
    ap.add_argument("--stage", choices=("data", "train", "eval", "tables", "all"), default="all")
    ap.add_argument("--no_adabn", action="store_true")
    ap.add_argument("--figure", default=None, help="also write the attention figure here (PNG)")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    t0, c0 = time.time(), time.process_time()
    variants = list(a.variants or (("lr", "lr_a", "lra") if a.quick else DEFAULT_VARIANTS))
    for v in variants:
        if v not in VARIANTS:
            ap.error(f"--variants: unknown {v!r}; known: {', '.join(VARIANTS)}")
    seeds = a.seed_list or list(range(1 if a.quick else a.seeds))
    epochs = a.epochs if a.epochs is not None else (1 if a.quick else 24)
    eval_freq = 1 if a.quick else a.eval_freq
    n_boot = a.bootstrap if a.bootstrap is not None else (100 if a.quick else 1000)
    sets = make_data(a.out, QUICK_DATA if a.quick else FULL_DATA, seed=7)
    if a.stage == "data":
        return 0
    if a.stage in ("train", "all"):
        order = [(r.split(":")[0], int(r.split(":")[1])) for r in a.runs] if a.runs else \
            [(v, s) for s in seeds for v in variants]
        for v, s in order:
            if v not in VARIANTS:
                ap.error(f"--runs: unknown variant {v!r}")
            train_run(a.out, v, s, epochs, eval_freq)
        if a.stage == "train":
            return 0
    if a.stage in ("eval", "all"):
        for s in seeds:
            for v in variants:
                if not os.path.isfile(os.path.join(run_dir_of(a.out, v, s), "done.json")):
                    continue
                for c in CONDITIONS:
                    eval_one(a.out, v, s, c, "full", sets)
                    if v in MODALITY_VARIANTS:
                        for m in ("lidar0", "radar0"):
                            eval_one(a.out, v, s, c, m, sets)
                    if v in GATES_OFF_VARIANTS:
                        eval_one(a.out, v, s, c, "gates_off", sets)
                    if c != "clear" and not a.no_adabn and v in ADABN_VARIANTS:
                        for m in (("adabn_all",) if v == "lr" else ("adabn_att", "adabn_all")):
                            eval_one(a.out, v, s, c, m, sets)
            log(f"evaluated seed {s}")
    probes: Dict[str, List[dict]] = {}
    for v in variants:
        if "attention" not in VARIANTS[v][0] and not (v.startswith("lr_") or v.startswith("lra")):
            continue
        for s in seeds:
            if os.path.isfile(os.path.join(run_dir_of(a.out, v, s), "done.json")):
                probes.setdefault(v, []).append(probe_run(a.out, v, s, sets, max_frames=4 if a.quick else 16))
    T = build_tables(a.out, variants, seeds, n_boot, probes)
    fig = os.path.join(a.out, "figures", "attention_clear_vs_fog.png")
    pv = "lra" if "lra" in probes else (next(iter(probes)) if probes else None)
    if pv:
        attention_figure(a.out, probes[pv][0], fig, f"{VARIANTS[pv][2]} (seed {seeds[0]})")
        if a.figure:
            attention_figure(a.out, probes[pv][0], a.figure, f"{VARIANTS[pv][2]} (seed {seeds[0]})")
    budget = {"wall_s": time.time() - t0, "cpu_s_this_process": time.process_time() - c0,
              "train": {os.path.basename(d): json.load(open(os.path.join(a.out, "runs", d, "done.json")))
                        for d in sorted(os.listdir(os.path.join(a.out, "runs")))
                        if os.path.isfile(os.path.join(a.out, "runs", d, "done.json"))}}
    T.js["budget"] = budget
    T.js["data"] = json.load(open(os.path.join(a.out, "data", "done.json")))
    ret_path = os.path.join(a.out, "data", "retention.json")
    if not os.path.isfile(ret_path):
        atomic_write_text(ret_path, json.dumps({c: lidar_retention(sets["clear"], sets[c]) for c in CONDITIONS[1:]}))
    T.js["lidar_retention"] = ret = json.load(open(ret_path))
    bands = list(next(iter(ret.values())))
    T.table("retention", "Share of LiDAR returns the fog keeps, by horizontal range from the sensor (test set)",
            ["set"] + [f"{b} m" for b in bands], [[COND_LABEL[c]] + [f"{100 * ret[c][b]:.0f} %" for b in bands]
                                                  for c in ret])
    T.write()
    ladder_figure(T.js["ladder"], os.path.join(a.out, "figures", "ladder_clear_vs_fog.png"))
    log(f"tables: {os.path.join(a.out, 'tables', 'tables.md')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
