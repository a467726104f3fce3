"""Convert an official Where2comm, BM2CP, V2X-R AttFuse w/MDD or Scope hypes YAML into one of ours
(``opencood-radar hypes convert``).

The output is our shipped YAML of the chosen variant (the *template*, ``hypes_yaml/<group>/<family>_<v>.yaml``,
:mod:`~opencood_radar.config.convert.templates`) with the user's values written over it wherever a key of
theirs has the same meaning as one of ours. Because the template is read at conversion time, the output always
uses the key names our models accept today.

Every key is accounted for in :attr:`Conversion.changes` (:mod:`~opencood_radar.config.convert.report`):

* ``kept``    same key, same value;
* ``moved``   same value under our key name (e.g. ``model.args.pillar_vfe`` -> ``model.args.lidar_pillar.pillar_vfe``);
* ``changed`` a value rewritten to ours (class names, parser name, a renamed value);
* ``derived`` one of our keys computed from the user's values so that the file stays consistent
  (``model.args.lidar_range`` from ``preprocess.cav_lidar_range``, the camera grid from the range ...);
* ``added``   a key of ours with no counterpart in the source (radar, Doppler mask, attention ...), from the template;
* ``dropped`` a source key that is not carried over, with the reason;
* ``unknown`` a source key the converter does not understand: reported, not carried over.

The steps, one function each: the detector parts by role (:mod:`~opencood_radar.config.convert.roles`,
:func:`~opencood_radar.config.convert.sections.convert_part`), the rest of the file key by key
(:func:`~opencood_radar.config.convert.sections.convert_other`), the augmentation list, the camera settings,
the derived keys (:mod:`~opencood_radar.config.convert.derive`), the added keys, the final check.

Sources read for the key structure (no file copied): the Where2comm repository's
``opencood/hypes_yaml/dair-v2x/dair_where2comm_*_multiscale_resnet.yaml``, BM2CP's
``opencood/hypes_yaml/opv2v/opv2v_bm2cp.yaml`` / ``opv2v_where2comm.yaml`` and V2X-R's
``opencood/hypes_yaml/V2X-R/L_4DR_Fusion/V2XR_where2comm.yaml`` / ``L_4DR_Fusion_with_MDD/V2XR_AttFuse.yaml``.
"""
from __future__ import annotations

import os
from typing import Dict

from opencood_radar.config.convert.dataset import apply_dataset_rules
from opencood_radar.config.convert.derive import derive_keys
from opencood_radar.config.convert.effects import apply_source_defaults, classify_added
from opencood_radar.config.convert.report import Change, Conversion
from opencood_radar.config.convert.scale import SCALES, apply_scale, scale_temporal_grid
from opencood_radar.config.convert.roles import source_family, source_roles, target_roles
from opencood_radar.config.convert.sections import (Converting, convert_augment, convert_camera, convert_other,
                                                    convert_part)
from opencood_radar.config.convert.templates import VARIANTS, template_path
from opencood_radar.config.load import parse_hypes, read_yaml
from opencood_radar.config.validate import dotted_leaves
from opencood_radar.errors import ConfigError
from opencood_radar.registry import CONFIG_HOOKS


def _known_augmentations() -> Dict[str, tuple]:
    """NAME -> allowed argument keys of the augmentations our dataset applies (a lazy registry location: the
    augmentations live in ``data/``, above ``config/``)."""
    return dict(CONFIG_HOOKS.get("augmentation_schema")())


def convert_hypes(src: dict, variant: str, template: str = "opv2v_r", source: str = "<source>",
                  keep_augment: bool = True, scale: str = None) -> Conversion:
    """Rewrite the Where2comm / BM2CP hypes dict ``src`` into our hypes of ``variant`` (L, LR, LRA, LC, RC, RCA).

    ``template`` names the shipped group whose YAML of that variant is the base (``opv2v_r``: paper geometry,
    ``tiny``) or a YAML path. The source's ``data_augment`` entries that our dataset knows are kept
    (``keep_augment=False`` drops them, as our paper recipes use none). The result is validated with
    :func:`opencood_radar.config.load.parse_hypes` and, for the augmentation list, by building its augmentor.

    What the source leaves to its code gets that code's default (:mod:`.effects`), the data keys follow the
    source's dataset (:mod:`.dataset`); ``scale='tiny'`` makes the model CPU-sized, its structure kept
    (:mod:`.scale`). Rows that make the model differ from the source's code carry an ``effect``.
    """
    if scale is not None and scale not in SCALES:
        raise ConfigError(f"--scale: expected one of {', '.join(SCALES)}, got {scale!r}")
    variant = str(variant).upper()
    if variant not in VARIANTS:
        raise ConfigError(f"--variant: expected one of {', '.join(VARIANTS)}, got {variant!r}")
    if not isinstance(src, dict):
        raise ConfigError(f"{source}: expected a mapping at the top level, got {type(src).__name__}")
    fam_out, _ = VARIANTS[variant]
    fam_in = source_family(src, source)
    tpath = template_path(variant, template)
    tmpl = read_yaml(tpath)
    c = Converting(src, variant, fam_in, fam_out, tpath, tmpl, source_roles(fam_in, src), target_roles(tmpl))

    sleaves = dotted_leaves(src)
    convert_augment(c, _known_augmentations(), keep_augment)  # data_augment entries are reported one by one
    if isinstance(src.get("data_augment"), list):
        sleaves.pop("data_augment", None)
    for key, value in sleaves.items():
        if ".data_aug_conf." in f".{key}." and key.split(".data_aug_conf")[0] in ("fusion.args", "model.args.img_params"):
            continue  # camera settings: convert_camera
        # 1. detector parts, by role (a key our template lacks is dropped with its reason in put())
        role = next((r for r, p in c.roles_in.items() if key == p or key.startswith(p + ".")), None)
        if role is not None:
            convert_part(c, key, value, role)
        else:  # 2. the rest of the file, key by key
            convert_other(c, key, value)
    convert_camera(c)
    apply_source_defaults(c)
    apply_dataset_rules(c)
    if scale:
        apply_scale(c, scale, read_yaml(template_path(variant, scale)))
    derive_keys(c)
    if scale:
        scale_temporal_grid(c)
    _report_added(c)
    _flag_effects(c)
    _check(c, source)
    return Conversion(c.out, c.changes, variant, fam_in,
                      os.path.relpath(tpath, os.path.dirname(os.path.dirname(tpath))), c.warnings, c.notes)


def _report_added(c: Converting) -> None:
    """Every leaf of ours not fed by the source: added from the template."""
    for key, value in dotted_leaves(c.out).items():
        if key in c.fed or any(key.startswith(f + ".") for f in c.fed) or any(ch.key == key for ch in c.changes):
            continue
        reason, effect = classify_added(c, key, value)
        c.changes.append(Change("added", key, "", value, reason, effect))


#: (status, source-key pattern, neutral values, what the dropped key did in the source's code)
_DROPPED_EFFECTS = [
    ("model.args.*compression", (0, None, False), "feature compression in the source; ours sends uncompressed features"),
    ("model.args.backbone_fix", (False, None), "the source freezes its backbone; ours trains the whole model"),
    ("model.args.supervise_single", (False, None), "the source also supervises each agent; ours the fused output only"),
    ("model.args.*fusion_args.dropout_rate", (0, 0.0, None), "attention dropout in the source; ours has none"),
    ("model.args.*.communication.round", (1, None), "several communication rounds in the source; ours runs one"),
]


def _flag_effects(c: Converting) -> None:
    """Dropped source keys whose value made the source's model do something ours does not."""
    from opencood_radar.config.convert.reasons import _match
    for ch in c.changes:
        if ch.status != "dropped" or ch.effect or not ch.source:
            continue
        for pat, neutral, what in _DROPPED_EFFECTS:
            if _match(ch.source, pat) and (neutral is None or ch.value not in neutral):
                ch.effect = f"{what} ({ch.source}: {ch.value!r})"
                break


def _check(c: Converting, source: str) -> None:
    """The converted hypes pass our checks (and its augmentation list builds), else ConfigError naming both."""
    try:
        parse_hypes(c.out, source=f"{source} converted to {c.variant}")
        if c.out.get("data_augment"):
            CONFIG_HOOKS.get("check_data_augment")(c.out["data_augment"])
    except ConfigError as exc:
        raise ConfigError(f"{source}: the converted {c.variant} hypes fail our checks: {exc}") from exc


def convert_file(src_path: str, variant: str, template: str = "opv2v_r", keep_augment: bool = True,
                 scale: str = None) -> Conversion:
    """:func:`convert_hypes` on a YAML file (errors name the file)."""
    src = read_yaml(src_path)
    return convert_hypes(src, variant, template, source=os.fspath(src_path), keep_augment=keep_augment, scale=scale)
