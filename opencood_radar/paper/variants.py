"""The models the paper compares: its six variants, the Table 5 ablations, the Table 4 baselines, and their hypes.

Variants: ``hypes_yaml/<preset dir>/<variant>.yaml`` for the six paper variants; the ablation variants of
Table 5 are derived from ``bm2cp_rca`` by the key overrides in :data:`ABLATIONS` when the folder does not ship them.
The radar-only Where2comm rows (:data:`RADAR_ONLY_VARIANTS`) are opt-in. A preset with a
:class:`~opencood_radar.paper.presets.Geometry` puts its range and voxel size into every variant
(:func:`apply_geometry`).
"""
from __future__ import annotations

import copy
import os
from typing import Any, Dict, List, Optional, Tuple

from opencood_radar.config.validate import get_dotted, set_dotted
from opencood_radar.paper.presets import PRESETS, Geometry, preset_hypes_dir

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
# radar-only Where2comm (opt-in: --variants ... where2comm_r where2comm_r_a): the LiDAR branch off, the radar
# PillarVFE branch on; R+A adds LR+A's Doppler-guided attention. Not one of the paper's rows: the diagnostic of
# how far radar alone sees (V2X-R publishes radar-only / LiDAR-only Where2comm at 0.68-0.86), a row appears when
# the preset's hypes folder ships the YAML
RADAR_ONLY_VARIANTS = ("where2comm_r", "where2comm_r_a")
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


def radar_only_variants(hypes_dir: str) -> List[str]:
    """The radar-only variants (:data:`RADAR_ONLY_VARIANTS`) whose YAML the hypes folder ships."""
    return [v for v in RADAR_ONLY_VARIANTS if os.path.isfile(os.path.join(hypes_dir, f"{v}.yaml"))]


def needs_reference(hypes: dict) -> bool:
    """True for a model trained against clean reference LiDAR (AttFuse w/MDD's ``mdd_block``)."""
    return "mdd_block" in ((hypes.get("model") or {}).get("args") or {})


def default_variants(preset: str) -> List[str]:
    """Every paper and ablation variant, plus the Table 4 baselines the preset's hypes folder ships."""
    return list(ALL_VARIANTS) + baseline_variants(preset_hypes_dir(PRESETS[preset]))


def _same(a: Any, b) -> bool:
    return (isinstance(a, list) and len(a) == len(b) and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                             for x in a) and all(float(x) == float(y) for x, y in zip(a, b)))


def apply_geometry(hypes: dict, geometry: Geometry, where: str = "preset geometry") -> dict:
    """The hypes (unparsed: ``load_hypes(..., parse=False)``) on ``geometry``'s range and voxel size, parsed.

    Every list equal to the file's ``preprocess.cav_lidar_range`` (voxel size) anywhere in the file takes the new
    range (voxel size): the YAMLs hold copies of them (anchors, ``gt_range``, ``model.args``, the fusion's voxel
    size); a camera grid's ``xbound`` / ``ybound`` / ``zbound`` equal to the old [lo, hi, step] of an axis takes the
    new one. Then ``geometry.overrides`` (dotted keys) are set and the file's ``yaml_parser`` fills the grid sizes;
    a value the copies missed is caught by the model's own geometry checks when it is built."""
    from opencood_radar.config.load import parse_hypes

    src = hypes.get("__file__", where)
    old_r = [float(v) for v in get_dotted(hypes, "preprocess.cav_lidar_range", where=src)]
    old_v = [float(v) for v in get_dotted(hypes, "preprocess.args.voxel_size", where=src)]
    new_r, new_v = [float(v) for v in geometry.lidar_range], [float(v) for v in geometry.voxel_size]
    if len(new_r) != 6 or len(new_v) != 3:
        raise ValueError(f"{where}: expected a range of 6 and a voxel size of 3 numbers, got {new_r} and {new_v}")
    axes = [([old_r[i], old_r[i + 3], old_v[i]], [new_r[i], new_r[i + 3], new_v[i]]) for i in range(3)]

    def walk(node):
        items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
        for k, v in list(items):
            if _same(v, old_r):
                node[k] = list(new_r)
            elif _same(v, old_v):
                node[k] = list(new_v)
            elif isinstance(k, str) and k in ("xbound", "ybound", "zbound") and isinstance(v, list) and len(v) == 3:
                for old, new in axes:
                    if _same(v, old):
                        node[k] = list(new)
                        break
            else:
                walk(v)

    walk(hypes)
    for k, v in geometry.overrides.items():
        set_dotted(hypes, k, v, src, note=f"{where} override {k!r}")
    return parse_hypes(hypes, source=src)


def variant_hypes(variant: str, hypes_dir: str, geometry: Optional[Geometry] = None) -> dict:
    """Load ``<hypes_dir>/<variant>.yaml``, or (an ablation row the folder does not ship) derive it from
    ``bm2cp_rca`` by :data:`ABLATIONS`; on ``geometry`` (a preset's, :func:`apply_geometry`) when given."""
    from opencood_radar.config import load_hypes

    shipped = os.path.isfile(os.path.join(hypes_dir, f"{variant}.yaml"))
    base = ABLATION_BASE if variant in ABLATIONS and not shipped else variant
    path = os.path.join(hypes_dir, f"{base}.yaml")
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: hypes YAML of variant {variant!r} not found")
    if geometry is None:
        hypes = copy.deepcopy(load_hypes(path))  # never edit what a loader may share with a later call
    else:
        hypes = apply_geometry(copy.deepcopy(load_hypes(path, parse=False)), geometry)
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
