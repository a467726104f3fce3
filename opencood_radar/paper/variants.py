"""The models the paper compares: its six variants, the Table 5 ablations, the Table 4 baselines, and their hypes.

Variants: ``hypes_yaml/<preset dir>/<variant>.yaml`` for the six paper variants; the ablation variants of
Table 5 are derived from ``bm2cp_rca`` by the key overrides in :data:`ABLATIONS` when the folder does not ship them.
"""
from __future__ import annotations

import copy
import os
from typing import Any, Dict, List, Tuple

from opencood_radar.config.validate import get_dotted, set_dotted
from opencood_radar.paper.presets import PRESETS, preset_hypes_dir

PAPER_VARIANTS = ("bm2cp_lc", "bm2cp_rc", "bm2cp_rca", "where2comm_l", "where2comm_lr", "where2comm_lra")
# Table 5 ablation rows. A preset folder that ships ``<variant>.yaml`` is used as is; otherwise the row is derived
# from bm2cp_rca by these dotted-key overrides: Temp = radar history frames with Eq. (2) compensation and their
# time lag as a PFN channel; Vel = the velocity channels and the velocity MLP of Eq. (5) in the radar PillarVFE.
_NO_TEMP = {"radar.history_frames": 0, "model.args.pc_params.pillar_vfe.use_time_lag": False}
ABLATIONS: Dict[str, Dict[str, Any]] = {
    "bm2cp_rc_vel_a": dict(_NO_TEMP),
    "bm2cp_rc_a": dict(_NO_TEMP, **{"model.args.pc_params.pillar_vfe.use_velocity": False,
                                    "model.args.pc_params.pillar_vfe.use_velocity_mlp": False}),
}
ABLATION_BASE = "bm2cp_rca"
ALL_VARIANTS = PAPER_VARIANTS + tuple(ABLATIONS)
# Table 4 baselines: Where2comm with another registered fuser, on LiDAR and LiDAR-radar; a row appears when the
# preset's hypes folder ships ``where2comm_<l|lr>_<fuser>.yaml``
BASELINE_FUSERS = ("attfuse", "fcooper", "s_adafusion")
# Table 4 baselines that are detectors of their own (trained zero-shot like ours): a row appears when the preset's
# hypes folder ships ``<variant>.yaml``
BASELINE_DETECTORS = ("scope_l", "slimcomm_lr")
# Table 4's LiDAR-radar denoising baseline (opt-in: --variants ... attfuse_lr_mdd). Not zero-shot: it learns to
# map weather-degraded LiDAR features to clean ones, so it trains on a weather copy of the training split
# (MDD_TRAIN_WEATHER, V2X-R trains with its fog LiDAR) with the clear split as its reference LiDAR.
MDD_VARIANTS = ("attfuse_lr_mdd",)
MDD_TRAIN_WEATHER = "fog"
# the paper's pose / latency figure compares RCA and LRA with SlimComm and AttFuse w/MDD (each where trained)
SWEEP_VARIANTS = ("bm2cp_rca", "where2comm_lra", "slimcomm_lr", "attfuse_lr_mdd")
TRUCKSCENES = (("pp_l", "PP-L (LiDAR-only)"), ("pp_lr", "PP-LR (LiDAR-radar)"), ("pp_lr_a", "PP-LR + A"),
               ("pp_lr_a_vel", "PP-LR + A + Vel"), ("pp_lr_a_vel_temp", "PP-LR + A + Vel + Temp"))


def baseline_variants(hypes_dir: str) -> List[str]:
    """The Table 4 baseline variants whose YAML the hypes folder ships (``where2comm_l_attfuse`` ...,
    then :data:`BASELINE_DETECTORS`)."""
    fusers = [f"where2comm_{m}_{f}" for f in BASELINE_FUSERS for m in ("l", "lr")
              if os.path.isfile(os.path.join(hypes_dir, f"where2comm_{m}_{f}.yaml"))]
    return fusers + [v for v in BASELINE_DETECTORS if os.path.isfile(os.path.join(hypes_dir, f"{v}.yaml"))]


def mdd_variants(hypes_dir: str) -> List[str]:
    """The denoising baselines (:data:`MDD_VARIANTS`) whose YAML the hypes folder ships."""
    return [v for v in MDD_VARIANTS if os.path.isfile(os.path.join(hypes_dir, f"{v}.yaml"))]


def needs_reference(hypes: dict) -> bool:
    """True for a model trained against clean reference LiDAR (AttFuse w/MDD's ``mdd_block``)."""
    return "mdd_block" in ((hypes.get("model") or {}).get("args") or {})


def default_variants(preset: str) -> List[str]:
    """Every paper and ablation variant, plus the Table 4 baselines the preset's hypes folder ships."""
    return list(ALL_VARIANTS) + baseline_variants(preset_hypes_dir(PRESETS[preset]))


def variant_hypes(variant: str, hypes_dir: str) -> dict:
    """Load ``<hypes_dir>/<variant>.yaml``, or (an ablation row the folder does not ship) derive it from
    ``bm2cp_rca`` by :data:`ABLATIONS`."""
    from opencood_radar.config import load_hypes

    shipped = os.path.isfile(os.path.join(hypes_dir, f"{variant}.yaml"))
    base = ABLATION_BASE if variant in ABLATIONS and not shipped else variant
    path = os.path.join(hypes_dir, f"{base}.yaml")
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: hypes YAML of variant {variant!r} not found")
    hypes = copy.deepcopy(load_hypes(path))  # never edit what a loader may share with a later call
    if variant in ABLATIONS and not shipped:
        for k, v in ABLATIONS[variant].items():
            set_dotted(hypes, k, v, path, note=f"ablation override {k!r}")
        hypes["name"] = f"{hypes['name']}__{variant}"
    return hypes


def module_flags(hypes: dict) -> Tuple[bool, bool, bool]:
    """(Vel, A, Temp) of a radar variant, read from its hypes: velocity MLP, attention section, radar history."""
    mod = hypes.get("modality") or {}
    if not mod.get("radar", False):
        return False, False, False
    args = get_dotted(hypes, "model.args", {}) or {}
    vel = bool(get_dotted(args, "pc_params.pillar_vfe.use_velocity_mlp", False) or
               get_dotted(args, "radar_pillar.pillar_vfe.use_velocity_mlp", False))
    att = args.get("attention") is not None
    temp = int(get_dotted(hypes, "radar.history_frames", 0) or 0) > 0
    return vel, att, temp


def uses_camera(hypes: dict) -> bool:
    return bool((hypes.get("modality") or {}).get("camera", False))
