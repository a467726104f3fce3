"""Index of a split folder: scenarios, CAVs (ego first), timestamps, LiDAR files; scenario density / weather.

Layouts (docs/data.md): OPV2V-R (``<split>/<scenario>/<cav>/<ts>.yaml`` + ``<ts>.pcd``) and Adver-City /
Adver-City-R (scenario folders labelled ``<road>_<weather+daytime>_<density>``, e.g. ``unj_cn_d``, LiDAR in
``<ts>_lidar.ply``, RSU folders with negative ids; a release nests the scenarios one level deeper, in a folder
per generation run, which the index follows). Frame-yaml parsing lives in :mod:`opencood_radar.data.io.frame_yaml`.
"""
from __future__ import annotations

import os
import re
import warnings
from dataclasses import dataclass, field
from typing import Dict, List, Optional

from opencood_radar.errors import DataError
from opencood_radar.registry import CONDITIONS
from opencood_radar.utils import safe_yaml

_TS = re.compile(r"^(\d+)\.yaml$")
#: LiDAR file names tried for a frame ``ts``, in order (OPV2V ``.pcd`` first, Adver-City ``_lidar.ply``)
LIDAR_NAMES = ("{ts}.pcd", "{ts}_lidar.ply", "{ts}.ply", "{ts}_lidar.pcd")
_LIDAR = re.compile(r"^(\d+)(\.pcd|_lidar\.ply|\.ply|_lidar\.pcd)$")


#: timestamp units per frame of the on-disk layout (OPV2V: ``000000``, ``000002``, ... one frame per
#: ``radar.frame_dt`` seconds); a scenario's own step is the most common difference of its timestamps
#: (:func:`timestamp_step`), this one only for a scenario of a single frame
TS_STEP = 2


def timestamp_key(ts: str):
    """Sort key of a timestamp folder entry: its numeric value (``8 < 9 < 10``, not ``10 < 8``)."""
    return (int(ts), ts)


def timestamp_step(timestamps) -> int:
    """Timestamp units of one frame (``radar.frame_dt`` seconds) in a numerically sorted list: the most common
    difference of consecutive timestamps (the smallest on a tie), so a dropped frame (``0, 2, 6, 8``) stays a
    gap of two steps; OPV2V's 2 (:data:`TS_STEP`) for a single frame."""
    diffs = [int(b) - int(a) for a, b in zip(timestamps, timestamps[1:]) if int(b) > int(a)]
    if not diffs:
        return TS_STEP
    counts: Dict[int, int] = {}
    for d in diffs:
        counts[d] = counts.get(d, 0) + 1
    return min(counts, key=lambda d: (-counts[d], d))


def seconds_between(ts_from: str, ts_to: str, frame_dt: float, step: int = TS_STEP) -> float:
    """Seconds from frame ``ts_from`` to frame ``ts_to``: timestamp difference / ``step`` x ``frame_dt``."""
    return (int(ts_to) - int(ts_from)) / step * float(frame_dt)


def sorted_timestamps(ts, where: str = "") -> tuple:
    """``(timestamps sorted numerically, duplicates)``: entries with the same numeric value (``8`` and ``008``)
    are one frame time; the first (by name) is kept and the others returned, to be counted and warned about."""
    out, dups, seen = [], [], set()
    for t in sorted(ts, key=timestamp_key):
        if int(t) in seen:
            dups.append(t)
            continue
        seen.add(int(t))
        out.append(t)
    return out, dups


def _cav_sort_key(name: str):
    """Cav folders sorted as strings, negative ids (road-side units) last."""
    return (name.startswith("-"), name)


@dataclass
class Scenario:
    name: str
    path: str
    cavs: List[str]  # ego first
    timestamps: List[str]  # sorted numerically (timestamp_key), from the ego folder, one per frame time
    cav_ts: Dict[str, set] = field(default_factory=dict)
    #: ``{cav: {ts: file name}}`` for frames whose LiDAR file is not ``<ts>.pcd`` (e.g. ``<ts>_lidar.ply``)
    lidar_files: Dict[str, Dict[str, str]] = field(default_factory=dict)
    #: ego timestamps dropped because another file has the same numeric time (``8.yaml`` beside ``008.yaml``)
    duplicate_timestamps: List[str] = field(default_factory=list)
    #: timestamp units per frame of this scenario (:func:`timestamp_step`; OPV2V: 2)
    ts_step: int = TS_STEP

    def cav_dir(self, cav: str) -> str:
        return os.path.join(self.path, cav)

    def has(self, cav: str, ts: str) -> bool:
        return ts in self.cav_ts.get(cav, ())

    def lidar_path(self, cav: str, ts: str) -> str:
        """Path of the LiDAR file of ``cav`` at ``ts`` (``<ts>.pcd`` unless the folder holds another of
        :data:`LIDAR_NAMES`)."""
        name = self.lidar_files.get(cav, {}).get(ts, f"{ts}.pcd")
        return os.path.join(self.path, cav, name)

    @property
    def rsus(self) -> List[str]:
        """CAV folders of road-side units by name (negative ids); ``RSU: true`` frames are seen by the dataset."""
        return [c for c in self.cavs if c.startswith("-")]


def _scan_scenario(name: str, spath: str) -> Optional[Scenario]:
    cavs, cav_ts, lidar_files = [], {}, {}
    for cav in sorted(os.listdir(spath), key=_cav_sort_key):
        cpath = os.path.join(spath, cav)
        if not os.path.isdir(cpath):
            continue
        files = os.listdir(cpath)
        ts = {m.group(1) for m in (_TS.match(f) for f in files) if m}
        if ts:
            cavs.append(cav)
            cav_ts[cav] = ts
            present = set(files)
            alt = {}
            for f in files:
                m = _LIDAR.match(f)
                if m and m.group(2) != ".pcd" and f"{m.group(1)}.pcd" not in present:
                    t = m.group(1)
                    best = next(n.format(ts=t) for n in LIDAR_NAMES if n.format(ts=t) in present)
                    alt[t] = best
            if alt:
                lidar_files[cav] = alt
    if not cavs:
        return None
    ts, dups = sorted_timestamps(cav_ts[cavs[0]])
    if dups:
        warnings.warn(f"[opencood_radar.data] {os.path.join(spath, cavs[0])}: {len(dups)} frame(s) with a duplicate "
                      f"timestamp skipped ({', '.join(dups[:5])}): the same numeric time as another frame", stacklevel=3)
    return Scenario(name, spath, cavs, ts, cav_ts, lidar_files, dups, timestamp_step(ts))


def index_split(split_dir: str) -> List[Scenario]:
    """Scan ``<root>/<split>``: every sub-folder with at least one CAV folder holding ``<ts>.yaml`` is a
    scenario; a sub-folder without CAV folders is searched one level deeper (Adver-City nests its scenarios
    in a folder per generation run: ``<run>/<label>`` becomes the scenario name); dot-named folders are not
    searched deeper."""
    if not os.path.isdir(split_dir):
        raise FileNotFoundError(f"{split_dir}: dataset split folder not found (root_dir / validate_dir / test_dir)")
    out = []
    for scen in sorted(os.listdir(split_dir)):
        spath = os.path.join(split_dir, scen)
        if not os.path.isdir(spath):
            continue
        found = _scan_scenario(scen, spath)
        if found is not None:
            out.append(found)
            continue
        if scen.startswith("."):  # e.g. the weather converter's .weather_state: never searched deeper
            continue
        for sub in sorted(os.listdir(spath)):
            sp = os.path.join(spath, sub)
            if os.path.isdir(sp) and not sub.startswith("."):
                found = _scan_scenario(f"{scen}/{sub}", sp)
                if found is not None:
                    out.append(found)
    if not out:
        raise FileNotFoundError(f"{split_dir}: no scenario with <cav_id>/<ts>.yaml frames found")
    return out


# ---------------------------------------------------------------------------------------------------------
# scenario density / weather (Adver-City labels, data_protocol.yaml, split maps)
# ---------------------------------------------------------------------------------------------------------
#: Adver-City road codes of a scenario label
ROADS = {"ui": "urban intersection", "unj": "urban non-junction", "ri": "rural intersection",
         "rsnj": "rural straight non-junction", "rcnj": "rural curved non-junction"}
#: Adver-City weather+daytime codes -> (weather, daytime); weather names as the weather converter's
WEATHER_CODES = {"cd": ("clear", "day"), "cn": ("clear", "night"), "srd": ("soft_rain", "day"),
                 "srn": ("soft_rain", "night"), "hrd": ("heavy_rain", "day"), "hrn": ("heavy_rain", "night"),
                 "fd": ("fog", "day"), "fn": ("fog", "night"), "fhrd": ("fog_rain", "day"),
                 "fhrn": ("fog_rain", "night"), "gd": ("glare", "day")}
DENSITY_CODES = {"d": "dense", "s": "sparse"}
DENSITIES = ("sparse", "dense")
#: scenario weather labels: the fixed conditions of registry.CONDITIONS (tag split) and Adver-City's glare (not simulated)
WEATHERS = tuple(CONDITIONS.ordered("split")) + ("glare",)
DAYTIMES = ("day", "night")
# weather words of data_protocol.yaml (simulator: ours; Adver-City dataset_config.weather: <condition>_<daytime>)
_WEATHER_WORDS = {"clear": "clear", "soft_rain": "soft_rain", "hard_rain": "heavy_rain", "heavy_rain": "heavy_rain",
                  "foggy": "fog", "fog": "fog", "foggy_hard_rain": "fog_rain", "fog_rain": "fog_rain",
                  "glare": "glare"}
_DENSITY_WORDS = {"sparse": "sparse", "dense": "dense", "s": "sparse", "d": "dense", "S": "sparse", "D": "dense"}
_LABEL = re.compile(r"^(%s)_(%s)_(%s)$" % ("|".join(ROADS), "|".join(sorted(WEATHER_CODES, key=len, reverse=True)),
                                           "|".join(DENSITY_CODES)))


def parse_scenario_label(name: str) -> Optional[dict]:
    """Adver-City label ``<road>_<weather+daytime>_<density>`` (e.g. ``unj_cn_d``; the last path component of
    ``name``) -> ``{road, weather, daytime, density}``; None when ``name`` is not such a label."""
    m = _LABEL.match(os.path.basename(str(name).rstrip("/")))
    if m is None:
        return None
    weather, daytime = WEATHER_CODES[m.group(2)]
    return {"road": m.group(1), "weather": weather, "daytime": daytime, "density": DENSITY_CODES[m.group(3)]}


def _weather_word(value, where: str):
    """``'clear'``, ``'fog'``, ``'foggy_hard_rain_night'``, an Adver-City code (``'fhrn'``) -> (weather, daytime)."""
    v = str(value).strip()
    if v in WEATHER_CODES:
        return WEATHER_CODES[v]
    daytime = None
    for d in DAYTIMES:
        if v.endswith("_" + d):
            v, daytime = v[: -len(d) - 1], d
            break
    if v not in _WEATHER_WORDS:
        raise DataError(f"{where}: unknown weather {value!r}; expected one of {list(WEATHERS)} (optionally "
                        f"_day / _night) or an Adver-City code {sorted(WEATHER_CODES)}")
    return _WEATHER_WORDS[v], daytime


def _density_word(value, where: str) -> str:
    v = str(value).strip()
    if v not in _DENSITY_WORDS:
        raise DataError(f"{where}: unknown density {value!r}; expected 'sparse' or 'dense' (or s / d)")
    return _DENSITY_WORDS[v]


def read_protocol(scenario_dir: str) -> dict:
    """Density / weather / daytime recorded in ``<scenario>/data_protocol.yaml`` (keys missing when absent).

    Reads our simulator's top-level ``density: sparse|dense`` and ``weather:``, and Adver-City's
    ``dataset_config: {density, weather}`` (``weather`` like ``foggy_hard_rain_night``). Adver-City's top-level
    ``density`` is a mapping of traffic multipliers and is not a label. No file -> ``{}``.
    """
    path = os.path.join(scenario_dir, "data_protocol.yaml")
    if not os.path.isfile(path):
        return {}
    try:
        meta = safe_yaml.load_file(path, error=DataError)  # size / alias-expansion limits
    except DataError:
        raise
    except Exception as exc:
        raise DataError(f"{path}: cannot parse ({type(exc).__name__}: {exc})") from exc
    if not isinstance(meta, dict):
        return {}
    out = {}
    cfg = meta.get("dataset_config") if isinstance(meta.get("dataset_config"), dict) else {}
    dens = meta.get("density") if isinstance(meta.get("density"), str) else cfg.get("density")
    if dens is not None:
        out["density"] = _density_word(dens, f"{path}: density")
    weather = meta.get("weather") if isinstance(meta.get("weather"), str) else cfg.get("weather")
    if weather is not None:
        w, d = _weather_word(weather, f"{path}: weather")
        out["weather"] = w
        if d is not None:
            out["daytime"] = d
    return out


def read_split_map(source) -> Dict[str, dict]:
    """A split map: YAML file (or mapping) ``{scenario: {density: sparse|dense, weather: ..., daytime: ...}}``
    overriding what labels and ``data_protocol.yaml`` say (each key optional per scenario). Scenario names are
    folder names (``<run>/<label>`` for nested ones; a bare label matches any run). Errors name the file/key."""
    where = "split map"
    data = source
    if not isinstance(source, dict):
        where = os.fspath(source)
        try:
            data = safe_yaml.load_file(where, error=DataError)  # size / alias-expansion limits
        except DataError:
            raise
        except FileNotFoundError:
            raise FileNotFoundError(f"{where}: split map file not found") from None
        except Exception as exc:
            raise DataError(f"{where}: cannot parse split map ({type(exc).__name__}: {exc})") from exc
    if not isinstance(data, dict):
        raise DataError(f"{where}: expected a mapping {{scenario: {{density:, weather:}}}}, got {type(data).__name__}")
    out = {}
    for scen, rec in data.items():
        if not isinstance(rec, dict):
            raise DataError(f"{where}: {scen}: expected a mapping with density / weather / daytime, got {rec!r}")
        bad = set(rec) - {"density", "weather", "daytime"}
        if bad:
            raise DataError(f"{where}: {scen}: unknown key(s) {sorted(bad)}; expected density, weather, daytime")
        r = {}
        if rec.get("density") is not None:
            r["density"] = _density_word(rec["density"], f"{where}: {scen}.density")
        if rec.get("weather") is not None:
            w, d = _weather_word(rec["weather"], f"{where}: {scen}.weather")
            r["weather"] = w
            if d is not None:
                r["daytime"] = d
        if rec.get("daytime") is not None:
            if rec["daytime"] not in DAYTIMES:
                raise DataError(f"{where}: {scen}.daytime: expected 'day' or 'night', got {rec['daytime']!r}")
            r["daytime"] = rec["daytime"]
        out[str(scen)] = r
    return out


def scenario_info(scenario_dir: str, name: Optional[str] = None, split_map=None) -> dict:
    """Density, weather, daytime and road of one scenario, with where each came from.

    Precedence per field: the split map, then ``data_protocol.yaml``, then the Adver-City folder label. A field
    nothing gives is None (source None): such a scenario is still listed, never dropped.
    Returns ``{scenario, path, density, weather, daytime, road, density_source, weather_source}``.
    """
    name = name or os.path.basename(os.path.normpath(scenario_dir))
    smap = read_split_map(split_map) if split_map is not None else {}
    override = smap.get(name, smap.get(os.path.basename(name), {}))
    proto = read_protocol(scenario_dir)
    label = parse_scenario_label(name) or {}
    info = {"scenario": name, "path": scenario_dir, "road": label.get("road")}
    for key in ("density", "weather", "daytime"):
        for src, rec in (("split_map", override), ("data_protocol", proto), ("label", label)):
            if rec.get(key) is not None:
                info[key], info[f"{key}_source"] = rec[key], src
                break
        else:
            info[key], info[f"{key}_source"] = None, None
    return info


def describe_scenarios(root: str, split_map=None) -> List[dict]:
    """One dict per scenario of the split folder ``root`` (the scenarios the dataset reads, same order):
    :func:`scenario_info` plus ``cavs`` (CAV folders, ego first), ``rsus`` (negative ids), ``frames`` (ego
    timestamps) and ``lidar`` (the LiDAR file kinds found). For the run log of every protocol step."""
    smap = read_split_map(split_map) if split_map is not None else None
    rows = []
    for sc in index_split(root):
        info = scenario_info(sc.path, sc.name, smap)
        kinds = sorted({os.path.splitext(n)[1] for d in sc.lidar_files.values() for n in d.values()}
                       | ({".pcd"} if any(len(sc.lidar_files.get(c, {})) < len(sc.cav_ts[c]) for c in sc.cavs)
                          else set()))
        info.update(cavs=len(sc.cavs) - len(sc.rsus), rsus=len(sc.rsus), frames=len(sc.timestamps), lidar=kinds)
        rows.append(info)
    return rows


def format_scenarios(rows: List[dict]) -> str:
    """Text table of :func:`describe_scenarios` rows (scenario, density, weather, daytime, sources, agents)."""
    head = ("scenario", "density", "weather", "daytime", "from", "cavs", "rsus", "frames", "lidar")
    lines = [" | ".join(head), " | ".join("---" for _ in head)]
    for r in rows:
        src = "/".join(str(r.get(f"{k}_source") or "-") for k in ("density", "weather"))
        lines.append(" | ".join(str(x) for x in (r["scenario"], r["density"] or "unknown", r["weather"] or "unknown",
                                                 r["daytime"] or "-", src, r["cavs"], r["rsus"], r["frames"],
                                                 ",".join(r["lidar"]))))
    unknown = [r["scenario"] for r in rows if r["density"] is None]
    if unknown:
        lines.append(f"{len(unknown)} scenario(s) with no known density (not in S or D; listed, not dropped): "
                     + ", ".join(unknown))
    return "\n".join(lines)
