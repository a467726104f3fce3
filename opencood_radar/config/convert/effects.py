"""What the source's *code* does where its YAML is silent, and which rows of a conversion change what the model does.

A converted file must mean what the source meant: a key the source did not set takes the value that reproduces
what the source's code does by default, never our template's choice. :func:`apply_source_defaults` writes those
values (``derived`` rows naming the source code's rule); :func:`classify_added` sorts every key still taken from our
template into *the variant* (what ``--variant`` asks for: the radar branch, the Doppler mask ...), *same as the
source's code* (with why), or *changes what the model does* (the row's ``effect``, listed at the top of the report
and refused by ``--strict``).

Facts read in the official code (nothing copied):

* MediaBrain's Where2comm (``point_pillar_where2comm.py``; BM2CP ships the same file): the ResNet backbone when the
  ``resnet`` key is present in ``base_bev_backbone`` (any value), else the plain one; no ``communication`` block in
  ``fusion_args``: every cell is sent; with one: the confidence threshold ``thre`` (no random top-K), Gaussian
  smoothing only when ``gaussian_smooth`` is given; its DAIR-V2X datasets apply no communication range (the check is
  commented out).
* V2X-R's Where2comm (``point_pillar_where2comm_lrf.py``, and its single-modality ``point_pillar_where2comm.py``
  whose files have a ``where2comm_fusion`` section, + ``where2comm_fuse.py``, OpenCOOD's): always the plain
  backbone (``BaseBEVBackbone``, whatever the YAML says); random top-K cells in training, the ``threshold`` at
  inference; smoothing only when given; its OPV2V datasets keep collaborators within ``COM_RANGE = 70`` m and read 7
  CAVs when ``train_params.max_cav`` is absent.
* BM2CP (``point_pillar_bm2cp.py``): the threshold map is fixed (0 where both modalities are present, 0.5 elsewhere);
  the voxel mask threshold is 0.5; the camera trunk is ``EfficientNet.from_pretrained("efficientnet-b0")``.
* V2X-R's MDD loss weights the diffusion term with ``sigmoid_weight(3, epoch)`` (ours: ``diff_max_weight: 3``,
  ``diff_weight_decay: true``).
"""
from __future__ import annotations

from typing import Any, Optional, Tuple

from opencood_radar.config.convert.reasons import _match
from opencood_radar.config.convert.report import Change, _short
from opencood_radar.config.convert.sections import Converting
from opencood_radar.config.validate import delete_dotted, get_dotted, has_dotted, set_dotted

#: OpenCOOD's COM_RANGE (m), the range V2X-R's and BM2CP's OPV2V datasets keep collaborators within
OPENCOOD_COM_RANGE = 70.0
#: comm_range written for a source whose dataset applies none (MediaBrain's DAIR-V2X): farther than any two agents
NO_COMM_RANGE = 1000.0
#: V2X-R's dataset default when ``train_params.max_cav`` is absent
V2XR_DEFAULT_MAX_CAV = 7


def source_code(c: Converting) -> str:
    """Which code base runs the source file: ``mediabrain`` (Where2comm's own, also BM2CP's copy of it), ``v2xr``
    (V2X-R's ``*_lrf`` Where2comm, OpenCOOD's rules), ``bm2cp``, ``v2xr_mdd`` or ``v2xr_scope``."""
    cm = str(get_dotted(c.src, "model.core_method", "")).lower()
    if c.fam_in == "where2comm":
        lrf = cm.endswith("lrf") or c.roles_in.get("collab", "").endswith("where2comm_fusion")
        return "v2xr" if lrf else "mediabrain"
    return {"bm2cp": "bm2cp", "mdd": "v2xr_mdd", "scope": "v2xr_scope"}.get(c.fam_in, c.fam_in)


def _is_dair(c: Converting) -> bool:
    return "dair" in str(get_dotted(c.src, "fusion.core_method", "")).lower()


def _derive(c: Converting, path: str, value: Any, src_key: str, reason: str) -> None:
    """Write ``value`` at our ``path`` as the source code's default (a ``derived`` row), unless it is already so."""
    if has_dotted(c.out, path) and get_dotted(c.out, path, None) == value and path in c.fed:
        return
    set_dotted(c.out, path, value, create=True)
    c.fed[path] = src_key or "(source code default)"
    c.changes.append(Change("derived", path, src_key, value, reason))


def _remove(c: Converting, path: str, src_key: str, reason: str) -> None:
    if has_dotted(c.out, path):
        delete_dotted(c.out, path)
        c.fed[path] = src_key or "(source code default)"
        c.changes.append(Change("derived", path, src_key, None, reason))


#: our options whose value reproduces the released code (the models' defaults): a template that sets another is
#: overridden for a source of the same family. {family: {path below the role: (role, value, why)}}
_RELEASED_OPTIONS = {
    "where2comm": [
        ("collab", "multi_scale_levels", "official", "the released multi-scale rule: level 0 masked only; levels 1.. "
         "from the unmasked map (ResNet backbone) or from the masked level 0 (plain backbone: V2X-R's too)"),
        ("collab", "fuse_unsent", "zeros", "the released code fuses an unsent cell as a zero feature"),
    ],
    "bm2cp": [
        (None, "model.args.modality_fusion.learned_threshold", False, "BM2CP's released threshold map is fixed"),
        (None, "model.args.modality_fusion.mask_grad", "none", "BM2CP's released hard threshold in backward"),
        ("collab", "multi_scale_levels", "official", "BM2CP's AttenComm: levels from the unmasked map, level 0 masked"),
        ("collab", "communication.mask_resize", "bilinear", "BM2CP's AttenComm resizes the send mask bilinearly"),
        ("collab", "communication.threshold_grad", "none", "BM2CP's threshold map takes no gradient"),
    ],
}


def _released_options(c: Converting) -> None:
    fam = c.fam_in if c.fam_in == c.fam_out else None
    for role, rel, value, why in _RELEASED_OPTIONS.get(fam, []):
        base = c.roles_out.get(role) if role else None
        if role and not base:
            continue
        path = f"{base}.{rel}" if base else rel
        if has_dotted(c.out, path) and get_dotted(c.out, path, None) != value and path not in c.fed:
            _derive(c, path, value, "", why)


def released_option_why(c: Converting, key: str, value: Any) -> Optional[str]:
    """Why an option key of ours left at the released code's value does what the source's code does."""
    for fam, opts in _RELEASED_OPTIONS.items():
        for role, rel, want, why in opts:
            if key.endswith(rel) and value == want:
                return why
    return None


def apply_source_defaults(c: Converting) -> None:
    """Keys the source left to its code: written as that code's default (see the module docstring)."""
    code = source_code(c)
    _released_options(c)
    if c.fam_out in ("where2comm", "scope") and c.fam_in == "where2comm":
        _where2comm_backbone(c, code)
        _where2comm_communication(c, code)
    if _is_dair(c) and code == "mediabrain" and get_dotted(c.src, "comm_range", None) is None:
        _derive(c, "fusion.args.comm_range", NO_COMM_RANGE, "",
                "MediaBrain's DAIR-V2X dataset applies no communication range (its check is commented out)")
    if code.startswith("v2xr") and get_dotted(c.src, "train_params.max_cav", None) is None \
            and has_dotted(c.out, "train_params.max_cav"):
        _derive(c, "train_params.max_cav", V2XR_DEFAULT_MAX_CAV, "",
                "V2X-R's dataset reads 7 CAVs when train_params.max_cav is absent")


def _where2comm_backbone(c: Converting, code: str) -> None:
    B = c.roles_out.get("backbone")
    sb = c.roles_in.get("backbone")
    if not B or not sb:
        return
    src_bb = get_dotted(c.src, sb, None) or {}
    if code == "v2xr":
        why = (f"V2X-R's {get_dotted(c.src, 'model.core_method', 'point_pillar_where2comm_lrf')} always builds the "
               "plain BaseBEVBackbone"
               + (" (it never reads the file's resnet key)" if "resnet" in src_bb else ""))
        _derive(c, f"{B}.resnet", False, f"{sb}.resnet" if "resnet" in src_bb else "", why)
    else:
        want = "resnet" in src_bb
        why = ("the source's code builds the ResNet backbone whenever base_bev_backbone has a resnet key"
               if want else "no resnet key: the source's code builds the plain BaseBEVBackbone")
        _derive(c, f"{B}.resnet", want, f"{sb}.resnet" if want else "", why)


def _where2comm_communication(c: Converting, code: str) -> None:
    C, sc = c.roles_out.get("collab"), c.roles_in.get("collab")
    if not C or not sc:
        return
    src_collab = get_dotted(c.src, sc, None) or {}
    if src_collab.get("fully"):
        return  # convert_collab already removed ours (every cell sent)
    comm = src_collab.get("communication")
    thre = None if not isinstance(comm, dict) else comm.get("thre", comm.get("threshold"))
    if not isinstance(comm, dict) or (code == "mediabrain" and thre is None):
        _remove(c, f"{C}.communication", f"{sc}.communication" if comm is not None else "",
                "no communication threshold in the source: its code sends every cell (ours: no communication "
                "section)")
        return
    if code == "v2xr" and not thre:
        _remove(c, f"{C}.communication", f"{sc}.communication.threshold",
                "threshold 0: V2X-R's code sends every cell at inference (ours: no communication section)")
        c.warnings.append("V2X-R's code still trains with random top-K cells when its threshold is 0; ours sends "
                          "every cell in training too")
        return
    if "gaussian_smooth" not in comm:
        _remove(c, f"{C}.communication.gaussian_smooth", "",
                "no gaussian_smooth in the source: its code thresholds the raw confidence")
    if c.fam_out != "where2comm":
        return  # Scope's communication: a threshold, no training rule of its own
    random_k = code == "v2xr"
    _derive(c, f"{C}.communication.train_random_k", random_k, "",
            "V2X-R's (OpenCOOD's) Where2comm trains with random top-K cells" if random_k else
            "MediaBrain's Where2comm thresholds in training too (no random top-K)")
    if code == "mediabrain" and "threshold" in comm and "thre" not in comm:
        c.warnings.append(f"{sc}.communication.threshold: the Where2comm code of this file "
                          "(point_pillar_where2comm) reads communication.thre and would stop at this file; converted "
                          "as the threshold it names")
    if code == "mediabrain" and "agg_operator" not in src_collab:
        c.warnings.append(f"{sc}: no agg_operator: the Where2comm code of this file (point_pillar_where2comm) reads "
                          "agg_operator.mode and would stop at this file; ours fuses with its template's operator")


# ------------------------------------------------------------------------------------------------ added keys
#: (pattern, why): keys of ours the variant itself asks for (the reason one converts)
_VARIANT = [
    ("modality.*", "which sensors the variant reads"),
    ("radar.*", "the variant's radar input (Eq. (1), Eq. (2))"),
    ("model.args.radar_pillar.*", "the variant's radar pillar branch (Eq. (5))"),
    ("model.args.doppler_mask.*", "the variant's Doppler-guided mask (Eq. (3))"),
    ("model.args.attention.*", "the variant's Doppler-guided attention (Eq. (4))"),
    ("model.args.pillar_modality", "which point cloud the variant feeds to pc_params"),
    ("model.args.pc_params.pillar_vfe.*", "the variant's radar pillar VFE options (Eq. (5))"),
    ("model.args.mdd_block.*", "the variant's MDD denoiser"),
    ("loss.args.diff_*", "the MDD variant's diffusion loss weight"),
    ("camera.depth_source", "which point cloud guides the variant's camera depth"),
    ("temporal.*", "the variant's temporal context (Scope: the ego's previous frames)"),
    ("model.args.fusion_args.temporal_fusion.*", "the variant's temporal module (Scope)"),
    ("model.args.fusion_args.cross_agent.*", "the variant's cross-agent attention (Scope)"),
]


def classify_added(c: Converting, key: str, value: Any) -> Tuple[str, str]:
    """``(why, effect)`` of a key taken from our template: ``effect`` is empty when the key is the variant's or
    does what the source's code does; else it says how the model differs from the source's."""
    code = source_code(c)
    for pat, why in _VARIANT:
        if _match(key, pat):
            if c.fam_in == c.fam_out and c.fam_in == "mdd" and pat == "model.args.mdd_block.*":
                break
            return why, ""
    if key.endswith("image_encoder.pretrained") and not value:
        return "our camera trunk", ("the camera trunk starts from random weights; BM2CP's code loads ImageNet's "
                                    "(EfficientNet.from_pretrained): set image_encoder.pretrained to the "
                                    "efficientnet-b0 weights file")
    if c.fam_in != c.fam_out and (key.startswith("model.args.") or key.startswith("camera.")):
        return f"the {c.variant} variant's own part (a detector family other than the source's)", ""
    same = _same_as_source(c, code, key, value)
    if same is not None:
        return same, ""
    return "from our template", (f"our template's {key}: {_short(value)}; the source's code has no such setting "
                                 "(review it)")


def _same_as_source(c: Converting, code: str, key: str, value: Any) -> Optional[str]:
    """Why a template key does what the source's code does (None: it may not)."""
    if key.endswith(".grid_size"):
        return "filled by the yaml parser"
    released = released_option_why(c, key, value)
    if released:
        return released
    if key == "preprocess.args.backend":
        return "our voxeliser's backend (same voxels)"
    if key.startswith("camera.") and not get_dotted(c.out, "modality.camera", False):
        return "unused: the variant reads no camera"
    if key == "fusion.args.comm_range" and float(value) == OPENCOOD_COM_RANGE and not _is_dair(c):
        return "OpenCOOD's COM_RANGE, which the source's OPV2V dataset applies"
    if key == "fusion.args.proj_first" and value is True:
        return "OpenCOOD's default when fusion.args is empty"
    if key.startswith("wild_setting."):
        quiet = {"wild_setting.async": False, "wild_setting.loc_err": False}
        if key in quiet:
            return "no latency / pose noise, as the source" if value == quiet[key] else None
        return "read only with async / loc_err on (both off)"
    if key.startswith(f"{c.roles_out.get('collab')}.fuser"):
        return "ours names the source's per-cell attention fusion by its registered fuser"
    if key in ("test_dir",):
        return None
    if c.fam_out == "bm2cp":
        return _same_as_bm2cp(c, key, value)
    return None


def _same_as_bm2cp(c: Converting, key: str, value: Any) -> Optional[str]:
    if key.endswith("img_mask_threshold") and float(value) == 0.5:
        return "BM2CP's voxel-mask threshold (0.5)"
    if key.endswith("mask_grad"):
        return "BM2CP's hard threshold in backward" if value in ("none", "hard") else None
    if key.endswith("image_encoder.name") and value == "efficientnet-b0":
        return "BM2CP's camera trunk"
    if key.endswith("image_encoder.chain_channels"):
        return "BM2CP's trunk output width"
    if key.endswith("image_encoder.pretrained") and value:
        return "ImageNet weights, as BM2CP's from_pretrained"
    if key.endswith("collaborative_fusion.communication") and value in ({}, None):
        return "BM2CP's fixed threshold map (the source's threshold keys are not read by its code)"
    if ".communication." in key and key.endswith(("threshold_grad",)) and value in ("none",):
        return "BM2CP's threshold map takes no gradient"
    return None
