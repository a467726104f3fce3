"""OpenCOOD-style run folders: ``<logs>/<name>_<YYYY_MM_DD_HH_MM_SS>/`` with ``config.yaml``.

Files of a run folder (all written atomically):

============================  ==========================================================================
``config.yaml``               the hypes as used
``net_epoch<N>.pth``          plain ``state_dict`` after N finished epochs (OpenCOOD's ``load_saved_model``)
``train_state_epoch<N>.pth``  optimiser, scheduler, AMP scaler, RNG, sampler position, history, provenance
``selected.yaml``             the epoch handed to inference (``train_params.select_by``) and why
``learning_curves.csv/.png``  train / validation loss and validation AP@0.5 per epoch
``bad_frames.yaml``           frames skipped by ``--skip_bad_frames`` (when any)
``train.lock``                while a trainer runs: its pid, host and start time (:func:`acquire_run_lock`)
============================  ==========================================================================
"""
from __future__ import annotations

import copy
import json
import os
import re
import socket
import time
from datetime import datetime
from typing import List, Optional

import numpy as np

from opencood_radar.training.params import require
from opencood_radar.utils.atomic import atomic_write_text
from opencood_radar.utils.safe_yaml import dump_yaml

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


LOCK_FILE = "train.lock"
#: a lock file this young without readable content may be one being written right now
_LOCK_GRACE_S = 10.0


class RunLock:
    """A held ``train.lock``; :meth:`release` removes it (only while it is still ours)."""

    def __init__(self, path: str, owner: dict):
        self.path, self.owner = path, owner

    def release(self) -> None:
        if read_lock(self.path) == self.owner:
            try:
                os.remove(self.path)
            except FileNotFoundError:
                pass


def read_lock(path: str) -> Optional[dict]:
    """The owner record of a lock file, or None when it is absent or unreadable."""
    try:
        with open(path, "r", encoding="utf-8") as fh:
            rec = json.loads(fh.read(4096))
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) else None


def _pid_alive(pid) -> bool:
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # a process of another user
    except (OverflowError, ValueError, TypeError):
        return False
    return True


def lock_state(path: str) -> str:
    """``"free"`` (no lock), ``"held"`` (its owner runs, or cannot be checked: another host) or ``"stale"``."""
    if not os.path.lexists(path):
        return "free"
    rec = read_lock(path)
    if rec is None:
        try:
            young = time.time() - os.path.getmtime(path) < _LOCK_GRACE_S
        except OSError:
            return "free"
        return "held" if young else "stale"
    if rec.get("host") != socket.gethostname():
        return "held"
    return "held" if _pid_alive(rec.get("pid")) else "stale"


def acquire_run_lock(run_dir: str, log=print) -> RunLock:
    """Take ``<run_dir>/train.lock`` (created exclusively, holding this process's pid, host and start time).

    A lock whose owner still runs -- or runs on another host, which cannot be checked from here -- is refused
    with one line (:class:`~opencood_radar.errors.RunLockedError`) naming the owner: two trainers in one folder
    would overwrite each other's checkpoints and curves. A stale lock (same host, that pid gone: a killed
    trainer) is reported and taken over."""
    from opencood_radar.errors import RunLockedError

    path = os.path.join(run_dir, LOCK_FILE)
    me = {"pid": os.getpid(), "host": socket.gethostname(), "started": datetime.now().isoformat(timespec="seconds")}
    for _ in range(3):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            state, rec = lock_state(path), read_lock(path) or {}
            if state == "held":
                raise RunLockedError(
                    f"{run_dir}: in use by another trainer (pid {rec.get('pid', '?')} on {rec.get('host', '?')}, "
                    f"since {rec.get('started', '?')}; lock file {path}); wait for it to finish, or delete the "
                    "lock file if that trainer is gone") from None
            log(f"{path}: stale lock of pid {rec.get('pid', '?')} on {rec.get('host', '?')} (since "
                f"{rec.get('started', '?')}; that process is gone): taking it over")
            try:
                os.remove(path)
            except FileNotFoundError:
                pass
            continue
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(json.dumps(me))
        return RunLock(path, me)
    raise RunLockedError(f"{path}: could not take the run folder's lock (another trainer keeps taking it)")


def write_bad_frames(run_dir: str, frames: List[dict], stage: str = "train") -> str:
    """``bad_frames.yaml``: ``{count, stage, frames: [{epoch, index, error}]}`` (atomic)."""
    path = os.path.join(run_dir, BAD_FRAMES_FILE)
    atomic_write_text(path, dump_yaml({"stage": stage, "count": len(frames), "frames": list(frames)},
                                           sort_keys=False))
    return path
