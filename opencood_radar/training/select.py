"""Checkpoint selection by validation, early stopping, and learning curves.

The trainer keeps one history row per finished epoch: ``epoch, train_loss, val_loss, val_ap50, lr, time_s,
skipped_steps`` (validation entries None on epochs without validation). From it:

- :func:`select_epoch`: the epoch ``train_params.select_by`` picks: ``val_ap50`` the highest validation
  AP@0.5, ``val_loss`` the lowest validation loss (ties: the earliest epoch), ``last`` the last epoch;
- :func:`should_stop`: early stop after ``early_stop_patience`` eval epochs without a better value;
- ``selected.yaml`` (:func:`write_selected` / :func:`read_selected` / :func:`selected_epoch`) names the
  epoch inference loads by default;
- ``learning_curves.csv`` and ``learning_curves.png`` (:func:`write_learning_curves`,
  :func:`plot_learning_curves`, headless matplotlib).
"""
from __future__ import annotations

import csv
import io
import math
import os
from typing import Any, Dict, List, Optional, Tuple

import yaml

from opencood_radar.utils.atomic import atomic_path, atomic_write_text
from opencood_radar.utils.safe_yaml import dump_yaml

SELECTED_FILE = "selected.yaml"
CURVES_CSV = "learning_curves.csv"
CURVES_PNG = "learning_curves.png"
COLUMNS = ("epoch", "train_loss", "val_loss", "val_ap50", "lr", "time_s", "skipped_steps")
_HIGHER_BETTER = {"val_ap50": True, "val_loss": False}


def _num(v) -> Optional[float]:
    if v is None:
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return None if math.isnan(f) else f


def select_epoch(history: List[Dict[str, Any]], select_by: str) -> Tuple[Optional[int], Optional[float]]:
    """(epoch, value) that ``select_by`` picks from the history rows; (None, None) for an empty history.

    ``last``: the last row (value: its validation loss, if any). ``val_loss`` / ``val_ap50``: the best row
    among those with that metric (lowest loss / highest AP, the earliest on ties); when no row has it, the
    last row with value None.
    """
    if not history:
        return None, None
    if select_by == "last":
        row = history[-1]
        return int(row["epoch"]), _num(row.get("val_loss"))
    if select_by not in _HIGHER_BETTER:
        raise ValueError(f"select_by: expected one of val_ap50, val_loss, last, got {select_by!r}")
    higher = _HIGHER_BETTER[select_by]
    best = None
    for row in history:
        v = _num(row.get(select_by))
        if v is None:
            continue
        if best is None or (v > best[1] if higher else v < best[1]):
            best = (int(row["epoch"]), v)
    if best is None:
        return int(history[-1]["epoch"]), None
    return best


def rule_warning(select_by: str, eval_freq: int, total_epochs: int) -> Optional[str]:
    """The warning training gives at its start when ``select_by`` cannot be applied because no epoch of the run
    will be validated (``eval_freq`` larger than the epochs); None when the rule can be applied."""
    if select_by not in _HIGHER_BETTER or int(eval_freq) <= int(total_epochs):
        return None
    return (f"train_params.select_by {select_by} cannot be applied: eval_freq {eval_freq} is larger than the "
            f"{total_epochs} epoch(s), so no epoch is validated; the last epoch will be selected "
            f"(set eval_freq <= epochs, or select_by: last)")


def selection_reason(history: List[Dict[str, Any]], select_by: str, eval_freq: int) -> Optional[str]:
    """Why ``selected.yaml`` names the last epoch instead of applying ``select_by`` (no row has the metric);
    None when the rule was applied (or is ``last``)."""
    if select_by not in _HIGHER_BETTER or not history or any(_num(r.get(select_by)) is not None for r in history):
        return None
    done = int(history[-1]["epoch"])
    why = (f"eval_freq {eval_freq} is larger than the {done} epoch(s) trained, so no epoch was validated"
           if int(eval_freq) > done else f"no epoch has {select_by} (no validation ran)")
    return f"select_by {select_by} could not be applied: {why}; the last epoch ({done}) is selected"


def should_stop(history: List[Dict[str, Any]], select_by: str, patience: int) -> bool:
    """True when the last ``patience`` eval epochs (rows with the metric) brought no better value than
    the best before them. Never for ``patience <= 0`` or ``select_by: last``."""
    if patience <= 0 or select_by not in _HIGHER_BETTER:
        return False
    evals = [r for r in history if _num(r.get(select_by)) is not None]
    if len(evals) <= patience:
        return False
    best_ep, _ = select_epoch(evals, select_by)
    after = [r for r in evals if int(r["epoch"]) > best_ep]
    return len(after) >= patience


def write_selected(run_dir: str, record: Dict[str, Any]) -> str:
    path = os.path.join(run_dir, SELECTED_FILE)
    atomic_write_text(path, dump_yaml(record, sort_keys=False))
    return path


def read_selected(run_dir: str) -> Optional[Dict[str, Any]]:
    """``selected.yaml`` of a run folder as a dict, or None when there is none."""
    path = os.path.join(run_dir, SELECTED_FILE)
    if not os.path.isfile(path):
        return None
    from opencood_radar.errors import CheckpointError
    from opencood_radar.utils import safe_yaml

    rec = safe_yaml.load_file(path, error=CheckpointError)  # size / alias-expansion limits
    if not isinstance(rec, dict) or not isinstance(rec.get("epoch"), int):

        raise CheckpointError(f"{path}: expected a mapping with an integer 'epoch', got {rec!r}")
    return rec


def selected_epoch(run_dir: str) -> Optional[int]:
    """The epoch ``selected.yaml`` names when its ``net_epoch<N>.pth`` exists, else None (use the latest)."""
    rec = read_selected(run_dir)
    if rec is None:
        return None
    ep = int(rec["epoch"])
    return ep if os.path.isfile(os.path.join(run_dir, f"net_epoch{ep}.pth")) else None


def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    return str(v)


def write_learning_curves(run_dir: str, history: List[Dict[str, Any]]) -> str:
    """``learning_curves.csv``: one row per epoch, columns :data:`COLUMNS` (empty cell: not measured)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    for row in history:
        w.writerow([_fmt(row.get(c)) for c in COLUMNS])
    path = os.path.join(run_dir, CURVES_CSV)
    atomic_write_text(path, buf.getvalue())
    return path


def read_learning_curves(run_dir: str) -> List[Dict[str, Any]]:
    """The rows of ``learning_curves.csv`` (numbers as float / int, empty cells as None)."""
    path = os.path.join(run_dir, CURVES_CSV)
    rows = []
    with open(path, encoding="utf-8", newline="") as fh:
        for rec in csv.DictReader(fh):
            row: Dict[str, Any] = {}
            for k, v in rec.items():
                if v in ("", None):
                    row[k] = None
                elif k in ("epoch", "skipped_steps"):
                    row[k] = int(float(v))
                else:
                    row[k] = float(v)
            rows.append(row)
    return rows


def plot_learning_curves(run_dir: str, history: Optional[List[Dict[str, Any]]] = None,
                         selected: Optional[int] = None) -> str:
    """``learning_curves.png``: train / validation loss (left axis) and validation AP@0.5 (right axis) per
    epoch, the selected epoch marked. Headless (Agg). ``history`` defaults to ``learning_curves.csv``."""
    from matplotlib.figure import Figure  # a bare Figure renders with Agg: no display, no pyplot state

    rows = read_learning_curves(run_dir) if history is None else history
    fig = Figure(figsize=(6.4, 4.0), dpi=100)
    ax = fig.add_subplot(1, 1, 1)
    ep = [r["epoch"] for r in rows]

    def series(key):
        pts = [(r["epoch"], _num(r.get(key))) for r in rows if _num(r.get(key)) is not None]
        return [p[0] for p in pts], [p[1] for p in pts]

    x, y = series("train_loss")
    ax.plot(x, y, "-", color="tab:blue", label="train loss")
    x, y = series("val_loss")
    if x:
        ax.plot(x, y, "o-", color="tab:orange", label="validation loss")
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss")
    if selected is not None:
        ax.axvline(selected, color="grey", linestyle=":", label=f"selected (epoch {selected})")
    handles, labels = ax.get_legend_handles_labels()
    x, y = series("val_ap50")
    if x:
        ax2 = ax.twinx()
        ax2.plot(x, y, "s--", color="tab:green", label="validation AP@0.5")
        ax2.set_ylabel("AP@0.5")
        ax2.set_ylim(0.0, 1.0)
        h2, l2 = ax2.get_legend_handles_labels()
        handles, labels = handles + h2, labels + l2
    if ep:
        ax.set_xlim(min(ep) - 0.5, max(ep) + 0.5)
    ax.legend(handles, labels, loc="upper right", fontsize=8)
    ax.set_title(os.path.basename(os.path.abspath(run_dir)), fontsize=9)
    fig.tight_layout()
    path = os.path.join(run_dir, CURVES_PNG)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    return path

