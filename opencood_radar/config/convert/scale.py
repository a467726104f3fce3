"""``hypes convert --scale tiny``: a converted model at CPU size, its structure kept.

The range, voxel size and voxel limits, the channel widths (pillar VFEs, backbone levels, upsampling, shrink
header, fusion, MDD denoiser) and the camera image size are taken from our tiny template of the same variant; the
structure of the source stays: the number of backbone levels and blocks per level (``layer_nums``), the strides,
the ResNet / plain backbone, multi-scale fusion, the communication rule, the heads. Where a list of the source has
another length than the tiny template's, its widths are scaled by the tiny / source ratio of the first level.
Every rewritten key is a ``changed`` row asked for by ``--scale tiny`` (listed apart in the report, never refused
by ``--strict``); the keys that follow them (anchors, fusion width, grids) are then derived as for any conversion.
"""
from __future__ import annotations

from typing import Any, List

from opencood_radar.config.convert.report import Change, _short
from opencood_radar.config.convert.sections import Converting
from opencood_radar.config.validate import get_dotted, has_dotted, set_dotted

SCALES = ("tiny",)
_ASKED = "--scale tiny"


def _set(c: Converting, path: str, value: Any, why: str = "as our tiny template") -> None:
    if not has_dotted(c.out, path):
        return
    old = get_dotted(c.out, path, None)
    if old == value:
        return
    set_dotted(c.out, path, value)
    c.changes.append(Change("changed", path, c.fed.get(path, ""), value, f"--scale tiny: {why}",
                            f"{_short(old)} -> {_short(value)}", _ASKED))
    c.fed[path] = c.fed.get(path) or "(--scale tiny)"


def _widths(src: List[int], tiny: Any) -> List[int]:
    """The tiny template's list when it has the source's length, else the source's scaled by tiny / source."""
    if isinstance(tiny, list) and len(tiny) == len(src):
        return [int(t) for t in tiny]
    ref = tiny[0] if isinstance(tiny, list) and tiny else tiny
    if not isinstance(ref, (int, float)) or not src:
        return list(src)
    r = float(ref) / float(src[0])
    return [max(4, int(round(float(w) * r))) for w in src]


def apply_scale(c: Converting, scale: str, tiny: dict) -> None:
    """Rewrite the converted hypes ``c.out`` to the geometry and widths of the tiny template ``tiny``."""
    out = c.out
    for p in ("preprocess.cav_lidar_range", "preprocess.args.voxel_size", "preprocess.args.max_points_per_voxel",
              "preprocess.args.max_voxel_train", "preprocess.args.max_voxel_test"):
        _set(c, p, get_dotted(tiny, p, None))
    rng = get_dotted(out, "preprocess.cav_lidar_range", None)
    for p in ("postprocess.anchor_args.cav_lidar_range", "postprocess.gt_range"):
        _set(c, p, rng, "= preprocess.cav_lidar_range")
    # point branches: the first VFE width and the scatter width
    for branch in ("model.args.lidar_pillar", "model.args.radar_pillar", "model.args.pc_params"):
        for k in ("pillar_vfe.num_filters", "point_pillar_scatter.num_features", "pillar_vfe.velocity_hidden_dim",
                  "pillar_vfe.velocity_embed_dim"):
            t = get_dotted(tiny, f"{branch}.{k}", None)
            if t is not None:
                _set(c, f"{branch}.{k}", t)
    ro = c.roles_out
    B, S, C = ro.get("backbone"), ro.get("shrink"), ro.get("collab")
    if B:
        tb = get_dotted(tiny, B, None) or {}
        for k in ("num_filters", "num_upsample_filter"):
            cur = get_dotted(out, f"{B}.{k}", None)
            if isinstance(cur, list):
                _set(c, f"{B}.{k}", _widths(cur, tb.get(k)))
    if S:
        cur = get_dotted(out, f"{S}.dim", None)
        if isinstance(cur, list):
            _set(c, f"{S}.dim", _widths(cur, get_dotted(tiny, f"{S}.dim", None)))
        up = get_dotted(out, f"{B}.num_upsample_filter", None) if B else None
        if isinstance(up, list):
            _set(c, f"{S}.input_dim", int(sum(up)), "= sum(num_upsample_filter)")
        dim = get_dotted(out, f"{S}.dim", None)
        if C and isinstance(dim, list) and dim:
            _set(c, f"{C}.in_channels", int(dim[0]), "= shrink_header.dim[0]")
    if ro.get("mdd"):
        for k in ("ch", "ch_mult", "num_res_blocks", "attn_resolutions"):
            t = get_dotted(tiny, f"{ro['mdd']}.model.{k}", None)
            if t is not None:
                _set(c, f"{ro['mdd']}.model.{k}", t)
    if ro.get("img"):
        for k in ("bev_dim",):
            t = get_dotted(tiny, f"{ro['img']}.{k}", None)
            if t is not None:
                _set(c, f"{ro['img']}.{k}", t)
    if get_dotted(tiny, "camera.final_dim", None) is not None:
        _set(c, "camera.final_dim", get_dotted(tiny, "camera.final_dim", None))


def scale_temporal_grid(c: Converting) -> None:
    """Scope's temporal maps have the level-0 grid: follow the (scaled) range after the stride is derived."""
    C = c.roles_out.get("collab")
    if not C or not has_dotted(c.out, f"{C}.temporal_fusion.height"):
        return
    rng = get_dotted(c.out, "preprocess.cav_lidar_range", None)
    vox = get_dotted(c.out, "preprocess.args.voxel_size", None)
    fs = get_dotted(c.out, "postprocess.anchor_args.feature_stride", None)
    if rng and vox and fs:
        _set(c, f"{C}.temporal_fusion.height", int(round((rng[4] - rng[1]) / vox[1] / fs)), "the level-0 grid")
        _set(c, f"{C}.temporal_fusion.width", int(round((rng[3] - rng[0]) / vox[0] / fs)), "the level-0 grid")
