"""One function per part of a source hypes file: how each of its keys lands in our template (or why not).

:class:`Converting` holds the state of one conversion (our hypes being written, the changes, which of our keys
the source fed) and the two writers every step uses, :meth:`Converting.put` and :meth:`Converting.carry`.
"""
from __future__ import annotations

import copy
import os
from typing import Any, Dict, List, Optional

from opencood_radar.config.convert.reasons import (
    _CAM_DROPS, _COLLAB_DROPS, _DROPS, _EXTRA_TARGETS, _NO_TARGET, _SCOPE_COLLAB, MDD_CODE_BETAS, _match)
from opencood_radar.config.convert.report import Change
from opencood_radar.config.model_args import LEGACY_AGG_MODES
from opencood_radar.config.validate import delete_dotted, dotted_leaves, get_dotted, has_dotted, set_dotted

#: the detector part each role names, in the message of a variant without it
_PART_NAMES = {"img": "camera branch", "mdd": "MDD denoiser", "shrink": "shrink header",
               "collab": "collaboration section of this kind"}
#: top-level sections whose keys carry over to the same key of ours when our template has it
_CARRIED_SECTIONS = ("train_params", "preprocess", "postprocess", "wild_setting", "optimizer", "loss", "fusion",
                     "model", "root_dir", "validate_dir", "test_dir", "fov")
#: the source's localisation-noise keys and ours
_NOISE_KEYS = {"noise_setting.args.pos_std": ("wild_setting.xyz_std", "ours: wild_setting.xyz_std (m)"),
               "noise_setting.args.rot_std": ("wild_setting.ryp_std", "ours: wild_setting.ryp_std (deg)")}


class Converting:
    """The state of one conversion of ``src`` (family ``fam_in``) into ``variant`` over the template ``tmpl``."""

    def __init__(self, src: dict, variant: str, fam_in: str, fam_out: str, tpath: str, tmpl: dict,
                 roles_in: Dict[str, str], roles_out: Dict[str, Optional[str]]):
        self.src, self.variant, self.fam_in, self.fam_out = src, variant, fam_in, fam_out
        self.tpath, self.tmpl = tpath, tmpl
        self.out = copy.deepcopy(tmpl)
        self.tleaves = dotted_leaves(tmpl)
        self.roles_in, self.roles_out = roles_in, roles_out
        # the source's (LiDAR) pillar settings feed a radar branch: BM2CP's RC / RCA, Where2comm's R / R_A
        self.radar_pc = (fam_out == "bm2cp" and variant in ("RC", "RCA")) or variant in ("R", "R_A")
        self.changes: List[Change] = []
        self.warnings: List[str] = []
        self.notes: List[str] = []  # what the user must still do (the report's "Before training")
        self.fed: Dict[str, str] = {}  # our key -> source key that set it
        self.scheduler_replaced = False

    def note(self, status: str, key: str, value: Any, reason: str) -> None:
        """A change row for a source key that is not written (dropped / unknown / kept as a whole)."""
        self.changes.append(Change(status, key, key, value, reason))

    def target_ok(self, path: str) -> bool:
        tl = self.tleaves
        return path in tl or any(k.startswith(path + ".") for k in tl) or path in _EXTRA_TARGETS

    def put(self, our: str, src_key: str, value: Any, status: str, reason: str = "") -> None:
        if not self.target_ok(our):
            known = next((r for pat, r in _DROPS + _NO_TARGET if _match(src_key, pat)), None)
            collab = self.roles_in.get("collab")
            if known is None and collab and src_key.startswith(collab + "."):
                rel = src_key[len(collab) + 1:]
                known = next((r for pat, r in _COLLAB_DROPS if _match(rel, pat)), None)
            if known:
                self.note("dropped", src_key, value, known)
            else:
                self.note("unknown", src_key, value,
                          f"not understood: our {os.path.basename(self.tpath)} has no {our}; not carried over")
            return
        # a section in the template replaced by a scalar / list: drop the template's leaves under it
        set_dotted(self.out, our, value, create=True)
        self.fed[our] = src_key
        self.changes.append(Change(status, our, src_key, value, reason))

    def carry(self, our: str, src_key: str, value: Any, reason: str = "") -> None:
        status = "kept" if our == src_key else "moved"
        self.put(our, src_key, value, status, reason)


# ------------------------------------------------------------------------------------------------ data_augment
def convert_augment(c: Converting, known_aug: Dict[str, tuple], keep_augment: bool) -> None:
    """The source's ``data_augment`` entries, reported one by one; those our dataset knows are kept."""
    src = c.src
    augment = src.get("data_augment") if isinstance(src.get("data_augment"), list) else []
    kept_aug = []
    for i, entry in enumerate(augment):
        name = entry.get("NAME", "?") if isinstance(entry, dict) else entry
        key = f"data_augment[{i}]"
        if c.fam_out == "scope":
            c.note("dropped", key, name, "Scope reads the ego's previous frames (temporal), which our dataset does "
                   "not augment alike: temporal models train without geometric augmentation")
        elif not keep_augment:
            c.note("dropped", key, name, "--no_augment: our paper recipes use no geometric augmentation (paper §4.1)")
        elif not isinstance(entry, dict) or name not in known_aug or not set(entry) - {"NAME"} <= set(known_aug[name]):
            c.note("unknown", key, entry, "not an augmentation of ours with these arguments; not carried over")
        else:
            kept_aug.append(copy.deepcopy(entry))
            c.note("kept", key, name, "ours applies it Doppler-consistently (our paper recipes use none: --no_augment)")
    if kept_aug:
        c.out["data_augment"] = kept_aug
    if isinstance(src.get("data_augment"), list) and src["data_augment"]:
        c.fed["data_augment"] = "data_augment"  # the template's [] is the decision, not an 'added' default


# ------------------------------------------------------------------------------------------------ detector parts
def convert_part(c: Converting, key: str, value: Any, role: str) -> None:
    """A key of one detector part (``role``) of the source: into the same part of ours, or why not."""
    rel = key[len(c.roles_in[role]) + 1:]
    tgt = c.roles_out.get(role)
    if tgt is None:
        c.note("dropped", key, value, f"the {c.variant} variant has no {_PART_NAMES.get(role, f'{role} part')}")
        return
    if role == "mdd" and rel in MDD_CODE_BETAS:
        beta = MDD_CODE_BETAS[rel]
        c.put(f"{tgt}.{rel}", key, beta, "changed" if value != beta else "kept",
              "the value V2X-R's MDD code runs with (its code does not read this YAML key)" if value != beta else "")
        return
    if role == "collab" and convert_collab(c, key, value, rel, tgt):
        return
    if role == "vfe" and c.radar_pc and rel in ("with_distance", "use_absolute_xyz") and not c.target_ok(
            f"{tgt}.{rel}"):
        c.note("dropped", key, value, f"{c.variant} feeds radar pillars into {tgt.rsplit('.', 1)[0]}; our radar VFE "
               f"has no {rel}")
        return
    if role == "img" and rel.startswith("grid_conf."):
        c.carry(f"{tgt}.{rel}", key, value)
        return
    why = "radar pillars take the LiDAR VFE's width" if role in ("vfe", "scatter") and c.radar_pc else ""
    c.carry(f"{tgt}.{rel}", key, value, why)


def convert_collab(c: Converting, key: str, value: Any, rel: str, tgt: str) -> bool:
    """A key of the source's collaboration section (``rel`` below it) with a rule of its own; False: none
    applies (the key is carried like any part's)."""
    if c.fam_in == "scope" and c.fam_out != "scope" and rel == "agg_operator.mode":
        c.note("dropped", key, value, f"Scope's deformable cross-agent attention ({value!r}); the {c.variant} "
               "variant fuses with its template's operator")
        return True
    if c.fam_out == "scope" and c.fam_in != "scope" and rel == "agg_operator.mode":
        c.note("dropped", key, value, f"the source's fusion operator ({value!r}); Scope fuses with its deformable "
               "cross-agent attention (fusion_args.cross_agent)")
        return True
    if c.fam_out == "scope" and rel in _SCOPE_COLLAB:
        how = _SCOPE_COLLAB[rel]
        if how[0] == "move":
            c.put(f"{tgt}.{how[1]}", key, value, "moved", how[2])
        elif how[0] == "expect" and value != how[1]:
            c.note("unknown", key, value, how[2] + f" (ours is {how[1]!r}); not carried over")
        else:
            c.note("dropped", key, value, how[-1])
        return True
    if rel.startswith("agg_operator.") and not c.target_ok(f"{tgt}.{rel}") and c.target_ok(f"{tgt}.fuser"):
        if rel == "agg_operator.mode":  # ours names the fusion by a registered fuser
            name = LEGACY_AGG_MODES.get(str(value).upper())
            if name is None:
                c.note("unknown", key, value,
                       f"aggregation mode not one of {', '.join(LEGACY_AGG_MODES)}; not carried over")
            else:
                c.put(f"{tgt}.fuser.core_method", key, name, "changed",
                      f"ours names the fusion by a registered fuser ({value} = {name})")
            return True
        if rel == "agg_operator.feature_dim":
            c.note("dropped", key, value, "ours sizes the fuser from in_channels")
            return True
    if rel == "communication.threshold":
        c.put(f"{tgt}.communication.thre", key, value, "moved", "ours names the threshold `thre`")
        return True
    if rel == "fully":
        if value:
            delete_dotted(c.out, f"{tgt}.communication")
            c.changes.append(Change("changed", f"{tgt}.communication", key, None, "fully: true sends every feature: "
                                    "ours does that when its communication section is absent (removed)"))
        else:
            c.note("dropped", key, value, "ours sends the confidence-selected features, as fully: false")
        return True
    return False


# ------------------------------------------------------------------------------------------------ the rest
#: {the collaboration section a where2comm source's code reads: a section beside it that its code never reads}
UNREAD_BESIDE = {"model.args.where2comm_fusion": "model.args.fusion_args"}


def unread_section(c: Converting, key: str) -> Optional[str]:
    """The section of ``key`` when it is one the source's code does not read (:data:`UNREAD_BESIDE`: V2X-R's
    ``point_pillar_where2comm`` builds its fusion from ``where2comm_fusion``; a ``fusion_args`` beside it is dead
    text), else None."""
    sec = UNREAD_BESIDE.get(c.roles_in.get("collab", ""))
    return sec if sec and (key == sec or key.startswith(sec + ".")) else None


def note_unread(c: Converting, key: str, value: Any, sec: str) -> None:
    """A key of an unread section: dropped with why; a value that differs from the read section's is warned of."""
    collab = c.roles_in["collab"]
    rel = key[len(sec) + 1:]
    c.note("dropped", key, value, f"{c.src.get('model', {}).get('core_method', 'the source model')} builds its "
           f"fusion from {collab}, not from {sec} (converted from {collab})")
    if rel and has_dotted(c.src, f"{collab}.{rel}") and get_dotted(c.src, f"{collab}.{rel}", None) != value:
        c.warnings.append(f"{key} = {value!r} differs from {collab}.{rel} = "
                          f"{get_dotted(c.src, f'{collab}.{rel}', None)!r}: the source's code reads {collab}, "
                          f"so the converted file has the latter")


#: V2X-R's ``use_modality`` (which point cloud its single-modality Where2comm reads) -> the sensor, and our variants
#: whose input is that sensor alone
_MODALITIES = {"processed_lidar": ("LiDAR", ("L",)), "processed_radar": ("4D radar", ("R", "R_A"))}


def convert_use_modality(c: Converting, key: str, value: Any) -> None:
    """V2X-R's ``model.args.use_modality``: ours takes the sensors from ``--variant``; a source model on the other
    sensor than the variant's gets a warning (the conversion itself is the user's choice: a LiDAR file converted to
    LR adds radar on purpose)."""
    if value not in _MODALITIES:
        c.note("unknown", key, value, f"expected one of {sorted(_MODALITIES)} (V2X-R's point_pillar_where2comm); "
               "not carried over")
        return
    sensor, alone = _MODALITIES[value]
    c.note("dropped", key, value, f"the source model reads the {sensor} alone; ours takes its sensors from "
           f"--variant ({c.variant})")
    if value == "processed_radar" and c.variant not in alone:
        c.warnings.append(f"{key}: {value}: the source is a 4D-radar-only Where2comm; --variant {c.variant} "
                          f"{'adds LiDAR' if c.variant.startswith('L') else 'is another model'} (our radar-only "
                          "Where2comm: --variant R, R_A)")


def convert_other(c: Converting, key: str, value: Any) -> None:
    """A source key outside the detector parts: name, parser, classes, noise, schedule, optimizer, splits ..."""
    put, carry = c.put, c.carry
    sec = unread_section(c, key)
    if sec:
        note_unread(c, key, value, sec)
    elif key == "model.args.use_modality":
        convert_use_modality(c, key, value)
    elif key == "name":
        put("name", key, f"{value}_{c.variant.lower()}", "changed", "variant appended (run folder name)")
    elif key == "yaml_parser":
        put(key, key, c.tmpl.get(key), "changed", "ours also fills the radar branch's grid")
    elif key in ("fusion.core_method", "preprocess.core_method", "model.core_method", "loss.core_method"):
        new = get_dotted(c.tmpl, key, None)
        put(key, key, new, "kept" if new == value else "changed",
            "" if new == value else f"our class for the {c.variant} variant")
    elif key == "fusion.args" and value in ([], None, {}):
        c.note("dropped", key, value, "empty: OpenCOOD's defaults (proj_first: true); ours keeps the template's "
               "fusion.args")
    elif key == "train_params.frame" and c.target_ok("temporal.frames"):
        put("temporal.frames", key, value, "moved", "ours: the dataset key temporal.frames (the ego's previous "
            "LiDAR frames)")
    elif key == "comm_range":
        carry("fusion.args.comm_range", key, value, "ours reads it under fusion.args")
    elif key == "noise_setting.add_noise":
        put("wild_setting.loc_err", key, bool(value), "moved", "ours: wild_setting.loc_err")
    elif key in _NOISE_KEYS:
        put(_NOISE_KEYS[key][0], key, value, "moved", _NOISE_KEYS[key][1])
    elif key.startswith("lr_scheduler."):
        convert_scheduler(c, key, value)
    elif key.startswith("optimizer.args."):
        if "optimizer.args" not in c.fed:  # torch.optim keyword arguments: the source's set, not a merge
            set_dotted(c.out, "optimizer.args", {}, create=True)
            c.fed["optimizer.args"] = key
        set_dotted(c.out, key, value, create=True)
        c.fed[key] = key
        c.changes.append(Change("kept", key, key, value))
    elif key.split(".")[0] in _CARRIED_SECTIONS:
        carry(key, key, value)  # dropped with its reason (or reported unknown) when our template lacks it
        if key in ("root_dir", "validate_dir", "test_dir") and str(value).endswith(".json"):
            c.warnings.append(f"{key} {value!r} is a split file; our dataset reads an OPV2V-R split folder")
    else:
        reason = next((r for pat, r in _DROPS if _match(key, pat)), None)
        if reason is not None:
            c.note("dropped", key, value, reason)
        else:
            c.note("unknown", key, value, "not understood by the converter; not carried over")


def convert_scheduler(c: Converting, key: str, value: Any) -> None:
    """``lr_scheduler.*``: the scheduler's keys depend on its core_method, so the source's replaces ours whole."""
    if not c.scheduler_replaced:
        c.out["lr_scheduler"] = {}
        c.scheduler_replaced = True
    set_dotted(c.out, key, value, create=True)
    c.fed[key] = key
    c.note("kept", key, value, "the source's scheduler replaces ours as a whole")
    if key.endswith(".core_method") and str(value).lower() not in (
            "step", "multistep", "exponential", "cosineannealwarm"):
        c.warnings.append(f"lr_scheduler.core_method {value!r}: ours knows step, multistep, exponential, "
                          "cosineannealwarm")


# ------------------------------------------------------------------------------------------------ cameras
def convert_camera(c: Converting) -> None:
    """Camera settings from BM2CP's ``data_aug_conf`` (the model's copy, else the dataset's)."""
    src = c.src
    copies = [w for w in ("model.args.img_params.data_aug_conf", "fusion.args.data_aug_conf")
              if isinstance(get_dotted(src, w, None), dict)]
    for where in copies[1:]:
        for k, v in get_dotted(src, where, None).items():
            c.note("dropped", f"{where}.{k}", v,
                   f"BM2CP's copy for its dataset; ours takes {copies[0]} (see the camera.* rows)")
    for where in copies[:1]:
        for k, v in get_dotted(src, where, None).items():
            sk = f"{where}.{k}"
            if c.fam_out != "bm2cp":
                c.note("dropped", sk, v, f"the {c.variant} variant has no camera branch")
                continue
            if k == "final_dim":
                c.put("camera.final_dim", sk, [int(x) for x in v], "moved", "ours: camera.final_dim (H, W)")
            elif k == "cams":
                try:
                    ids = [int(str(cam).lower().replace("camera", "")) for cam in v]
                except (TypeError, ValueError):
                    c.note("unknown", sk, v, "camera names not of the form cameraN; not carried over")
                    continue
                c.put("camera.cams", sk, ids, "changed", "ours numbers the cameras (camera0 -> 0)")
            elif k in _CAM_DROPS:
                c.note("dropped", sk, v, _CAM_DROPS[k])
            else:
                c.note("unknown", sk, v, "not understood by the converter; not carried over")
