"""AP as OpenCOOD computes it, on ``result_stat`` records: merging per-frame records of several runs, the final
AP@0.3/0.5/0.7, and the range bands of the AP by range.

AP values are fractions in [0, 1] (as ``eval_final_results`` returns them); tables print percentages.
"""
from __future__ import annotations

import copy
from typing import Dict, List, Optional, Sequence

import numpy as np
import torch

from opencood_radar.eval import ap

IOU_THRESHOLDS = (0.3, 0.5, 0.7)
AP_KEYS = ("ap_30", "ap_50", "ap_70")


def _ap():
    """The :mod:`opencood_radar.eval.ap` module (OpenCOOD's TP/FP matching and AP)."""
    return ap


def merge_result_stats(*stats):
    """Concatenate per-frame records of several ``result_stat``s (lists joined in order, counts added)."""
    if not stats:
        raise ValueError("merge_result_stats: nothing to merge")
    first = stats[0]
    if isinstance(first, dict):
        keys = list(first)
        for s in stats[1:]:
            if not isinstance(s, dict) or list(s) != keys:
                raise ValueError("merge_result_stats: result stats with different layouts")
        return {k: merge_result_stats(*[s[k] for s in stats]) for k in keys}
    if isinstance(first, list):
        out: list = []
        for s in stats:
            out.extend(s)
        return out
    if isinstance(first, (int, float, np.integer, np.floating)):
        return sum(stats)
    raise TypeError(f"merge_result_stats: unexpected leaf {type(first).__name__}")


def final_aps(result_stat, global_sort: bool = False) -> Dict[str, float]:
    """``eval_final_results`` of ``opencood_radar.eval.ap`` -> ``{ap_30, ap_50, ap_70}`` as floats."""
    res = ap.eval_final_results(copy.deepcopy(result_stat), global_sort_detections=global_sort)
    return {k: float(res[k]) for k in AP_KEYS}


DEFAULT_RANGE_EDGES = (0.0, 30.0, 50.0, 100.0)  # m: bands 0-30, 30-50, 50-100


def range_bands(edges: Optional[Sequence[float]] = None) -> List[tuple]:
    """``[(lo, hi), ...]`` from increasing edges (default 0, 30, 50, 100 m); a band holds boxes whose BEV
    centre lies at ``lo <= r < hi`` metres from the ego LiDAR origin."""
    e = [float(v) for v in (DEFAULT_RANGE_EDGES if edges is None else edges)]
    if len(e) < 2 or any(b <= a for a, b in zip(e, e[1:])) or e[0] < 0:
        raise ValueError(f"range bins: expected at least two increasing non-negative edges (m), got {list(e)}")
    return list(zip(e[:-1], e[1:]))


def band_label(band: Sequence[float]) -> str:
    return f"{band[0]:g}-{band[1]:g}"


def _centre_range(corners) -> np.ndarray:
    c = corners.detach().cpu().numpy() if torch.is_tensor(corners) else np.asarray(corners)
    c = c.reshape(-1, 8, 3)
    return np.hypot(c[:, :, 0].mean(1), c[:, :, 1].mean(1))


def _select_band(boxes, scores, band):
    """The boxes (and their scores) whose BEV centre range lies in ``band``; None stays None."""
    if boxes is None:
        return None, None
    r = _centre_range(boxes)
    keep = (r >= band[0]) & (r < band[1])
    b = boxes[torch.from_numpy(keep).to(boxes.device)] if torch.is_tensor(boxes) else np.asarray(boxes)[keep]
    if scores is None:
        return b, None
    s = scores[torch.from_numpy(keep).to(scores.device)] if torch.is_tensor(scores) else np.asarray(scores)[keep]
    return b, s


def _extend(dst: dict, src: dict) -> None:
    """Append the per-frame records of ``src`` to ``dst`` (same OpenCOOD layout)."""
    for t, r in src.items():
        d = dst[t]
        d["tp"] += r["tp"]
        d["fp"] += r["fp"]
        d["score"] += r["score"]
        d["gt"] += r["gt"]
