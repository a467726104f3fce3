"""MAN TruckScenes scene selection and fixed-seed splits (paper Table 6 data; docs/truckscenes.md): the devkit
database (opened lazily, cached), the ``truckscenes:`` hypes section (:class:`TruckScenesConfig`), subsets by
weather tag, 80/10/10 splits by scene or sample, and the split folders :func:`prepare_split_folders` writes
(``<split>/truckscenes_split.json``). The dataset that reads those folders is
:class:`~opencood_radar.data.sources.truckscenes.TruckScenesDataset`."""
from __future__ import annotations

import json
import os
import re
import warnings
import zlib
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from opencood_radar.config.validate import check_keys as _check_keys
from opencood_radar.errors import TruckScenesError
from opencood_radar.utils.atomic import atomic_write_text

SPLIT_FILE = "truckscenes_split.json"
SPLIT_FORMAT = "opencood_radar.truckscenes_split 1"
PARTS = ("train", "val", "test")
DEFAULT_SUBSETS = {"clear": ["weather.clear", "weather.overcast"], "fog": ["weather.fog"]}
DEFAULT_AREAS = ["area.highway", "area.city", "area.residential", "area.rural"]
NUSCENES_LIDAR_HEIGHT = 1.84  # m, nuScenes LiDAR above ground (the frame the nuScenes-aligned range refers to)
HIT_MARGIN = 0.05  # m, points within this distance outside a box count as hits (returns lie on surfaces)

_TS_KEYS = {"dataroot", "version", "categories", "area_tags", "subsets", "split_fractions", "split_seed",
            "split_by", "fog_eval", "weather_conditions", "min_points", "hit_source", "lidar_channels",
            "radar_channels", "ego_velocity", "lever_arm", "intensity_scale", "frame_height", "ego_mask"}
_OPS = {"<": np.less, "<=": np.less_equal, ">": np.greater, ">=": np.greater_equal,
        "==": lambda a, b: abs(a - b) < 1e-6, "!=": lambda a, b: abs(a - b) >= 1e-6}

_DB_CACHE: Dict[Tuple[str, str], object] = {}




# ---------------------------------------------------------------------------------------------- devkit
def import_devkit():
    """The devkit's ``TruckScenes`` class; a clear ImportError when ``truckscenes-devkit`` is missing."""
    try:
        from truckscenes import TruckScenes
    except ImportError as exc:
        raise ImportError(
            "TruckScenesDataset needs the optional package truckscenes-devkit (it reads the MAN TruckScenes "
            "tables): pip install truckscenes-devkit  (brings pyquaternion and pypcd4)") from exc
    return TruckScenes


def find_versions(dataroot: str) -> List[str]:
    """Sub-folders of ``dataroot`` holding TruckScenes tables (``<v>/scene.json``), sorted."""
    return sorted(d for d in os.listdir(dataroot) if os.path.isfile(os.path.join(dataroot, d, "scene.json")))


def open_truckscenes(dataroot: str, version: Optional[str], where: str = "truckscenes"):
    """``TruckScenes(version, dataroot)`` with checks (clear errors naming ``where``.dataroot / .version),
    cached per (dataroot, version) so train / validation / test datasets share one database.
    ``version`` None: the only version folder of ``dataroot`` (an error lists them when there are several)."""
    TruckScenes = import_devkit()
    dataroot = os.path.abspath(os.fspath(dataroot))
    if not os.path.isdir(dataroot):
        raise FileNotFoundError(f"{where}.dataroot: {dataroot}: no such folder (expected the MAN TruckScenes "
                                f"root holding <version>/, samples/, sweeps/)")
    if version is None:
        found = find_versions(dataroot)
        if len(found) != 1:
            raise FileNotFoundError(f"{where}.version: not set and {dataroot} holds {len(found)} table versions "
                                    f"({found or 'none'}); set {where}.version")
        version = found[0]
    if not os.path.isfile(os.path.join(dataroot, str(version), "scene.json")):
        found = find_versions(dataroot)
        raise FileNotFoundError(f"{where}.version: {os.path.join(dataroot, str(version))}: no TruckScenes tables "
                                f"(scene.json) there; versions found in {dataroot}: {found or 'none'}")
    key = (dataroot, str(version))
    if key not in _DB_CACHE and len(_DB_CACHE) >= 4:  # keep memory bounded (a trainval database is large)
        _DB_CACHE.pop(next(iter(_DB_CACHE)))
    if key not in _DB_CACHE:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "visualization dependencies are not installed"
            _DB_CACHE[key] = TruckScenes(str(version), dataroot, verbose=False)
    return _DB_CACHE[key]


# ---------------------------------------------------------------------------------------------- splits
def scene_tags(scene: dict) -> set:
    """Tags of a scene description (``'weather.clear;area.highway;...'`` -> set of the ';'-separated tags)."""
    return {t.strip() for t in str(scene.get("description", "")).split(";") if t.strip()}


def split_counts(n: int, fractions: Sequence[float]) -> List[int]:
    """Units per part for ``n`` units: largest-remainder rounding of ``fractions * n``; when n >= the number
    of parts with a positive fraction, each such part gets at least one unit (taken from the largest part)."""
    f = np.asarray(fractions, np.float64)
    if f.ndim != 1 or len(f) == 0 or np.any(f < 0) or f.sum() <= 0:
        raise TruckScenesError(f"truckscenes.split_fractions: expected non-negative fractions, got {list(fractions)}")
    q = f / f.sum() * n
    c = np.floor(q).astype(int)
    for i in np.argsort(-(q - c), kind="stable")[: n - c.sum()]:
        c[i] += 1
    pos = np.nonzero(f > 0)[0]
    if n >= len(pos):
        for i in pos:
            if c[i] == 0:
                j = int(np.argmax(c))
                c[j] -= 1
                c[i] += 1
    return [int(v) for v in c]


def split_units(units: Sequence[str], fractions: Sequence[float] = (0.8, 0.1, 0.1), seed: int = 0,
                salt: str = "") -> List[List[str]]:
    """Fixed-seed split of ``units`` (scene names or sample tokens) into parts of sizes :func:`split_counts`.

    The units are sorted first and shuffled by ``numpy.random.default_rng([seed, crc32(salt)])``, so the
    result depends only on the set of units, the seed and the salt (the subset name), not on table order.
    """
    order = sorted(units)
    rng = np.random.default_rng([int(seed), zlib.crc32(salt.encode())])
    perm = [order[i] for i in rng.permutation(len(order))]
    out, s = [], 0
    for c in split_counts(len(order), fractions):
        out.append(sorted(perm[s:s + c]))
        s += c
    return out


def parse_split_name(name: str, subsets: Sequence[str], fog_eval: str = "test") -> Tuple[str, str]:
    """Split folder name -> (subset, part). ``train``/``validate``/``val``/``test``/``test_clear`` -> the
    first subset (clear); ``test_fog`` -> (fog, test) or (fog, all) with ``fog_eval: all``; generic
    ``<subset>_<train|val|validate|test|all>`` and ``test_<subset>``."""
    subsets = list(subsets)
    first = subsets[0]
    part_alias = {"train": "train", "validate": "val", "val": "val", "test": "test", "all": "all"}
    if name in part_alias and name != "all":
        return first, part_alias[name]
    m = re.fullmatch(r"test_(\w+)", name)
    if m and m.group(1) in subsets:
        sub = m.group(1)
        return sub, ("all" if (sub != first and fog_eval == "all") else "test")
    m = re.fullmatch(r"(\w+?)_(train|val|validate|test|all)", name)
    if m and m.group(1) in subsets:
        return m.group(1), part_alias[m.group(2)]
    raise TruckScenesError(
        f"split folder name {name!r}: expected train, validate, val, test, " +
        ", ".join(f"test_{s}" for s in subsets) + " or <subset>_<train|val|test|all> with subsets " + str(subsets))


class TruckScenesConfig:
    """The ``truckscenes`` hypes section, validated (unknown keys raise, naming them)."""

    def __init__(self, sec: Optional[dict], where: str = "truckscenes"):
        sec = _check_keys(sec, _TS_KEYS, where)
        self.where = where
        self.dataroot = sec.get("dataroot")
        v = sec.get("version")
        self.version = None if v is None else str(v)
        cats = sec.get("categories", {"vehicle.car": "car"})
        if isinstance(cats, (list, tuple)):
            cats = {c: "car" for c in cats}
        if not isinstance(cats, dict) or not cats:
            raise TruckScenesError(f"{where}.categories: expected a mapping devkit category -> class name, got {cats!r}")
        self.categories = {str(k): str(v) for k, v in cats.items()}
        self.area_tags = [str(t) for t in sec.get("area_tags", DEFAULT_AREAS)]
        subs = sec.get("subsets", DEFAULT_SUBSETS)
        if not isinstance(subs, dict) or not subs or not all(isinstance(v, (list, tuple)) for v in subs.values()):
            raise TruckScenesError(f"{where}.subsets: expected a mapping name -> list of weather tags, got {subs!r}")
        self.subsets = {str(k): [str(t) for t in v] for k, v in subs.items()}
        self.split_fractions = [float(v) for v in sec.get("split_fractions", [0.8, 0.1, 0.1])]
        if len(self.split_fractions) != 3:
            raise TruckScenesError(f"{where}.split_fractions: expected 3 numbers (train, val, test), "
                                   f"got {self.split_fractions}")
        split_counts(10, self.split_fractions)  # validates
        self.split_seed = int(sec.get("split_seed", 0))
        self.split_by = str(sec.get("split_by", "scene"))
        if self.split_by not in ("scene", "sample"):
            raise TruckScenesError(f"{where}.split_by: expected 'scene' or 'sample', got {self.split_by!r}")
        self.fog_eval = str(sec.get("fog_eval", "test"))
        if self.fog_eval not in ("test", "all"):
            raise TruckScenesError(f"{where}.fog_eval: expected 'test' or 'all', got {self.fog_eval!r}")
        wc = sec.get("weather_conditions") or []
        for c in wc:
            if not (isinstance(c, (list, tuple)) and len(c) == 3 and c[1] in _OPS and isinstance(c[2], (int, float))):
                raise TruckScenesError(f"{where}.weather_conditions: expected [field, op, number] with op in "
                                       f"{sorted(_OPS)}, got {c!r}")
        self.weather_conditions = [(str(a), str(b), float(c)) for a, b, c in wc]
        self.min_points = int(sec.get("min_points", 1))
        self.hit_source = str(sec.get("hit_source", "annotation"))
        if self.hit_source not in ("annotation", "points"):
            raise TruckScenesError(f"{where}.hit_source: expected 'annotation' or 'points', got {self.hit_source!r}")
        self.lidar_channels = sec.get("lidar_channels")
        self.radar_channels = sec.get("radar_channels")
        self.ego_velocity = str(sec.get("ego_velocity", "backward"))
        if self.ego_velocity == "poses":
            warnings.warn(f"{where}.ego_velocity: 'poses' is deprecated, read as 'backward' (causal; 'poses' used "
                          f"to difference the previous and next sweeps: write 'central' for that offline variant)",
                          DeprecationWarning, stacklevel=2)
            self.ego_velocity = "backward"
        if self.ego_velocity not in ("backward", "central", "chassis"):
            raise TruckScenesError(f"{where}.ego_velocity: expected 'backward', 'central' or 'chassis', got "
                                   f"{self.ego_velocity!r}")
        self.lever_arm = bool(sec.get("lever_arm", True))
        self.intensity_scale = float(sec.get("intensity_scale", 1.0))
        self.frame_height = float(sec.get("frame_height", NUSCENES_LIDAR_HEIGHT))
        em = sec.get("ego_mask")
        if em is not None and (not isinstance(em, (list, tuple)) or len(em) != 4):
            raise TruckScenesError(f"{where}.ego_mask: expected null or [xmin, ymin, xmax, ymax] (m), got {em!r}")
        self.ego_mask = None if em is None else [float(v) for v in em]

    def selection(self) -> dict:
        """The keys that decide which samples a split holds (stored in split files)."""
        return {"area_tags": self.area_tags, "subsets": self.subsets, "split_fractions": self.split_fractions,
                "split_seed": self.split_seed, "split_by": self.split_by, "fog_eval": self.fog_eval,
                "weather_conditions": [list(c) for c in self.weather_conditions]}


def scene_samples(ts, scene: dict) -> List[str]:
    """Sample tokens of a scene in time order (``first_sample_token`` -> ``next``)."""
    out, tok = [], scene["first_sample_token"]
    while tok:
        out.append(tok)
        tok = ts.get("sample", tok)["next"]
    return out


def select_scenes(ts, cfg: TruckScenesConfig) -> Dict[str, List[dict]]:
    """{subset: scenes} after the area filter and the weather conditions (a scene in at most one subset:
    the first whose weather tags it carries)."""
    out: Dict[str, List[dict]] = {k: [] for k in cfg.subsets}
    for sc in sorted(ts.scene, key=lambda s: s["name"]):
        tags = scene_tags(sc)
        if cfg.area_tags and not tags & set(cfg.area_tags):
            continue
        if cfg.weather_conditions:
            tok = sc.get("weather_annotation_token")
            if not tok:
                continue
            rec = ts.get("weather_annotation", tok)
            bad = [f for f, _, _ in cfg.weather_conditions if f not in rec]
            if bad:
                raise TruckScenesError(f"{cfg.where}.weather_conditions: field(s) {bad} not in weather_annotation "
                                       f"records (fields: {sorted(k for k in rec if k != 'token')})")
            if not all(_OPS[op](float(rec[f]), v) for f, op, v in cfg.weather_conditions):
                continue
        for name, wtags in cfg.subsets.items():
            if tags & set(wtags):
                out[name].append(sc)
                break
    return out


def split_samples(ts, cfg: TruckScenesConfig) -> Dict[str, Dict[str, List[str]]]:
    """{subset: {train, val, test, all: sample tokens}} (scene order, then time order)."""
    res = {}
    for sub, scenes in select_scenes(ts, cfg).items():
        by_name = {sc["name"]: scene_samples(ts, sc) for sc in scenes}
        all_tokens = [t for sc in scenes for t in by_name[sc["name"]]]
        if cfg.split_by == "scene":
            parts = [set(p) for p in split_units(list(by_name), cfg.split_fractions, cfg.split_seed, sub)]
            toks = [[t for sc in scenes if sc["name"] in p for t in by_name[sc["name"]]] for p in parts]
        else:
            parts = [set(p) for p in split_units(all_tokens, cfg.split_fractions, cfg.split_seed, sub)]
            toks = [[t for t in all_tokens if t in p] for p in parts]
        res[sub] = dict(zip(PARTS, toks), all=all_tokens)
    return res


def prepare_split_folders(out_dir: str, dataroot: str, version: str, truckscenes: Optional[dict] = None,
                          names: Sequence[str] = ("train", "validate", "test", "test_clear", "test_fog")) -> Dict[str, int]:
    """Write ``<out_dir>/<name>/truckscenes_split.json`` for each split name (sample tokens + dataroot +
    version + the selection keys), so ``--data_dir out_dir`` works with the tools. Returns {name: samples}."""
    sec = dict(truckscenes or {})
    sec["dataroot"], sec["version"] = dataroot, version
    cfg = TruckScenesConfig(sec)
    ts = open_truckscenes(dataroot, version)
    splits = split_samples(ts, cfg)
    counts = {}
    for name in names:
        sub, part = parse_split_name(name, list(cfg.subsets), cfg.fog_eval)
        toks = splits[sub][part]
        rec = {"format": SPLIT_FORMAT, "dataroot": os.path.abspath(dataroot), "version": version, "split": name,
               "subset": sub, "part": part, "selection": cfg.selection(), "sample_tokens": toks}
        atomic_write_text(os.path.join(out_dir, name, SPLIT_FILE), json.dumps(rec, indent=1))
        counts[name] = len(toks)
    return counts
