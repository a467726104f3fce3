"""The variants the converter writes and our shipped YAML (the template) each one starts from."""
from __future__ import annotations

from typing import Dict, Tuple

from opencood_radar.config.hypes_files import resolve_hypes_path, shipped_hypes
from opencood_radar.errors import ConfigError

#: variant -> (family, template file stem)
VARIANTS: Dict[str, Tuple[str, str]] = {
    "L": ("where2comm", "where2comm_l"),
    "LR": ("where2comm", "where2comm_lr"),
    "LRA": ("where2comm", "where2comm_lra"),
    "R": ("where2comm", "where2comm_r"),  # 4D radar only (no LiDAR branch, no Doppler attention)
    "R_A": ("where2comm", "where2comm_r_a"),  # 4D radar only + Doppler-guided attention
    "LC": ("bm2cp", "bm2cp_lc"),
    "RC": ("bm2cp", "bm2cp_rc"),
    "RCA": ("bm2cp", "bm2cp_rca"),
    "LR_MDD": ("mdd", "attfuse_lr_mdd"),
    "SCOPE_L": ("scope", "scope_l"),
    "SCOPE_LR": ("scope", "scope_lr"),
}


def template_path(variant: str, template: str = "opv2v_r") -> str:
    """Our YAML of ``variant`` in the shipped group ``template`` (or ``template`` itself if it is a file)."""
    fam, stem = VARIANTS[variant]
    if template.endswith((".yaml", ".yml")):
        return resolve_hypes_path(template)
    try:
        files = shipped_hypes(template)
    except ValueError as exc:
        raise ConfigError(f"--template: {exc}") from exc
    if stem not in files:
        raise ConfigError(f"--template {template}: the group has no {stem}.yaml")
    return files[stem]
