"""What made a checkpoint: package version and git commit, torch / spconv versions, a hash of the effective
hypes, the training split's fingerprint, the seed and the command line.

Recorded in every ``train_state_epoch<N>.pth`` (the companion of ``net_epoch<N>.pth``) and in ``eval.yaml``;
``opencood-radar info --model_dir D`` prints it. Loading a checkpoint under hypes whose hash differs warns
with the changed keys (:func:`check_hypes`).
"""
from __future__ import annotations

import hashlib
import json
import os
import platform
import shlex
import subprocess
import sys
import warnings
from typing import Any, Dict, Iterable, List, Optional

import torch

from opencood_radar.training.run_folder import plain

#: keys whose change is expected between training and evaluation or on resume (not warned about).
IGNORED_KEYS = ("root_dir", "validate_dir", "test_dir", "train_params.epoches", "wild_setting")


def hypes_hash(hypes: dict) -> str:
    """sha256 (first 16 hex digits) of the hypes as plain data, keys sorted."""
    text = json.dumps(plain(hypes), sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _flatten(obj: Any, prefix: str = "") -> Dict[str, Any]:
    if isinstance(obj, dict):
        out: Dict[str, Any] = {}
        for k, v in obj.items():
            out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        if not obj and prefix:
            out[prefix] = {}
        return out
    return {prefix: obj}


def diff_hypes(old: dict, new: dict, ignore: Iterable[str] = IGNORED_KEYS) -> List[str]:
    """Dotted keys whose value differs (or that exist on one side only) between two hypes, sorted;
    keys under an ``ignore`` prefix are left out."""
    a, b = _flatten(plain(old)), _flatten(plain(new))
    ign = tuple(ignore)

    def ignored(k: str) -> bool:
        return any(k == p or k.startswith(p + ".") for p in ign)

    return sorted(k for k in set(a) | set(b) if not ignored(k) and (k not in a or k not in b or a[k] != b[k]))


def check_hypes(stored: Optional[dict], current: dict, where: str, ignore: Iterable[str] = IGNORED_KEYS,
                log=None) -> List[str]:
    """Warn (``UserWarning`` and ``log``) when ``current`` differs from the hypes a checkpoint was trained
    with; returns the changed keys (empty when equal or when nothing was stored)."""
    if not stored:
        return []
    changed = diff_hypes(stored, current, ignore)
    if changed:
        shown = ", ".join(changed[:12]) + (f" (+{len(changed) - 12} more)" if len(changed) > 12 else "")
        msg = f"{where}: loaded under hypes that differ from the ones it was trained with: changed keys {shown}"
        warnings.warn(msg, stacklevel=2)
        if log is not None:
            log(f"warning: {msg}")
    return changed


def _git_commit() -> Optional[str]:
    here = os.path.dirname(os.path.abspath(__file__))
    try:
        r = subprocess.run(["git", "-C", here, "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        if r.returncode != 0:
            return None
        commit = r.stdout.strip()
        d = subprocess.run(["git", "-C", here, "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True, timeout=5)
        return commit + ("-dirty" if d.returncode == 0 and d.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None


def _dist_version(*names: str) -> Optional[str]:
    from importlib import metadata

    for n in names:
        try:
            return metadata.version(n)
        except metadata.PackageNotFoundError:
            continue
    # spconv wheels are named spconv-cu118, spconv-cu120 ...
    try:
        for dist in metadata.distributions():
            name = (dist.metadata.get("Name") or "").lower()
            if any(name.startswith(n) for n in names):
                return f"{dist.version} ({name})"
    except Exception:  # noqa: BLE001
        return None
    return None


def environment() -> Dict[str, Any]:
    """Versions and commit of the code that runs now."""
    from opencood_radar.version import __version__

    return {
        "opencood_radar": __version__,
        "git_commit": _git_commit(),
        "torch": str(torch.__version__),
        "spconv": _dist_version("spconv"),
        "python": platform.python_version(),
    }


def command_line(argv: Optional[List[str]] = None) -> str:
    return " ".join(shlex.quote(a) for a in (sys.argv if argv is None else argv))


def collect(hypes: dict, seed: Optional[int] = None, split: Optional[dict] = None, world: int = 1) -> Dict[str, Any]:
    """The provenance record of a training run (plain data: strings, numbers, lists, dicts)."""
    rec = environment()
    rec.update({
        "hypes_sha256": hypes_hash(hypes),
        "train_split": split,
        "seed": seed,
        "world_size": int(world),
        "command": command_line(),
    })
    return rec
