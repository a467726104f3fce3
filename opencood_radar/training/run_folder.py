"""OpenCOOD-style run folders: ``<logs>/<name>_<YYYY_MM_DD_HH_MM_SS>/`` with ``config.yaml``.

Files of a run folder (all written atomically):

============================  ==========================================================================
``config.yaml``               the hypes as used
``net_epoch<N>.pth``          plain ``state_dict`` after N finished epochs (OpenCOOD's ``load_saved_model``)
``train_state_epoch<N>.pth``  optimiser, scheduler, AMP scaler, RNG, sampler position, history, provenance
``selected.yaml``             the epoch handed to inference (``train_params.select_by``) and why
``learning_curves.csv/.png``  train / validation loss and validation AP@0.5 per epoch
``bad_frames.yaml``           frames skipped by ``--skip_bad_frames`` (when any)
============================  ==========================================================================
"""
from __future__ import annotations

import copy
import os
import re
from datetime import datetime
from typing import List, Optional

import numpy as np
import yaml

from opencood_radar.training.params import require
from opencood_radar.utils.atomic import atomic_write_text

DEFAULT_LOGS_DIR = "opencood_radar_logs"
BAD_FRAMES_FILE = "bad_frames.yaml"
# temporaries of opencood_radar.utils.atomic.atomic_path: ".<name>.<random>.tmp"
_TMP_RE = re.compile(r"^\..+\.tmp$")


def plain(obj):
    """Hypes -> plain YAML-able python (numpy arrays/scalars to lists/floats; private ``__x__`` keys dropped)."""
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items() if not (isinstance(k, str) and k.startswith("__"))}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def dump_hypes(hypes: dict, path: str) -> None:
    """Write ``hypes`` to ``path`` atomically: alias of :func:`opencood_radar.config.dump_hypes` (the one writer)."""
    from opencood_radar.config import dump_hypes as _dump
    _dump(hypes, path)


def create_run_dir(hypes: dict, logs_dir: str = DEFAULT_LOGS_DIR) -> str:
    """``<logs_dir>/<name>_<YYYY_MM_DD_HH_MM_SS>/`` with ``config.yaml`` (a unique suffix if the second repeats)."""
    name = str(require(hypes, "name", str, "a run name"))
    stamp = datetime.now().strftime("%Y_%m_%d_%H_%M_%S")
    base = os.path.join(logs_dir, f"{name}_{stamp}")
    path, k = base, 1
    while os.path.exists(path):
        path, k = f"{base}_{k}", k + 1
    os.makedirs(path)
    dump_hypes(hypes, os.path.join(path, "config.yaml"))
    return path


def override_data_dirs(hypes: dict, data_dir: Optional[str]) -> dict:
    """``--data_dir DIR`` -> ``root_dir = DIR/train``, ``validate_dir = DIR/validate``, ``test_dir = DIR/test``."""
    if not data_dir:
        return hypes
    hypes = copy.deepcopy(hypes)
    for key, sub in (("root_dir", "train"), ("validate_dir", "validate"), ("test_dir", "test")):
        hypes[key] = os.path.join(data_dir, sub)
    return hypes


def remove_stale_temporaries(run_dir: str) -> List[str]:
    """Delete the ``.<file>.<random>.tmp`` files an interrupted atomic write left in ``run_dir``; their names."""
    gone = []
    if os.path.isdir(run_dir):
        for f in sorted(os.listdir(run_dir)):
            p = os.path.join(run_dir, f)
            if _TMP_RE.match(f) and os.path.isfile(p):
                os.remove(p)
                gone.append(f)
    return gone


def write_bad_frames(run_dir: str, frames: List[dict], stage: str = "train") -> str:
    """``bad_frames.yaml``: ``{count, stage, frames: [{epoch, index, error}]}`` (atomic)."""
    path = os.path.join(run_dir, BAD_FRAMES_FILE)
    atomic_write_text(path, yaml.safe_dump({"stage": stage, "count": len(frames), "frames": list(frames)},
                                           sort_keys=False))
    return path
