"""The step cache of the reproduction: ``<out>/steps/<step>/done.json`` keyed by a hash of the step's configuration.

A rerun skips finished steps and resumes a half-finished one of the same configuration; evaluation steps keep
their raw statistics (overall, per scenario, per range band, forward times) in ``stats.pkl`` beside ``done.json``.
"""
from __future__ import annotations

import hashlib
import json
import os
import pickle
import shutil
import time
from typing import Any, Callable, Dict, List

from opencood_radar.training import find_last_checkpoint, selected_epoch
from opencood_radar.utils.atomic import atomic_path, atomic_write_text

EVAL_VERSION = 2  # stats.pkl layout: bump to re-run cached evaluations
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


def write_stats(path: str, result: Dict[str, Any]) -> None:
    """The raw statistics (:data:`STATS_KEYS`) of an evaluation result, written atomically to ``path``."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            pickle.dump({k: result[k] for k in STATS_KEYS}, fh)


def read_stats(path: str) -> dict:
    """What :func:`write_stats` wrote."""
    with open(path, "rb") as fh:
        return pickle.load(fh)


def selected_checkpoint(run_dir: str):
    """The epoch inference loads from a run folder: the one ``selected.yaml`` names (checkpoint selection by
    validation) when the trainer wrote it, else the last checkpoint."""
    try:
        ep = selected_epoch(run_dir)
    except Exception:  # noqa: BLE001 - an unreadable selection: fall back, inference will say more
        ep = None
    return ep if ep is not None else find_last_checkpoint(run_dir)
