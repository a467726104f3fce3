"""Keys of ours that must agree with the user's values: copies of the range / voxel size / counts, the output
stride, channel widths and the camera grid (each written as a ``derived`` row)."""
from __future__ import annotations

from typing import Any, Callable

import numpy as np

from opencood_radar.config.convert.reasons import _COPY_SUFFIXES
from opencood_radar.config.convert.report import Change, _short
from opencood_radar.config.convert.sections import Converting
from opencood_radar.config.validate import get_dotted, has_dotted, set_dotted

Derive = Callable[..., None]


def derive_keys(c: Converting) -> None:
    """Keys of ours that must agree with the user's values (copies of the range / voxel / widths)."""
    out, fed, changes = c.out, c.fed, c.changes

    def derive(path: str, value: Any, reason: str, force: bool = False) -> None:
        if not has_dotted(out, path):
            return
        if path in fed and not force:
            return
        if get_dotted(out, path, None) == value and (path in fed or not path.endswith(_COPY_SUFFIXES)):
            return  # nothing to change (reported as kept / moved / added)
        old_src = fed.get(path)
        if old_src:
            reason += f" (the source had {_short(get_dotted(out, path, None))})"
        set_dotted(out, path, value, create=True)
        fed[path] = "(derived)"
        changes.append(Change("derived", path, old_src or "", value, reason))

    _derive_geometry(c, derive)
    _derive_widths(c, derive)
    _derive_camera(c, derive)


def _derive_geometry(c: Converting, derive: Derive) -> None:
    """Copies of the range, voxel size and counts; Scope's level-0 strides; the anchors' feature stride."""
    out, fed, roles, fam_out = c.out, c.fed, c.roles_out, c.fam_out  # noqa: F841
    C, S, B = roles["collab"] or "-", roles["shrink"] or "-", roles["backbone"] or "-"  # noqa: F841
    rng = get_dotted(out, "preprocess.cav_lidar_range", None)
    vox = get_dotted(out, "preprocess.args.voxel_size", None)
    derive("model.args.voxel_size", vox, "= preprocess.args.voxel_size", force=True)
    derive(f"{C}.voxel_size", vox, "= preprocess.args.voxel_size", force=True)
    derive("model.args.lidar_range", rng, "= preprocess.cav_lidar_range", force=True)
    derive("postprocess.anchor_args.cav_lidar_range", rng, "= preprocess.cav_lidar_range")
    derive("postprocess.gt_range", rng, "= preprocess.cav_lidar_range")
    derive("model.args.max_cav", get_dotted(out, "train_params.max_cav", None), "= train_params.max_cav", force=True)
    derive("model.args.anchor_number", get_dotted(out, "postprocess.anchor_args.num", None), "= postprocess.anchor_args.num",
           force=True)
    if fam_out == "scope":  # Scope's temporal, ego and cross-agent maps all have backbone level 0's resolution
        us0 = get_dotted(out, f"{B}.upsample_strides", None)
        if isinstance(us0, list) and us0 and us0[0] != 1:
            derive(f"{B}.upsample_strides", [1] + [int(u) // int(us0[0]) for u in us0[1:]],
                   "Scope reads its maps at backbone level 0's resolution (upsample_strides[0] = 1)", force=True)
        sh0 = get_dotted(out, f"{S}.stride", None)
        if isinstance(sh0, list) and sh0 and sh0[0] != 1:
            derive(f"{S}.stride", [1], "Scope reads its maps at backbone level 0's resolution (shrink stride 1)",
                   force=True)
    # the anchors' feature_stride must be the model's output stride (backbone, then shrink header)
    ls, us = get_dotted(out, f"{B}.layer_strides", None), get_dotted(out, f"{B}.upsample_strides", None)
    if isinstance(ls, list) and ls:
        stride = float(ls[0]) / float(us[0]) if isinstance(us, list) and us else float(np.prod(ls))
        if isinstance(us, list) and len(us) > len(ls):
            stride /= float(us[-1])
        sh = get_dotted(out, f"{S}.stride", None)
        if isinstance(sh, list) and sh:
            stride *= float(sh[0])
        if stride >= 1 and float(stride).is_integer():
            derive("postprocess.anchor_args.feature_stride", int(stride),
                   "= the model's output stride (backbone layer / upsample strides x shrink header)", force=True)


def _derive_widths(c: Converting, derive: Derive) -> None:
    """The fusion's downsample rate and width, the denoiser's and the heads' input widths."""
    out, fed, roles, fam_out = c.out, c.fed, c.roles_out, c.fam_out  # noqa: F841
    C, S, B = roles["collab"] or "-", roles["shrink"] or "-", roles["backbone"] or "-"  # noqa: F841
    rng = get_dotted(out, "preprocess.cav_lidar_range", None)
    vox = get_dotted(out, "preprocess.args.voxel_size", None)
    fs = get_dotted(out, "postprocess.anchor_args.feature_stride", None)
    if get_dotted(out, f"{C}.multi_scale", None):
        derive(f"{C}.downsample_rate", 1,
               "ours: multi-scale fusion reads the full-resolution pillar map", force=True)
    elif fs is not None:
        derive(f"{C}.downsample_rate", fs,
               "= postprocess.anchor_args.feature_stride (single-scale fusion reads the head's map)", force=True)
    dim = get_dotted(out, f"{S}.dim", None)
    if isinstance(dim, list) and dim:
        derive(f"{C}.in_channels", dim[0], "= shrink_header.dim[0]")
        derive(f"{C}.agg_operator.feature_dim", get_dotted(out, f"{C}.in_channels", None),
               "= fusion_args.in_channels", force=True)
    if roles.get("mdd"):  # AttFuse fuses without warping; the denoiser's width is the LiDAR map's
        derive("fusion.args.proj_first", True, "AttFuse fuses the agents' maps without warping: the points are "
               "projected to the ego first", force=True)
        nf = get_dotted(out, "model.args.lidar_pillar.point_pillar_scatter.num_features", None)
        if nf is not None and rng is not None and vox is not None:
            nz = int(round((float(rng[5]) - float(rng[2])) / float(vox[2])))
            for k in ("in_channels", "out_ch"):
                derive(f"{roles['mdd']}.model.{k}", int(nf) * nz,
                       f"= point_pillar_scatter.num_features x height slices ({nf} x {nz})", force=True)
    up = get_dotted(out, f"{B}.num_upsample_filter", None)
    if isinstance(up, list) and has_dotted(out, f"{S}.input_dim"):
        derive(f"{S}.input_dim", int(sum(up)), "= sum(base_bev_backbone.num_upsample_filter)")
    for branch in ("model.args.lidar_pillar", "model.args.radar_pillar", "model.args.pc_params"):
        nf = get_dotted(out, f"{branch}.pillar_vfe.num_filters", None)
        if isinstance(nf, list) and nf and f"{branch}.pillar_vfe.num_filters" in fed:
            derive(f"{branch}.point_pillar_scatter.num_features", nf[-1], "= pillar_vfe.num_filters[-1]", force=True)


def _z_slices(zbound: Any) -> Any:
    """Height slices of a ``[zmin, zmax, step]`` camera ``zbound``; None when it is none."""
    try:
        lo, hi, step = (float(v) for v in zbound)
    except (TypeError, ValueError):
        return None
    return int(round((hi - lo) / step)) if step > 0 else None


def _derive_camera(c: Converting, derive: Derive) -> None:
    """Ties our template keeps between the camera grid and the point-cloud voxel grid (voxel-level fusion)."""
    out, fed, roles, fam_out = c.out, c.fed, c.roles_out, c.fam_out  # noqa: F841
    C, S, B = roles["collab"] or "-", roles["shrink"] or "-", roles["backbone"] or "-"  # noqa: F841
    rng = get_dotted(out, "preprocess.cav_lidar_range", None)
    vox = get_dotted(out, "preprocess.args.voxel_size", None)
    # ties our template keeps (voxel-level camera fusion): keep them with the user's values
    tm = c.tmpl
    pc_nf = "model.args.pc_params.point_pillar_scatter.num_features"
    if has_dotted(tm, "model.args.img_params.bev_dim") and get_dotted(tm, "model.args.img_params.bev_dim", None) == get_dotted(tm, pc_nf, None):
        derive("model.args.img_params.bev_dim", get_dotted(out, pc_nf, None), "= pc_params.point_pillar_scatter.num_features "
               "(ours fuses camera and point voxels cell by cell)", force=True)
    tr, tv, tz = get_dotted(tm, "preprocess.cav_lidar_range", None), get_dotted(tm, "preprocess.args.voxel_size", None), \
        get_dotted(tm, "model.args.img_params.grid_conf.zbound", None)
    zp = "model.args.img_params.grid_conf.zbound"
    if isinstance(tz, list) and tr and tv and [float(x) for x in tz] == [float(tr[2]), float(tr[5]), float(tv[2])]:
        # voxel-level fusion needs as many camera height slices as point-cloud ones (the heights may differ:
        # BM2CP's OPV2V YAML lifts into one [-10, 10] slab over one 4 m pillar slice): a source zbound with the
        # right count is kept; none, or one with another count, follows the point-cloud z range and voxel height
        nz = int(round((float(rng[5]) - float(rng[2])) / float(vox[2]))) if rng and vox else None
        if not (zp in fed and nz is not None and _z_slices(get_dotted(out, zp, None)) == nz):
            derive(zp, [float(rng[2]), float(rng[5]), float(vox[2])],
                   f"= the point-cloud z range and voxel height (ours fuses camera and point voxels slice by slice: "
                   f"the camera grid needs the point-cloud grid's {nz} height slice(s))", force=True)
    if fam_out == "bm2cp" and rng is not None and vox is not None:
        # ours fuses camera and point voxels cell by cell: the camera grid is the point-cloud voxel grid
        for axis, lo, hi, step in (("xbound", rng[0], rng[3], vox[0]), ("ybound", rng[1], rng[4], vox[1])):
            p = f"model.args.img_params.grid_conf.{axis}"
            cur = get_dotted(out, p, None)
            want = [float(lo), float(hi), float(step)]
            if not (isinstance(cur, list) and len(cur) == 3 and [float(v) for v in cur] == want):
                derive(p, want, "the camera grid must be the point-cloud voxel grid: model.args.lidar_range, "
                       "preprocess.args.voxel_size (ours fuses camera and point voxels cell by cell)", force=True)
