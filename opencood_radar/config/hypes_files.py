"""The hypes YAMLs shipped with the package (``opencood_radar/hypes_yaml/<group>/<variant>.yaml``).

They are package data: found through :mod:`importlib.resources`, so a normal (non-editable) ``pip install``
has them too. In a source checkout, ``hypes_yaml/`` at the repository root is a link to the same folder.

``resolve_hypes_path("tiny/where2comm_lra.yaml")`` returns a real file path: an existing path as given, else
the shipped file of that name (``hypes_yaml/`` prefix optional).
"""
from __future__ import annotations

import os
from importlib import resources
from typing import Dict, List

GROUPS = ("tiny", "opv2v_r", "truckscenes")


def hypes_root() -> str:
    """Absolute path of the shipped ``hypes_yaml`` folder."""
    root = resources.files("opencood_radar") / "hypes_yaml"
    return os.fspath(root)


def hypes_groups() -> List[str]:
    """The shipped groups (sub-folders), sorted."""
    root = hypes_root()
    return sorted(d for d in os.listdir(root) if os.path.isdir(os.path.join(root, d)) and not d.startswith((".", "_")))


def shipped_hypes(group: str) -> Dict[str, str]:
    """``{variant: path}`` of the YAMLs in one shipped group; ValueError naming the known groups."""
    d = os.path.join(hypes_root(), group)
    if not os.path.isdir(d):
        raise ValueError(f"unknown hypes_yaml group {group!r}; known: {hypes_groups()}")
    return {f[:-5]: os.path.join(d, f) for f in sorted(os.listdir(d)) if f.endswith(".yaml")}


def resolve_hypes_path(path: str) -> str:
    """``path`` if it exists, else the shipped YAML or group folder it names (``tiny/x.yaml``,
    ``hypes_yaml/tiny/x.yaml``, ``hypes_yaml/tiny``), from any working directory.

    FileNotFoundError names the path and lists the shipped groups when neither exists.
    """
    p = os.fspath(path)
    if os.path.exists(p):
        return p
    rel = p.replace("\\", "/")
    if rel.startswith("hypes_yaml/"):
        rel = rel[len("hypes_yaml/"):]
    cand = os.path.join(hypes_root(), *rel.split("/"))
    if not os.path.isabs(p) and (os.path.isfile(cand) or (rel.strip("/") and os.path.isdir(cand))):
        return cand
    raise FileNotFoundError(
        f"{p}: no such hypes file (and no shipped hypes_yaml/{rel}; shipped groups: {', '.join(hypes_groups())})")
