"""Checkpoints: ``net_epoch<N>.pth`` + ``train_state_epoch<N>.pth``, safe loading, resume with fallback.

- ``net_epoch<N>.pth`` is a plain ``state_dict`` (OpenCOOD's ``load_saved_model`` reads it), N = finished epochs.
- ``train_state_epoch<N>.pth`` holds only tensors, numbers, strings and plain containers: optimiser,
  scheduler and AMP-scaler states, every RNG state (:mod:`opencood_radar.training.rng`), the learning curves
  and the selection state, the provenance, the hypes as YAML text, and the sha256 of its ``net_epoch<N>.pth``.
- Everything is read with ``torch.load(weights_only=True)``: a file that needs arbitrary unpickling (a
  tampered run folder) is refused with :class:`~opencood_radar.errors.CheckpointError` naming it.
- The pair is one unit: the train state is written first (atomically) with the hash of the net file's bytes,
  then the net file (atomically). On resume (:func:`resolve_resume`) an epoch counts only when its net file
  loads and its train state loads and matches that hash; otherwise a warning names the file and the previous
  valid epoch is used. A run folder with no train state at all (OpenCOOD's own) resumes with a fresh
  optimiser and a fast-forwarded scheduler, said in a warning.
- A trained run folder is read back by :func:`load_trained` (hypes, model in eval mode, epoch), the epoch chosen
  by :func:`choose_epoch` (``--epoch``, ``--last``, ``selected.yaml``, latest); :func:`checkpoint_record` is what
  ``eval.yaml`` says about the checkpoint and its provenance.
"""
from __future__ import annotations

import hashlib
import io
import os
import pickle
import re
import warnings
import zipfile
from typing import Any, Dict, List, Optional, Tuple

import torch

from opencood_radar.errors import CheckpointError, ConfigError
from opencood_radar.training.ddp import unwrap
from opencood_radar.training.provenance import check_hypes, command_line, environment
from opencood_radar.training.rng import capture_rng, restore_rng
from opencood_radar.training.select import read_selected, selected_epoch
from opencood_radar.utils.atomic import atomic_write_bytes

CHECKPOINT_RE = re.compile(r"^net_epoch(\d+)\.pth$")
TRAIN_STATE_FORMAT = 2


def net_path(model_dir: str, epoch: int) -> str:
    return os.path.join(model_dir, f"net_epoch{int(epoch)}.pth")


def train_state_path(model_dir: str, epoch: int) -> str:
    return os.path.join(model_dir, f"train_state_epoch{int(epoch)}.pth")


def list_checkpoints(model_dir: str) -> List[int]:
    """Every N of ``net_epoch<N>.pth`` in ``model_dir``, ascending."""
    if not os.path.isdir(model_dir):
        return []
    return sorted(int(m.group(1)) for m in map(CHECKPOINT_RE.match, os.listdir(model_dir)) if m)


def find_last_checkpoint(model_dir: str) -> int:
    """Highest N of ``net_epoch<N>.pth`` in ``model_dir`` (0 when there is none)."""
    eps = list_checkpoints(model_dir)
    return eps[-1] if eps else 0


def safe_load(path: str, map_location="cpu") -> Any:
    """``torch.load(path, weights_only=True)``; unsafe, truncated or unreadable files raise
    :class:`CheckpointError` naming ``path``."""
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except FileNotFoundError:
        raise
    except pickle.UnpicklingError as exc:
        detail = [ln.strip() for ln in str(exc).splitlines() if "Unsupported" in ln or "global" in ln.lower()]
        raise CheckpointError(
            f"{path}: refused: the file holds objects other than tensors, numbers and plain containers "
            f"(loading it could run code from the file; only weights_only loading is allowed)"
            + (f": {detail[0].split('. Please use')[0]}" if detail else "")) from exc
    except (EOFError, RuntimeError, OSError, ValueError, zipfile.BadZipFile, AttributeError, TypeError,
            IndexError, KeyError) as exc:
        raise CheckpointError(f"{path}: unreadable checkpoint (truncated or corrupt: {type(exc).__name__}: "
                              f"{str(exc).splitlines()[0] if str(exc) else ''})") from exc


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def file_sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def plain_state(obj, key: str = "train state"):
    """``obj`` with only tensors, numbers, strings, None and plain containers (what ``weights_only`` loads):
    str subclasses become str, numpy scalars numbers, numpy arrays tensors; anything else is an error."""
    import collections

    import numpy as np

    if obj is None or type(obj) in (bool, int, float):
        return obj
    if torch.is_tensor(obj):
        return obj
    if isinstance(obj, str):
        return str(obj)
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return torch.from_numpy(obj.copy())
    if isinstance(obj, bool):  # subclasses of the number types (IntEnum ...)
        return bool(obj)
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        return float(obj)
    if isinstance(obj, collections.Counter):
        return collections.Counter({plain_state(k, key): plain_state(v, key) for k, v in obj.items()})
    if isinstance(obj, dict):
        return {plain_state(k, key): plain_state(v, f"{key}.{k}") for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        vals = [plain_state(v, f"{key}[{i}]") for i, v in enumerate(obj)]
        return vals if isinstance(obj, list) else tuple(vals)
    raise CheckpointError(f"{key}: cannot be stored in a train state ({type(obj).__name__} is not a tensor, "
                          "number, string or plain container)")


def _to_bytes(obj) -> bytes:
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def save_checkpoint(model_dir: str, epoch: int, model, optimizer=None, scheduler=None, scaler=None,
                    extra: Optional[Dict[str, Any]] = None, fsync: bool = True) -> str:
    """Write ``train_state_epoch<epoch>.pth`` then ``net_epoch<epoch>.pth``, each atomically; returns the
    net path. ``extra``: more plain entries for the train state (history, selection, provenance ...)."""
    net = _to_bytes(unwrap(model).state_dict())
    state = {
        "format": TRAIN_STATE_FORMAT,
        "epoch": int(epoch),
        "model_sha256": _sha256(net),
        "optimizer": None if optimizer is None else optimizer.state_dict(),
        "scheduler": None if scheduler is None else scheduler.state_dict(),
        "scaler": None if scaler is None else scaler.state_dict(),
        "rng": capture_rng(),
    }
    if extra:
        state.update(extra)
    atomic_write_bytes(train_state_path(model_dir, epoch), _to_bytes(plain_state(state)))
    path = net_path(model_dir, epoch)
    atomic_write_bytes(path, net)
    return path


def read_train_state(model_dir: str, epoch: int) -> Optional[dict]:
    """The train state of ``epoch`` (None when the file does not exist); unsafe/corrupt -> CheckpointError."""
    path = train_state_path(model_dir, epoch)
    if not os.path.isfile(path):
        return None
    state = safe_load(path)
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: expected a mapping (train state), got {type(state).__name__}")
    return state


def describe_mismatch(model: torch.nn.Module, state: dict) -> List[str]:
    """Human-readable differences between a state_dict and a model's parameters/buffers."""
    own = unwrap(model).state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    shapes = [f"{k}: checkpoint {tuple(state[k].shape)} vs model {tuple(own[k].shape)}"
              for k in sorted(set(own) & set(state))
              if torch.is_tensor(state[k]) and tuple(state[k].shape) != tuple(own[k].shape)]
    out = []

    def few(xs):
        return ", ".join(xs[:6]) + (f" (+{len(xs) - 6} more)" if len(xs) > 6 else "")

    if missing:
        out.append(f"missing in the checkpoint: {few(missing)}")
    if unexpected:
        out.append(f"not in the model: {few(unexpected)}")
    if shapes:
        out.append(f"shape mismatch: {few(shapes)}")
    return out


def load_state_into(model: torch.nn.Module, state: Any, path: str, hypes_note: str = "") -> None:
    """``model.load_state_dict(state)`` or :class:`CheckpointError` saying what differs."""
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: expected a state_dict (mapping of tensors), got {type(state).__name__}")
    diffs = describe_mismatch(model, state)
    if diffs:
        raise CheckpointError(f"{path}: the weights do not fit the model ({type(unwrap(model)).__name__}): "
                              + "; ".join(diffs) + (f"; {hypes_note}" if hypes_note else ""))
    unwrap(model).load_state_dict(state)


def load_model_weights(model: torch.nn.Module, model_dir: str, epoch: Optional[int] = None,
                       map_location="cpu", hypes: Optional[dict] = None, log=None) -> int:
    """Load ``net_epoch<epoch>.pth`` (default: the latest) into ``model``; returns the epoch loaded.

    ``hypes`` given and the epoch's train state records the hypes it was trained with: changed keys are
    warned about, and named in the error when the weights do not fit.
    """
    ep = find_last_checkpoint(model_dir) if epoch is None else int(epoch)
    path = net_path(model_dir, ep)
    if ep <= 0 or not os.path.isfile(path):
        raise FileNotFoundError(f"{model_dir}: no checkpoint net_epoch<N>.pth found" if epoch is None
                                else f"{path}: checkpoint not found")
    state = safe_load(path, map_location=map_location)
    note = ""
    if hypes is not None:
        try:
            ts = read_train_state(model_dir, ep)
        except CheckpointError as exc:
            warnings.warn(str(exc), stacklevel=2)
            ts = None
        stored = stored_hypes(ts)
        changed = check_hypes(stored, hypes, path, log=log)
        if changed:
            note = "hypes keys changed since training: " + ", ".join(changed[:12])
    load_state_into(model, state, path, note)
    return ep


def stored_hypes(train_state: Optional[dict]) -> Optional[dict]:
    """The hypes a train state recorded (None when absent or unreadable)."""
    import yaml

    text = (train_state or {}).get("hypes_yaml")
    if not isinstance(text, str):
        return None
    from opencood_radar.utils import safe_yaml

    try:
        return safe_yaml.load_text(text, "train state hypes_yaml")  # size / alias-expansion limits
    except (yaml.YAMLError, ConfigError):
        return None


def apply_train_state(state: dict, optimizer, scheduler, scaler=None, where: str = "train state") -> None:
    """Restore optimiser / scheduler / scaler / RNG from a train state read by :func:`read_train_state`."""
    try:
        if state.get("optimizer") is not None:
            optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state.get("scheduler"))
        if scaler is not None and state.get("scaler") is not None:
            scaler.load_state_dict(state["scaler"])
    except (KeyError, ValueError, TypeError, RuntimeError) as exc:
        raise CheckpointError(f"{where}: optimiser/scheduler state does not fit ({type(exc).__name__}: {exc})") from exc
    restore_rng(state.get("rng") or {}, where)


def load_train_state(model_dir: str, epoch: int, optimizer, scheduler, scaler=None) -> bool:
    """Restore optimiser / scheduler / scaler / RNG from ``train_state_epoch<epoch>.pth``; False if absent."""
    state = read_train_state(model_dir, epoch)
    if state is None:
        return False
    apply_train_state(state, optimizer, scheduler, scaler, train_state_path(model_dir, epoch))
    return True


def resolve_resume(model_dir: str, map_location="cpu", log=None) -> Tuple[int, Optional[dict], Optional[dict]]:
    """The epoch to resume ``model_dir`` from: ``(epoch, net state_dict, train state or None)``; (0, None, None)
    when the folder has no checkpoint.

    The newest epoch whose net file loads and whose train state loads and matches the net file's hash wins;
    every newer epoch skipped is named in a warning. With no train state anywhere in the folder (an OpenCOOD
    run folder), the newest loadable net file is used with ``train state None`` (the caller starts a fresh
    optimiser and says so). A folder whose every net file is unreadable raises :class:`CheckpointError`.
    """
    def warn(msg):
        warnings.warn(msg, stacklevel=3)
        if log is not None:
            log(f"warning: {msg}")

    epochs = list_checkpoints(model_dir)
    if not epochs:
        return 0, None, None
    any_state = any(os.path.isfile(train_state_path(model_dir, e)) for e in epochs)
    problems = []
    newest_net = None  # (epoch, state_dict) of the newest loadable net file
    for ep in reversed(epochs):
        path = net_path(model_dir, ep)
        try:
            net = safe_load(path, map_location=map_location)
        except CheckpointError as exc:
            problems.append(str(exc))
            warn(f"{exc}; falling back to an earlier epoch")
            continue
        if newest_net is None:
            newest_net = (ep, net)
        if not any_state:
            break
        spath = train_state_path(model_dir, ep)
        try:
            ts = read_train_state(model_dir, ep)
        except CheckpointError as exc:
            problems.append(str(exc))
            warn(f"{exc}; falling back to an earlier epoch")
            continue
        if ts is None:
            msg = f"{spath}: missing (the run stopped between the two files of epoch {ep}?)"
            problems.append(msg)
            warn(f"{msg}; falling back to an earlier epoch")
            continue
        want = ts.get("model_sha256")
        if want is not None and want != file_sha256(path):
            msg = f"{path}: does not match {os.path.basename(spath)} (different sha256: files of two runs mixed?)"
            problems.append(msg)
            warn(f"{msg}; falling back to an earlier epoch")
            continue
        return ep, net, ts
    if newest_net is not None and not any_state:
        warn(f"{model_dir}: no train_state_epoch<N>.pth: resuming epoch {newest_net[0]} with a fresh optimiser "
             "and a fast-forwarded scheduler (RNG and data order not restored)")
        return newest_net[0], newest_net[1], None
    raise CheckpointError(f"{model_dir}: no epoch with a valid checkpoint pair to resume from: " + "; ".join(problems))


def choose_epoch(model_dir: str, epoch=None, last: bool = False):
    """(epoch or None for the latest, how it was chosen): ``--epoch``, ``--last``, ``selected.yaml``, latest."""
    if epoch is not None:
        return int(epoch), "--epoch"
    if not last:
        sel = selected_epoch(model_dir)
        if sel is not None:
            rec = read_selected(model_dir) or {}
            return sel, f"selected.yaml (select_by: {rec.get('select_by')})"
    return None, "latest"


#: hypes keys whose value names a Python module the pipeline imports (a user's fuser / radar reader package)
CODE_KEYS = ("module",)
TRUST_FLAG = "--trust_config_code"


def config_code_keys(hypes, prefix: str = "") -> List[str]:
    """Dotted paths of every ``module:`` entry (non-empty) in ``hypes``: keys that make the pipeline import code."""
    out: List[str] = []
    if isinstance(hypes, dict):
        for k, v in hypes.items():
            path = f"{prefix}.{k}" if prefix else str(k)
            if k in CODE_KEYS and v not in (None, "", False):
                out.append(path)
            else:
                out += config_code_keys(v, path)
    elif isinstance(hypes, list):
        for i, v in enumerate(hypes):
            out += config_code_keys(v, f"{prefix}[{i}]")
    return out


def check_config_code(hypes: dict, cfg_path: str, trust: bool) -> None:
    """Refuse a run folder's config that would import a module unless the user said ``--trust_config_code``
    (a run folder from elsewhere is data; importing a module it names runs that module's code)."""
    keys = config_code_keys(hypes)
    if keys and not trust:
        k = keys[0]
        val = hypes
        for part in k.split("."):
            val = val.get(part) if isinstance(val, dict) else None
        raise ConfigError(f"{cfg_path}: {k}: {val!r} would import code named by the run folder; refused. Pass "
                          f"{TRUST_FLAG} if you trust this run folder" + (f" (also: {', '.join(keys[1:])})"
                                                                          if len(keys) > 1 else ""))


def load_trained(model_dir: str, device, epoch=None, last: bool = False, trust_config_code: bool = False):
    """(hypes, model, epoch) of a run folder, model in eval mode on ``device``.

    A ``module:`` key in the run folder's ``config.yaml`` (``model.args.fusion_args.fuser.module``,
    ``radar.module``) is refused unless ``trust_config_code`` (:func:`check_config_code`): nothing is imported.

    ``epoch`` None: the epoch ``selected.yaml`` names (``train_params.select_by``), else the latest; ``last``:
    the latest. A ``config.yaml`` edited since training is warned about (the changed keys are named); weights
    that do not fit the model raise :class:`~opencood_radar.errors.CheckpointError` saying what differs.
    """
    from opencood_radar.config import load_hypes
    from opencood_radar.registry import create_model

    cfg = os.path.join(model_dir, "config.yaml")
    if not os.path.isfile(cfg):
        raise FileNotFoundError(f"{cfg}: not found (is --model_dir a run folder?)")
    hypes = load_hypes(cfg)
    check_config_code(hypes, cfg, trust_config_code)
    model = create_model(hypes)
    ep, _ = choose_epoch(model_dir, epoch, last)
    ep = load_model_weights(model, model_dir, ep, map_location="cpu", hypes=hypes)
    return hypes, model.to(device).eval(), ep


def checkpoint_record(model_dir: str, epoch: int, how: str) -> dict:
    """``checkpoint`` and ``provenance`` entries of eval.yaml for ``net_epoch<epoch>.pth`` of ``model_dir``."""
    try:
        ts = read_train_state(model_dir, epoch)
    except CheckpointError:
        ts = None
    return {
        "checkpoint": {"model_dir": os.path.abspath(model_dir), "file": f"net_epoch{epoch}.pth", "epoch": int(epoch),
                       "chosen_by": how},
        "provenance": {"training": (ts or {}).get("provenance"),
                       "evaluation": dict(environment(), command=command_line())},
    }
