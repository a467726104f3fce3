"""The evaluation loop of the paper's protocol (§4): inference over a split frame by frame, OpenCOOD's TP/FP
matching at IoU 0.3 / 0.5 / 0.7, per scenario and per range band, and the S / D / C splits
(:mod:`opencood_radar.eval.splits`); the validation AP@0.5 the trainer is given.
"""
from __future__ import annotations

import copy
import tempfile
import warnings
from typing import Any, Dict, List, Optional, Sequence

import numpy as np
import torch

from opencood_radar.eval import ap
from opencood_radar.eval.latency import ForwardTimer
from opencood_radar.eval.metrics import (IOU_THRESHOLDS, _extend, _select_band, band_label, final_aps,
                                         merge_result_stats, range_bands)
from opencood_radar.eval.splits import frame_scenario, frame_timestamp, make_density_views, single_density
from opencood_radar.registry import build_dataset
from opencood_radar.training.data import make_loader, read_frames
from opencood_radar.training.ddp import to_device


def build_eval_dataset(hypes: dict, split_dir: str):
    """The fusion dataset in test mode over ``split_dir`` (OpenCOOD: ``validate_dir`` with ``train=False``)."""
    h = copy.deepcopy(hypes)
    h["validate_dir"] = split_dir
    h["test_dir"] = split_dir
    return build_dataset(h, visualize=False, train=False)


def _post_process(dataset, batch, out):
    """(pred corners, scores, GT corners): the dataset's ``post_process`` returns either OpenCOOD's
    ``(pred, score, gt)`` or ``(pred, score)``, the GT then coming from ``post_processor.generate_gt_bbx``."""
    res = dataset.post_process(batch, {"ego": out})
    if not isinstance(res, (tuple, list)) or len(res) not in (2, 3):
        raise TypeError(f"{type(dataset).__name__}.post_process: expected (pred, score[, gt]), got {type(res).__name__}")
    if len(res) == 3 and res[2] is not None:
        return res[0], res[1], res[2]
    return res[0], res[1], dataset.post_processor.generate_gt_bbx(batch)


@torch.no_grad()
def run_inference(model: torch.nn.Module, hypes: dict, split_dir: str, device="cpu", progress: bool = True,
                  max_frames: Optional[int] = None, desc: str = "inference", timer: Optional[ForwardTimer] = None,
                  amp: bool = False, range_edges: Optional[Sequence[float]] = None,
                  skip_bad_frames: bool = False, frame_sink=None) -> Dict[str, Any]:
    """Run ``model`` over ``split_dir`` frame by frame (batch size 1, ``collate_batch_test``).

    Per frame: ``output = {'ego': model(batch['ego'])}``, ``dataset.post_process(batch, output)`` ->
    pred corners (K, 8, 3), scores (K,) and GT corners (see :func:`_post_process`),
    and ``calculate_tp_fp`` at IoU 0.3 / 0.5 / 0.7. Returns ``{result_stat, comm_rates, frames,
    scenario_stats, range_stats, resample_unit}``; forward times go into ``timer``.

    ``scenario_stats[scenario] = result_stat`` of that scenario's frames (the same records as ``result_stat``,
    split by scenario; the unit of the bootstrap). When the dataset does not name scenarios each frame is its
    own unit (``resample_unit: frame``). ``range_stats[band][scenario]``: the same with detections and GT
    both restricted to the band of BEV centre range (``range_edges``, default 0/30/50/100 m) and matched
    within it. ``frame_sink`` (e.g. :class:`~opencood_radar.eval.predictions.PredictionWriter`) is called once per
    frame with ``{index, scenario, timestamp, pred_corners, pred_scores, gt_corners}``.
    """
    from tqdm import tqdm

    device = torch.device(device)
    bands = range_bands(range_edges)
    dataset = build_eval_dataset(hypes, split_dir)
    loader = make_loader(dataset, 1, train=False, collate="test")
    stat = ap.new_result_stat()
    scen_stats: Dict[str, dict] = {}
    range_stats: Dict[str, Dict[str, dict]] = {band_label(b): {} for b in bands}
    unit = "scenario"
    comm: List[float] = []
    timer = timer if timer is not None else ForwardTimer()
    model.eval()
    n = len(loader) if max_frames is None else min(len(loader), max_frames)
    bad: List[dict] = []
    no_gt = 0  # frames without a ground-truth box (warned once for the split, with the count)
    if skip_bad_frames:  # read in this process, frame by frame: a corrupt frame is listed and left out
        frames_iter = read_frames(dataset, limit=n, skip_bad_frames=True, bad_frames=bad)
    else:
        frames_iter = enumerate(loader)
    for i, batch in tqdm(frames_iter, total=n, desc=desc, disable=not progress, leave=False):
        if i >= n:
            break
        sid = frame_scenario(dataset, i)
        if sid is None:
            unit, sid = "frame", f"frame{i:06d}"
        batch = to_device(batch, device)
        with timer.measure(device):
            with torch.autocast(device_type="cuda", dtype=torch.float16, enabled=bool(amp)):
                out = model(batch["ego"])
        pred_box, pred_score, gt_box = _post_process(dataset, batch, out)
        no_gt += int(gt_box is None or len(gt_box) == 0)
        if frame_sink is not None:
            frame_sink({"index": i, "scenario": frame_scenario(dataset, i), "timestamp": frame_timestamp(dataset, i),
                        "pred_corners": pred_box, "pred_scores": pred_score, "gt_corners": gt_box})
        fs = ap.new_result_stat()
        for thr in IOU_THRESHOLDS:
            ap.calculate_tp_fp(pred_box, pred_score, gt_box, fs, thr)
        _extend(stat, fs)
        _extend(scen_stats.setdefault(sid, ap.new_result_stat()), fs)
        for b in bands:
            pb, ps = _select_band(pred_box, pred_score, b)
            gb, _ = _select_band(gt_box, None, b)
            bs = ap.new_result_stat()
            for thr in IOU_THRESHOLDS:
                ap.calculate_tp_fp(pb, ps, gb, bs, thr)
            _extend(range_stats[band_label(b)].setdefault(sid, ap.new_result_stat()), bs)
        cr = out.get("comm_rate") if isinstance(out, dict) else None
        if cr is not None:
            comm.append(float(cr.detach().float().mean().item()) if torch.is_tensor(cr) else float(cr))
    if no_gt:
        warnings.warn(f"{split_dir}: {no_gt} of {n - len(bad)} evaluated frame(s) have no ground-truth box "
                      "(AP there has nothing to find; check the frame yamls' vehicles and classes)", stacklevel=2)
    return {"result_stat": stat, "comm_rates": comm, "frames": n - len(bad), "scenario_stats": scen_stats,
            "range_stats": range_stats, "resample_unit": unit, "bad_frames": bad}


def _tagged(sink, tag: str):
    return None if sink is None else (lambda rec: sink(dict(rec, split=tag)))


def _union(*dicts: dict) -> dict:
    out: dict = {}
    for d in dicts:
        out.update(d)
    return out


def evaluate_split(model: torch.nn.Module, hypes: dict, split_dir: str, device="cpu", progress: bool = True,
                   global_sort: bool = False, max_frames: Optional[int] = None, amp: bool = False,
                   range_edges: Optional[Sequence[float]] = None, split_map=None,
                   skip_bad_frames: bool = False, frame_sink=None) -> Dict[str, Any]:
    """Evaluate one split folder: S, D and C when both densities exist, else C (and S or D if uniform).

    Returns ``{"splits": {tag: {ap_30, ap_50, ap_70, frames}}, "comm_rate", "latency_ms", "frames",
    "result_stats": {tag: result_stat}, "scenario_stats": {tag: {scenario: result_stat}},
    "range_stats": {tag: {band: {scenario: result_stat}}}, "forward_ms": [...], "resample_unit",
    "global_sort"}`` (the raw stats let callers pool several sets and bootstrap; see :func:`eval_record`).
    ``reference_lidar`` (the clean targets of a denoising model's training) is not read: detection needs none.
    ``frame_sink`` gets every frame's detections (:func:`run_inference`) with its split tag ``split`` (S / D, or C).
    """
    if "reference_lidar" in hypes:
        hypes = {k: v for k, v in hypes.items() if k != "reference_lidar"}
    timer = ForwardTimer()
    with tempfile.TemporaryDirectory(prefix="ocr_views_") as tmp:
        views = make_density_views(split_dir, tmp, split_map)
        runs: Dict[str, Dict[str, Any]] = {}
        if views:
            for tag in ("S", "D"):
                runs[tag] = run_inference(model, hypes, views[tag], device, progress, max_frames,
                                          desc=f"inference {tag}", timer=timer, amp=amp, range_edges=range_edges,
                                          skip_bad_frames=skip_bad_frames, frame_sink=_tagged(frame_sink, tag))
        else:
            runs["C"] = run_inference(model, hypes, split_dir, device, progress, max_frames, timer=timer, amp=amp,
                                      range_edges=range_edges, skip_bad_frames=skip_bad_frames,
                                      frame_sink=_tagged(frame_sink, "C"))
    stats = {tag: r["result_stat"] for tag, r in runs.items()}
    scen = {tag: r["scenario_stats"] for tag, r in runs.items()}
    rng = {tag: r["range_stats"] for tag, r in runs.items()}
    if views:
        stats["C"] = merge_result_stats(stats["S"], stats["D"])
        scen["C"] = _union(scen["S"], scen["D"])
        rng["C"] = {b: _union(rng["S"][b], rng["D"][b]) for b in rng["S"]}
    else:
        tag = single_density(split_dir, split_map)
        if tag:
            stats[tag], scen[tag], rng[tag] = stats["C"], scen["C"], rng["C"]
    frames = {tag: r["frames"] for tag, r in runs.items()}
    if views:
        frames["C"] = frames["S"] + frames["D"]
    elif len(stats) > 1:
        frames.update({t: frames["C"] for t in stats})
    comm = [c for r in runs.values() for c in r["comm_rates"]]
    splits = {}
    for tag in ("S", "D", "C"):
        if tag in stats:
            splits[tag] = dict(final_aps(stats[tag], global_sort), frames=int(frames[tag]))
    return {
        "splits": splits,
        "comm_rate": float(np.mean(comm)) if comm else 0.0,
        "latency_ms": timer.mean_ms,
        "frames": int(frames["C"]),
        "result_stats": stats,
        "scenario_stats": scen,
        "range_stats": rng,
        "forward_ms": list(timer.times_ms),
        "resample_unit": "frame" if any(r["resample_unit"] == "frame" for r in runs.values()) else "scenario",
        "global_sort": bool(global_sort),
        "bad_frames": [b for r in runs.values() for b in r.get("bad_frames", [])],
    }


def validation_ap50(model, hypes: dict, split_dir: str, device, amp: bool = False) -> float:
    """AP@0.5 (OpenCOOD's computation, combined split) of ``model`` on ``split_dir``: the ``val_ap`` callable that
    ``opencood-radar train`` hands to :func:`opencood_radar.training.loop.train` (``select_by: val_ap50``)."""
    was_training = model.training
    res = run_inference(model, hypes, split_dir, device, progress=False, amp=amp)
    model.train(was_training)
    return float(final_aps(res["result_stat"])["ap_50"])
