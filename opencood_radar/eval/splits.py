"""Sparse / Dense / Combined splits of the paper (§4) and the scenario of each frame.

A split folder holds scenarios; a scenario whose ``data_protocol.yaml`` has ``density: sparse`` or
``density: dense`` belongs to S or D. When both kinds exist, S and D are evaluated on folders of symlinks to
their scenarios, and C (combined) is the concatenation of the S and D per-frame TP/FP records (OpenCOOD
concatenates frames in dataset order, so C equals an evaluation of a folder holding the S scenarios first,
then the D ones). Untagged or single-density splits report C only (plus S or D when all are of one kind).
"""
from __future__ import annotations

import bisect
import os
from typing import Any, Dict, List, Optional

from opencood_radar.data import layout

DENSITIES = {"sparse": "S", "dense": "D"}


def scenario_rows(split_dir: str, split_map=None) -> List[Dict[str, Any]]:
    """``[{scenario, path, density, weather, density_source, weather_source, ...}]`` of a split folder, in the
    dataset's order: :func:`opencood_radar.data.layout.describe_scenarios` (split map, then
    ``data_protocol.yaml``, then the Adver-City folder label; nested ``<run>/<label>`` scenarios included). A
    folder whose sub-folders hold no ``<cav>/<ts>.yaml`` frames (other dataset layouts) is listed one
    sub-folder per scenario with the same precedence."""
    if not os.path.isdir(split_dir):
        raise FileNotFoundError(f"{split_dir}: split folder not found")
    try:
        return layout.describe_scenarios(split_dir, split_map)
    except FileNotFoundError:
        pass
    smap = layout.read_split_map(split_map) if split_map is not None else None
    rows = []
    for name in sorted(os.listdir(split_dir)):
        sdir = os.path.join(split_dir, name)
        if name.startswith(".") or not os.path.isdir(sdir):  # e.g. a converter's .weather_state
            continue
        rows.append(layout.scenario_info(sdir, name, smap))
    return rows


def scenario_densities(split_dir: str, split_map=None) -> Dict[str, Optional[str]]:
    """``{scenario: "sparse" | "dense" | None}`` (see :func:`scenario_rows`)."""
    out: Dict[str, Optional[str]] = {}
    for r in scenario_rows(split_dir, split_map):
        d = r.get("density")
        if d is not None and d not in DENSITIES:
            raise ValueError(f"{r.get('path')}: density: expected one of {list(DENSITIES)}, got {d!r}")
        out[r["scenario"]] = d
    return out


def make_view(paths: Dict[str, str], view_dir: str) -> str:
    """A folder of symlinks ``view_dir/<scenario> -> path`` (kept when it exists). A nested scenario name
    ``run/label`` becomes ``view_dir/run/label``, so the dataset index finds it under the same name (and the
    Adver-City label stays the folder's name)."""
    os.makedirs(view_dir, exist_ok=True)
    for scen, path in paths.items():
        parts = [p for p in scen.replace(os.sep, "/").split("/") if p]
        if not parts or any(p in (".", "..") for p in parts):
            raise ValueError(f"make_view: bad scenario name {scen!r}")
        link = os.path.join(view_dir, *parts)
        os.makedirs(os.path.dirname(link), exist_ok=True)
        if not os.path.lexists(link):
            os.symlink(os.path.abspath(path), link)
    return view_dir


def make_density_views(split_dir: str, views_root: str, split_map=None) -> Dict[str, str]:
    """Folders of symlinks ``views_root/{sparse,dense}/<scenario>`` when the split holds both densities.

    Returns ``{"S": dir, "D": dir}`` in that case; ``{}`` when the split is untagged, mixed with untagged
    scenarios, or of one density only (the caller then evaluates the split itself as C). Densities come from
    :func:`scenario_rows` (split map, data_protocol.yaml, Adver-City label).
    """
    rows = scenario_rows(split_dir, split_map)
    kinds = {r.get("density") for r in rows}
    if None in kinds or kinds != set(DENSITIES):
        return {}
    views = {}
    for d, tag in DENSITIES.items():
        views[tag] = make_view({r["scenario"]: r["path"] for r in rows if r.get("density") == d},
                               os.path.join(views_root, d))
    return views


def single_density(split_dir: str, split_map=None) -> Optional[str]:
    """"S" or "D" when every scenario of the split is of that density, else None."""
    kinds = set(scenario_densities(split_dir, split_map).values())
    if len(kinds) == 1:
        k = next(iter(kinds))
        return DENSITIES.get(k) if k else None
    return None


def frame_scenario(dataset, idx: int) -> Optional[str]:
    """The scenario id of frame ``idx`` of ``dataset`` (None when the dataset does not tell).

    Asked in turn: a ``scenario_of(idx)`` method; our datasets' ``samples[idx] = (scenario index, t)`` with
    ``scenarios[i].name``; OpenCOOD's cumulative ``len_record`` with ``scenario_folders``; MAN TruckScenes'
    ``sample_tokens`` (the sample's ``scene_token``)."""
    fn = getattr(dataset, "scenario_of", None)
    if callable(fn):
        return str(fn(idx))
    samples, scen = getattr(dataset, "samples", None), getattr(dataset, "scenarios", None)
    if samples is not None and scen is not None:
        try:
            si = samples[idx][0]
            return str(getattr(scen[si], "name", si))
        except (IndexError, TypeError, KeyError):
            pass
    rec = getattr(dataset, "len_record", None)
    if rec is not None:
        si = bisect.bisect_right(list(rec), idx)
        folders = getattr(dataset, "scenario_folders", None)
        return os.path.basename(str(folders[si])) if folders is not None and si < len(folders) else f"scenario{si}"
    toks, ts = getattr(dataset, "sample_tokens", None), getattr(dataset, "ts", None)
    if toks is not None and ts is not None:
        try:
            return str(ts.get("sample", toks[idx])["scene_token"])
        except Exception:  # noqa: BLE001 - any devkit failure: fall back to frames
            return None
    return None


def frame_timestamp(dataset, idx: int) -> Optional[str]:
    """The timestamp (file stem) of frame ``idx`` when the dataset indexes ``samples[idx] = (scenario, t)`` with
    ``scenarios[i].timestamps``; OpenCOOD's datasets: None (the caller falls back to the frame index)."""
    samples, scen = getattr(dataset, "samples", None), getattr(dataset, "scenarios", None)
    if samples is None or scen is None:
        return None
    try:
        si, ti = samples[idx][0], samples[idx][1]
        return str(scen[si].timestamps[ti])
    except (IndexError, TypeError, KeyError, AttributeError):
        return None


def split_folder(hypes: dict, split: str, data_dir=None) -> str:
    """The folder of ``split``: ``<data_dir>/<split>`` or the hypes' ``root_dir`` / ``validate_dir`` / ``test_dir``."""
    if data_dir:
        return os.path.join(data_dir, split)
    key = {"train": "root_dir", "validate": "validate_dir", "test": "test_dir"}[split]
    path = hypes.get(key) or (hypes.get("validate_dir") if split == "test" else None)
    if not path:
        raise ValueError(f"{hypes.get('__file__', 'config.yaml')}: {key}: no folder for split {split!r}; pass --data_dir")
    return path
