"""Evaluation-time overrides of the hypes: OpenCOOD ``wild_setting`` keys (pose noise, latency) and the data keys
``inference --data`` may change (what is read, never the model's inputs' shapes), parsed from ``KEY=VALUE``
command-line items; the settings of the Fig. 6 robustness sweeps.
"""
from __future__ import annotations

import copy
from typing import Any, Callable, Dict, Iterable, Optional

import math

import yaml

from opencood_radar.errors import ConfigError
from opencood_radar.utils import safe_yaml

# wild_setting keys of OpenCOOD's opencood/data_utils/datasets/basedataset.py (docs/host.md)
WILD_KEYS = ("seed", "async", "async_overhead", "async_mode", "loc_err", "xyz_std", "ryp_std",
             "data_size", "transmission_speed", "backbone_delay")
#: what each ``--wild`` value must be, as the YAML ``wild_setting`` section: ``bool``, ``int``, a tuple of
#: choices, or ``(">=", 0)`` / ``(">", 0)`` for a finite number with that bound
WILD_VALUES = {"seed": int, "async": bool, "loc_err": bool, "async_mode": ("sim", "real"),
               "async_overhead": (">=", 0.0), "xyz_std": (">=", 0.0), "ryp_std": (">=", 0.0),
               "data_size": (">=", 0.0), "backbone_delay": (">=", 0.0), "transmission_speed": (">", 0.0)}
#: what each ``--data`` value must be (``lidar.file_name`` and ``classes`` are checked by the dataset)
DATA_VALUES = {"fov": bool, "radar.velocity_encoding": ("auto", "mps", "flag"),
               "radar.max_abs_doppler": (">", 0.0, "or null")}


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def check_value(flag: str, key: str, value, rule) -> None:
    """Refuse ``value`` of ``key`` unless it fits ``rule`` (:data:`WILD_VALUES`): a :class:`ConfigError`
    (exit status 2, one line) naming the flag, the key and what was expected."""
    if rule is None:
        return
    if rule is bool:
        ok, want = isinstance(value, bool), "true or false"
    elif rule is int:
        ok, want = isinstance(value, int) and not isinstance(value, bool), "an integer"
    elif isinstance(rule, tuple) and rule and rule[0] in (">=", ">"):
        op, lo = rule[0], rule[1]
        nullable = len(rule) > 2
        ok = (value is None and nullable) or (_is_num(value) and (value >= lo if op == ">=" else value > lo))
        want = f"a number {op} {lo:g}" + (" or null" if nullable else "")
    else:
        ok, want = value in rule, "one of " + ", ".join(map(str, rule))
    if not ok:
        raise ConfigError(f"{flag} {key}={value!r}: expected {want}")



def parse_key_values(items: Optional[Iterable[str]], flag: str, example: str,
                     check_key: Callable[[str, str], None], raw_value: Callable[[str], bool] = lambda k: False
                     ) -> Dict[str, Any]:
    """``KEY=VALUE`` command-line items -> dict, values parsed as YAML (or kept as text where ``raw_value(key)``);
    ``check_key(key, item)`` raises for a key the option does not take. Errors name ``flag`` and the item."""
    out: Dict[str, Any] = {}
    for item in items or ():
        if "=" not in item:
            raise ConfigError(f"{flag} {item!r}: expected key=value, e.g. {example}")
        key, val = item.split("=", 1)
        key = key.strip()
        check_key(key, item)
        if raw_value(key):
            out[key] = val
            continue
        try:
            out[key] = safe_yaml.load_text(val, f"{flag} {key}")  # bounded like every YAML read
        except yaml.YAMLError as exc:
            raise ConfigError(f"{flag} {item!r}: the value is not valid YAML ({' '.join(str(exc).split())})") from exc
    return out


def parse_wild(items: Optional[Iterable[str]]) -> Dict[str, Any]:
    """``["xyz_std=0.2", "async=true"]`` -> ``{"xyz_std": 0.2, "async": True}`` (values parsed as YAML and checked
    against :data:`WILD_VALUES`: ``loc_err=maybe`` is refused, not read as true)."""
    def check(key: str, item: str) -> None:
        if key not in WILD_KEYS:
            raise ConfigError(f"--wild {item!r}: unknown wild_setting key {key!r}; known: {', '.join(WILD_KEYS)}")

    out = parse_key_values(items, "--wild", "xyz_std=0.2", check)
    for k, v in out.items():
        check_value("--wild", k, v, WILD_VALUES.get(k))
    return out


def apply_wild(hypes: dict, overrides: Dict[str, Any]) -> dict:
    """Copy of ``hypes`` with ``wild_setting`` keys replaced (the section is created when missing)."""
    hypes = copy.deepcopy(hypes)
    if overrides:
        ws = hypes.get("wild_setting")
        if ws is None:
            ws = hypes["wild_setting"] = {}
        if not isinstance(ws, dict):
            raise ValueError(f"{hypes.get('__file__', 'hypes')}: wild_setting: expected a mapping, got {ws!r}")
        for k, v in overrides.items():
            if k not in WILD_KEYS:
                raise ValueError(f"wild_setting.{k}: unknown key; known: {', '.join(WILD_KEYS)}")
            ws[k] = v
    return hypes


#: data keys ``inference --data`` may override: what is read, never the model's inputs' shapes
DATA_OVERRIDE_KEYS = ("lidar.file_name", "fov", "radar.velocity_encoding", "radar.max_abs_doppler", "classes")


def parse_data_overrides(items: Optional[Iterable[str]]) -> Dict[str, Any]:
    """``["lidar.file_name={ts}_fog.pcd", "fov=true"]`` -> ``{"lidar.file_name": "{ts}_fog.pcd", "fov": True}``
    (values parsed as YAML, file-name patterns kept as text); only :data:`DATA_OVERRIDE_KEYS`: keys that change
    which data is read and how, not the model (evaluate a trained model on V2X-R's fog LiDAR, or in its
    front-camera FOV setting)."""
    def check(key: str, item: str) -> None:
        if key not in DATA_OVERRIDE_KEYS:
            raise ConfigError(f"--data {item!r}: {key!r} cannot be overridden at evaluation; allowed (keys that "
                             f"change what is read, not the model): {', '.join(DATA_OVERRIDE_KEYS)}")

    out = parse_key_values(items, "--data", "lidar.file_name={ts}_fog.pcd", check,
                           raw_value=lambda k: k.endswith("file_name"))
    for k, v in out.items():
        check_value("--data", k, v, DATA_VALUES.get(k))
    return out


def apply_data_overrides(hypes: dict, overrides: Dict[str, Any]) -> dict:
    """Copy of ``hypes`` with the dotted ``overrides`` keys set (sections created when missing)."""
    hypes = copy.deepcopy(hypes)
    for key, value in (overrides or {}).items():
        node = hypes
        parts = key.split(".")
        for part in parts[:-1]:
            nxt = node.get(part)
            if nxt is None:
                nxt = node[part] = {}
            if not isinstance(nxt, dict):
                raise ValueError(f"{hypes.get('__file__', 'hypes')}: {part}: expected a mapping to set {key}, got {nxt!r}")
            node = nxt
        node[parts[-1]] = value
    return hypes


def pose_error_setting(err: float) -> Dict[str, Any]:
    """Fig. 6 (left): Gaussian pose noise of ``err`` metres on x/y/z and ``err`` degrees on the angles."""
    return {"loc_err": err > 0, "xyz_std": float(err), "ryp_std": float(err)}


def latency_setting(ms: float) -> Dict[str, Any]:
    """Fig. 6 (right): a fixed communication delay of ``ms`` (OpenCOOD ``async_mode: sim``)."""
    return {"async": ms > 0, "async_mode": "sim", "async_overhead": float(ms)}
