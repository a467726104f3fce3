"""Where each detector part (role: vfe, scatter, backbone, shrink, collab, img, mdd) lives in a source file of
each family and in our template, and which family a source file is."""
from __future__ import annotations

from typing import Dict, Optional

from opencood_radar.config.validate import dotted_leaves, get_dotted
from opencood_radar.errors import ConfigError


# where each part of the detector lives in the source file, by source family
_SOURCE_ROLES = {
    "where2comm": {
        "vfe": "model.args.pillar_vfe", "scatter": "model.args.point_pillar_scatter",
        "backbone": "model.args.base_bev_backbone", "shrink": "model.args.shrink_header",
        # Where2comm's own files: fusion_args; the OPV2V-style Where2comm files of V2X-R / HEAL: where2comm_fusion,
        # the section their point_pillar_where2comm(_lrf) reads, also where the file has a fusion_args beside it
        # (V2X-R's LiDAR/ and 4DRadar/V2XR_where2comm.yaml: that one is read by none of its code; see
        # sections.UNREAD_BESIDE)
        "collab": ("model.args.where2comm_fusion", "model.args.fusion_args"),
    },
    # V2X-R's AttFuse w/MDD (point_pillar_intermediate_lrf_MDD: one pillar_vfe section for LiDAR and radar), or ours
    "mdd": {
        "vfe": ("model.args.pillar_vfe", "model.args.lidar_pillar.pillar_vfe"),
        "scatter": ("model.args.point_pillar_scatter", "model.args.lidar_pillar.point_pillar_scatter"),
        "backbone": "model.args.base_bev_backbone", "mdd": "model.args.mdd_block",
    },
    # Scope (point_pillar_scope, as in V2X-R's Scope files): Where2comm's layout plus the temporal settings
    "scope": {
        "vfe": "model.args.pillar_vfe", "scatter": "model.args.point_pillar_scatter",
        "backbone": "model.args.base_bev_backbone", "shrink": "model.args.shrink_header",
        "collab": "model.args.fusion_args",
    },
    "bm2cp": {
        "vfe": "model.args.pc_params.pillar_vfe", "scatter": "model.args.pc_params.point_pillar_scatter",
        "backbone": "model.args.modality_fusion.bev_backbone", "shrink": "model.args.modality_fusion.shrink_header",
        "collab": "model.args.collaborative_fusion", "img": "model.args.img_params",
    },
}
# ... and where it may live in ours: the first of these paths our template has (so a re-organised template is
# followed without a change here); None when the template has none (e.g. no camera branch in Where2comm)
_TARGET_ROLES = {
    # a radar-only Where2comm (R, R_A) has no LiDAR branch: the source's pillar settings feed its radar branch
    "vfe": ["model.args.lidar_pillar.pillar_vfe", "model.args.pc_params.pillar_vfe", "model.args.radar_pillar.pillar_vfe"],
    "scatter": ["model.args.lidar_pillar.point_pillar_scatter", "model.args.pc_params.point_pillar_scatter",
                "model.args.radar_pillar.point_pillar_scatter"],
    "backbone": ["model.args.base_bev_backbone", "model.args.modality_fusion.bev_backbone"],
    "shrink": ["model.args.shrink_header", "model.args.modality_fusion.shrink_header"],
    "collab": ["model.args.fusion_args", "model.args.collaborative_fusion"],
    "img": ["model.args.img_params"],
    "mdd": ["model.args.mdd_block"],
}


def source_roles(family: str, src: dict) -> Dict[str, str]:
    """role -> the path of that part in the source file: a role with several candidate paths takes the first
    the file has (else the first candidate)."""
    leaves = dotted_leaves(src)
    out = {}
    for role, cands in _SOURCE_ROLES[family].items():
        cands = (cands,) if isinstance(cands, str) else tuple(cands)
        out[role] = next((p for p in cands if any(k == p or k.startswith(p + ".") for k in leaves)), cands[0])
    return out


def target_roles(template: dict) -> Dict[str, Optional[str]]:
    """role -> the path of that part in ``template`` (None where it has none)."""
    leaves = dotted_leaves(template)
    return {role: next((p for p in cands if any(k == p or k.startswith(p + ".") for k in leaves)), None)
            for role, cands in _TARGET_ROLES.items()}




def source_family(src: dict, where: str = "<source>") -> str:
    """``where2comm`` or ``bm2cp`` from ``model.core_method``; ConfigError for anything else."""
    cm = get_dotted(src, "model.core_method", None)
    norm = str(cm).replace("_", "").lower()
    if norm.startswith("pointpillarwhere2comm"):
        return "where2comm"
    if norm.startswith("pointpillarbm2cp"):
        return "bm2cp"
    if norm.startswith(("pointpillarintermediatelrfmdd", "pointpillarattfusemdd")):
        return "mdd"
    if norm.startswith("pointpillarscope"):
        return "scope"
    raise ConfigError(f"{where}: model.core_method: expected a Where2comm (point_pillar_where2comm), BM2CP "
                      f"(point_pillar_bm2cp), V2X-R AttFuse w/MDD (point_pillar_intermediate_lrf_MDD) or Scope "
                      f"(point_pillar_scope) model, got {cm!r}")
