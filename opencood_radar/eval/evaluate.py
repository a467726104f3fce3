"""Evaluating a trained run folder (``opencood-radar inference``): load the chosen checkpoint, apply the overrides,
evaluate the split (:func:`opencood_radar.eval.runner.evaluate_split`), write ``eval.yaml``.

``eval.yaml`` holds OpenCOOD's ``ap_30, ap_50, ap_70`` (combined split), the mean ``comm_rate``, the mean
model-only forward latency ``latency_ms`` and, per split present (S sparse, D dense, C combined), the three APs;
each AP with its 95 % bootstrap interval over scenarios (``ap_XX_ci``) and, under ``ranges``, per band of range;
``checkpoint`` (the epoch loaded and why: ``selected.yaml`` of the run folder, ``--epoch`` or ``--last``) and
``provenance`` (what trained the checkpoint and what evaluated it). With ``split_dir`` the record says
``split: null`` and ``split_dir: <the folder>``; ``save_predictions`` also keeps every frame's detections
(:mod:`opencood_radar.eval.predictions`).
"""
from __future__ import annotations

import os
from typing import Any, Dict, List, Optional, Sequence

from opencood_radar.eval.overrides import apply_data_overrides, apply_wild
from opencood_radar.eval.predictions import PredictionWriter
from opencood_radar.eval.record import eval_record, write_eval_yaml
from opencood_radar.eval.runner import evaluate_split
from opencood_radar.eval.splits import split_folder
from opencood_radar.eval.tables import fmt_ms, fmt_split_aps
from opencood_radar.training.checkpoint import checkpoint_record, choose_epoch, load_trained
from opencood_radar.utils.writable import require_writable_dir, require_writable_file


def evaluate_run(model_dir: str, device, split: str = "test", data_dir: Optional[str] = None,
                 split_dir: Optional[str] = None, epoch: Optional[int] = None, last: bool = False,
                 wild: Optional[Dict[str, Any]] = None, data_overrides: Optional[Dict[str, Any]] = None,
                 global_sort: bool = False, output: Optional[str] = None, max_frames: Optional[int] = None,
                 progress: bool = True, skip_bad_frames: bool = False, save_predictions: Optional[str] = None,
                 bootstrap: int = 1000, bootstrap_seed: int = 0, range_bins: Optional[Sequence[float]] = None,
                 log=print, trust_config_code: bool = False) -> Dict[str, Any]:
    """Evaluate the run folder ``model_dir`` on ``device`` and write ``eval.yaml`` (``output``, default
    ``<model_dir>/eval.yaml``). ``wild`` / ``data_overrides``: parsed ``--wild`` / ``--data`` items
    (:mod:`opencood_radar.eval.overrides`); ``save_predictions``: a folder ("" = ``<model_dir>/predictions``) or
    None. ``trust_config_code``: allow a ``module:`` of the run folder's config to be imported
    (:func:`~opencood_radar.training.checkpoint.check_config_code`). Returns ``{record, output, split_dir}``."""
    out = output or os.path.join(model_dir, "eval.yaml")
    require_writable_file(out, "--output")  # before the work: a finished evaluation is never thrown away
    if save_predictions is not None:
        require_writable_dir(save_predictions or os.path.join(model_dir, "predictions"), "--save_predictions")
    _, how = choose_epoch(model_dir, epoch, last)
    hypes, model, ep = load_trained(model_dir, device, epoch, last, trust_config_code=trust_config_code)
    hypes = apply_wild(hypes, wild or {})
    hypes = apply_data_overrides(hypes, data_overrides or {})
    folder = split_dir or split_folder(hypes, split, data_dir)
    writer = None
    if save_predictions is not None:
        writer = PredictionWriter(save_predictions or os.path.join(model_dir, "predictions"))
    res = evaluate_split(model, hypes, folder, device, progress=progress, global_sort=global_sort,
                         max_frames=max_frames, range_edges=range_bins, skip_bad_frames=skip_bad_frames,
                         frame_sink=writer)
    rec = eval_record(res, bootstrap=bootstrap, bootstrap_seed=bootstrap_seed, split=None if split_dir else split,
                      split_dir=os.path.abspath(folder), epoch=ep, wild=wild or {}, global_sort=bool(global_sort),
                      data_overrides=data_overrides or None, **checkpoint_record(model_dir, ep, how))
    if res.get("bad_frames"):
        rec["bad_frames"] = res["bad_frames"]
        log(f"skipped {len(res['bad_frames'])} unreadable frame(s) (listed in eval.yaml: bad_frames)")
    if writer is not None:
        idx = writer.finish({"model_dir": os.path.abspath(model_dir), "epoch": ep,
                             "split_dir": os.path.abspath(folder), "wild": wild or None,
                             "data_overrides": data_overrides or None, "eval_yaml": os.path.abspath(out)})
        rec["predictions"] = os.path.dirname(idx)
        log(f"saved {len(writer.files)} frame(s) of detections to {os.path.dirname(idx)}")
    write_eval_yaml(out, rec)
    return {"record": rec, "output": out, "split_dir": folder}


def summary_lines(record: Dict[str, Any], output: str) -> List[str]:
    """What ``opencood-radar inference`` prints of an ``eval.yaml`` record: one line per split, then comm / latency."""
    lines = []
    for tag, s in record["splits"].items():
        lines.append(f"{tag}: {fmt_split_aps(s)}  ({s['frames']} frames)")
    lines.append(f"comm_rate {record['comm_rate']:.4f}  latency {fmt_ms(record['latency_ms'])} ms  -> {output}")
    return lines
