"""Reading the trainer's hypes keys: one place that names the file and key on bad input."""
from __future__ import annotations

from typing import Any

from opencood_radar.errors import TrainConfigError

#: ``train_params.select_by`` values: which epoch a run folder hands to inference.
SELECT_BY = ("val_ap50", "val_loss", "last")


def src(hypes: dict) -> str:
    """The hypes' source file for messages (``hypes`` when unknown)."""
    return str(hypes.get("__file__", "hypes"))


def require(hypes: dict, path: str, kind=None, expected: str = ""):
    """The value at dotted ``path``; a missing key or a value not of ``kind`` raises :class:`TrainConfigError`
    naming the file, the key and what was expected (a bool is never accepted for a number)."""
    cur: Any = hypes
    for part in path.split("."):
        if not isinstance(cur, dict) or part not in cur:
            raise TrainConfigError(f"{src(hypes)}: {path}: expected {expected or 'a value'}, got nothing (key missing)")
        cur = cur[part]
    if kind is not None and (not isinstance(cur, kind) or isinstance(cur, bool) and kind is not bool):
        raise TrainConfigError(f"{src(hypes)}: {path}: expected {expected or kind}, got {cur!r}")
    return cur


def optional(hypes: dict, path: str, default, kind, expected: str):
    """Like :func:`require` but ``default`` when the key is absent (``None`` counts as absent)."""
    cur: Any = hypes
    for part in path.split("."):
        if not isinstance(cur, dict) or part not in cur or cur[part] is None:
            return default
        cur = cur[part]
    bool_ok = kind is bool or (isinstance(kind, tuple) and bool in kind)
    if not isinstance(cur, kind) or (isinstance(cur, bool) and not bool_ok):
        raise TrainConfigError(f"{src(hypes)}: {path}: expected {expected}, got {cur!r}")
    return cur


def selection_params(hypes: dict, has_validation: bool) -> dict:
    """``train_params.select_by`` / ``early_stop_patience`` / ``eval_ap`` checked and resolved.

    ``select_by``: ``val_ap50`` (best validation AP@0.5), ``val_loss`` (lowest validation loss) or ``last``;
    default ``val_loss`` when a validation folder exists, else ``last``. Without a validation folder a
    validation-based choice falls back to ``last`` (the caller logs it). ``eval_ap`` (validation AP@0.5 at
    every eval epoch, for the learning curves) defaults to True exactly when ``select_by`` is ``val_ap50``.
    ``early_stop_patience``: stop after this many eval epochs without improvement (0 / absent: never).
    """
    sel = optional(hypes, "train_params.select_by", None, str, f"one of {', '.join(SELECT_BY)}")
    if sel is not None and sel not in SELECT_BY:
        raise TrainConfigError(f"{src(hypes)}: train_params.select_by: expected one of {', '.join(SELECT_BY)}, got {sel!r}")
    requested = sel or ("val_loss" if has_validation else "last")
    effective = requested if has_validation else "last"
    patience = optional(hypes, "train_params.early_stop_patience", 0, int, "a number of eval epochs (int >= 0)")
    if patience < 0:
        raise TrainConfigError(f"{src(hypes)}: train_params.early_stop_patience: expected an int >= 0, got {patience!r}")
    eval_ap = optional(hypes, "train_params.eval_ap", effective == "val_ap50", bool, "true or false")
    if effective == "val_ap50":
        eval_ap = True
    return {"select_by": effective, "requested": requested, "early_stop_patience": int(patience),
            "eval_ap": bool(eval_ap and has_validation)}


def find_unused_setting(hypes: dict):
    """``train_params.find_unused_parameters``: True / False, or None (absent: probe the model, see
    :func:`opencood_radar.training.ddp.unused_parameters`)."""
    return optional(hypes, "train_params.find_unused_parameters", None, bool, "true or false")
