"""The step cache of the reproduction: ``<out>/steps/<step>/done.json`` keyed by a hash of the step's configuration.

A rerun skips finished steps and resumes a half-finished one of the same configuration; evaluation steps keep
their raw statistics (overall, per scenario, per range band, forward times) in ``stats.json`` beside ``done.json``
(a data format: nothing read from the cache runs code; an old cache's ``stats.pkl`` is read only through an
unpickler that admits numbers, containers and numpy arrays).
"""
from __future__ import annotations

import hashlib
import json
import os
import pickle
import shutil
import time
from typing import Any, Callable, Dict, List

import numpy as np

from opencood_radar.errors import DataError
from opencood_radar.training import find_last_checkpoint, selected_epoch
from opencood_radar.utils.atomic import atomic_write_text

EVAL_VERSION = 2  # stats layout: bump to re-run cached evaluations
STATS_KEYS = ("result_stats", "scenario_stats", "range_stats", "forward_ms", "resample_unit")


def config_key(config: Any) -> str:
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()[:16]


class Steps:
    """``<root>/steps/<name>/done.json`` = {key, config, result, seconds}; a step runs unless its marker
    exists with the same key. ``fn(step_dir, fresh)`` gets ``fresh=False`` when the folder holds a partial
    run of the same configuration (so it may resume) and ``True`` after a changed configuration was wiped."""

    def __init__(self, root: str, log=print):
        self.root = os.path.join(root, "steps")
        self.log = log
        self.ran: List[str] = []
        self.cached: List[str] = []
        self.keys: Dict[str, str] = {}  # step -> config key (later steps put their inputs' keys in their config)

    def dir(self, name: str) -> str:
        return os.path.join(self.root, name)

    def run(self, name: str, config: dict, fn: Callable[[str, bool], Any]) -> Any:
        key = config_key(config)
        self.keys[name] = key
        d = self.dir(name)
        marker = os.path.join(d, "done.json")
        if os.path.isfile(marker):
            with open(marker) as fh:
                m = json.load(fh)
            if m.get("key") == key:
                self.cached.append(name)
                return m["result"]
        keyfile = os.path.join(d, "config_key")
        fresh = True
        if os.path.isdir(d):
            same = os.path.isfile(keyfile) and open(keyfile).read().strip() == key
            if same:
                fresh = False
            else:
                shutil.rmtree(d)  # our own output of another configuration
        os.makedirs(d, exist_ok=True)
        atomic_write_text(keyfile, key)
        t0 = time.time()
        self.log(f"[step] {name} ...")
        result = fn(d, fresh)
        dt = time.time() - t0
        atomic_write_text(marker, json.dumps({"key": key, "config": config, "result": result, "seconds": dt},
                                             indent=1, default=str))
        self.log(f"[step] {name} done in {dt:.1f} s")
        self.ran.append(name)
        return result


#: the raw statistics of an evaluation step: plain JSON (tagged for float keys, tuples and arrays), never a pickle
STATS_FILE = "stats.json"
#: the file of caches written before 0.x-reliability: read only through :class:`_LegacyStatsUnpickler`
LEGACY_STATS_FILE = "stats.pkl"
_NUMERIC_KINDS = "biuf"  # bool, int, uint, float arrays only


def _encode(v):
    """A JSON-able form of stats: dicts with non-string keys, tuples and numpy arrays tagged."""
    if isinstance(v, dict):
        if all(isinstance(k, str) for k in v):
            return {"__map__": {k: _encode(x) for k, x in v.items()}}
        return {"__items__": [[_encode(k), _encode(x)] for k, x in v.items()]}
    if isinstance(v, tuple):
        return {"__tuple__": [_encode(x) for x in v]}
    if isinstance(v, list):
        return [_encode(x) for x in v]
    if isinstance(v, np.ndarray):
        if v.dtype.kind not in _NUMERIC_KINDS:
            raise TypeError(f"stats: cannot store an array of dtype {v.dtype}")
        return {"__array__": v.tolist(), "dtype": v.dtype.str, "shape": list(v.shape)}
    if isinstance(v, np.generic):
        return v.item()
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    raise TypeError(f"stats: cannot store a {type(v).__name__}")


def _decode(v, path: str):
    if isinstance(v, list):
        return [_decode(x, path) for x in v]
    if not isinstance(v, dict):
        return v
    if "__map__" in v:
        return {k: _decode(x, path) for k, x in v["__map__"].items()}
    if "__items__" in v:
        out = {}
        for k, x in v["__items__"]:
            k = _decode(k, path)
            out[tuple(k) if isinstance(k, list) else k] = _decode(x, path)
        return out
    if "__tuple__" in v:
        return tuple(_decode(x, path) for x in v["__tuple__"])
    if "__array__" in v:
        dt = np.dtype(str(v.get("dtype")))
        if dt.kind not in _NUMERIC_KINDS:
            raise DataError(f"{path}: array of dtype {dt} in the stats cache; expected numbers")
        return np.asarray(v["__array__"], dtype=dt).reshape([int(n) for n in v.get("shape", [-1])])
    raise DataError(f"{path}: unknown entry {sorted(v)[:3]} in the stats cache")


def write_stats(path: str, result: Dict[str, Any]) -> None:
    """The raw statistics (:data:`STATS_KEYS`) of an evaluation result, written atomically to ``path`` as JSON
    (:data:`STATS_FILE`; a data format: reading it back runs no code)."""
    atomic_write_text(path, json.dumps(_encode({k: result[k] for k in STATS_KEYS})))


class _LegacyStatsUnpickler(pickle.Unpickler):
    """Reads the ``stats.pkl`` of older caches without running code: only numpy's array / scalar / dtype
    reconstruction may be named by the file (plain containers and numbers need no names); anything else --
    ``os.system``, ``builtins.eval``, any class -- is refused."""

    _ALLOWED = {("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
                ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
                ("numpy.core.numeric", "_frombuffer"), ("numpy._core.numeric", "_frombuffer"),
                ("numpy", "ndarray"), ("numpy", "dtype"), ("_codecs", "encode")}  # encode: protocol-2 bytes

    def find_class(self, module, name):
        if (module, name) not in self._ALLOWED:
            raise pickle.UnpicklingError(f"refused global {module}.{name}")
        return super().find_class(module, name)


def read_stats(path: str) -> dict:
    """What :func:`write_stats` wrote. Where ``path`` (``.../stats.json``) is absent but the folder holds an old
    ``stats.pkl``, that one is read with :class:`_LegacyStatsUnpickler` (numbers, containers and numpy arrays
    only); a pickle naming anything else is refused with a :class:`DataError` saying to delete the step folder."""
    path = os.fspath(path)
    legacy = path if path.endswith(".pkl") else os.path.join(os.path.dirname(path), LEGACY_STATS_FILE)
    if not path.endswith(".pkl") and (os.path.isfile(path) or not os.path.isfile(legacy)):
        try:
            with open(path, "r", encoding="utf-8") as fh:
                doc = json.load(fh)
        except (ValueError, UnicodeDecodeError) as exc:
            raise DataError(f"{path}: not a stats cache ({exc}); delete the folder {os.path.dirname(path)} "
                            "and rerun (the step is recomputed)") from exc
        out = _decode(doc, path)
    else:
        try:
            with open(legacy, "rb") as fh:
                out = _LegacyStatsUnpickler(fh).load()
        except Exception as exc:  # noqa: BLE001 - any failure of an untrusted pickle is a refusal
            raise DataError(f"{legacy}: refused to read this old stats cache ({type(exc).__name__}: {exc}); it may "
                            f"run code. Delete the folder {os.path.dirname(legacy)} and rerun (the step is "
                            "recomputed)") from None
    if not isinstance(out, dict) or not set(STATS_KEYS) <= set(out):
        where = path if not path.endswith(".pkl") and os.path.isfile(path) else legacy
        raise DataError(f"{where}: expected the keys {list(STATS_KEYS)}; delete the folder {os.path.dirname(where)} "
                        "and rerun")
    return out


def selected_checkpoint(run_dir: str):
    """The epoch inference loads from a run folder: the one ``selected.yaml`` names (checkpoint selection by
    validation) when the trainer wrote it, else the last checkpoint."""
    try:
        ep = selected_epoch(run_dir)
    except Exception:  # noqa: BLE001 - an unreadable selection: fall back, inference will say more
        ep = None
    return ep if ep is not None else find_last_checkpoint(run_dir)
