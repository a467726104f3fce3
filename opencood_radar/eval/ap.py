"""Average precision with the semantics of OpenCOOD's ``opencood/utils/eval_utils.py`` (summarised in docs/host.md).

- :func:`calculate_tp_fp` (OpenCOOD spells it ``caluclate_tp_fp``; both names exist here): per frame,
  detections sorted by score (descending) are matched greedily; a detection is a TP when its best
  BEV IoU (shapely polygons of the boxes' bottom faces, corners 0-3) with a still-unmatched GT box is
  ``>= iou_thresh`` (that GT is then removed), else an FP.
- :func:`calculate_ap`: tp/fp lists concatenated over frames (sorted within frames only, unless
  ``global_sort_detections``), cumulative sums, recall = tp / n_gt, precision = tp / (tp + fp),
  :func:`voc_ap` (VOC2010).
- :func:`eval_final_results` -> ``{'ap_30', 'ap_50', 'ap_70'}``; optionally writes ``eval.yaml``
  (``eval_global_sort.yaml`` with global sorting) with OpenCOOD's keys (``ap30`` too).

Differences from OpenCOOD, none changing a value OpenCOOD computes: the stats are not mutated by
:func:`calculate_ap` (OpenCOOD's in-place cumulative sums corrupt a second call), and ``n_gt == 0``
gives AP 0.0 (OpenCOOD divides by zero when there are detections but no GT).
"""
from __future__ import annotations

import os
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from opencood_radar.utils.safe_yaml import dump_yaml

IOU_THRESHOLDS = (0.3, 0.5, 0.7)
AP_KEYS = ("ap_30", "ap_50", "ap_70")


def new_result_stat(thresholds: Sequence[float] = IOU_THRESHOLDS) -> dict:
    """``{0.3: {'tp': [], 'fp': [], 'gt': 0, 'score': []}, 0.5: ..., 0.7: ...}`` (OpenCOOD's layout)."""
    return {float(t): {"tp": [], "fp": [], "gt": 0, "score": []} for t in thresholds}


def _to_numpy(x) -> Optional[np.ndarray]:
    if x is None:
        return None
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def _polygons(corners: np.ndarray) -> list:
    """(N, 8, 3) corners (or (N, 4, 2+) BEV corners) -> shapely polygons of corners 0-3 (OpenCOOD
    ``common_utils.convert_format``)."""
    from shapely.geometry import Polygon

    c = np.asarray(corners, dtype=np.float64)
    if c.ndim != 3 or c.shape[1] not in (4, 8) or c.shape[2] < 2:
        raise ValueError(f"expected (N, 8, 3) box corners, got shape {tuple(c.shape)}")
    return [Polygon([(float(b[i, 0]), float(b[i, 1])) for i in range(4)]) for b in c]


def compute_iou(box, boxes: list) -> np.ndarray:
    """IoU of one shapely polygon with a list of them, float32 (OpenCOOD ``common_utils.compute_iou``)."""
    return np.array([box.intersection(b).area / box.union(b).area for b in boxes], dtype=np.float32)


def calculate_tp_fp(det_boxes, det_scores, gt_boxes, result_stat: dict, iou_thresh: float) -> None:
    """Add one frame's TP/FP flags, scores and GT count to ``result_stat[iou_thresh]``.

    det_boxes (K, 8, 3) corners or None, det_scores (K,) or None, gt_boxes (G, 8, 3) corners (numpy or
    torch; same frame). Greedy matching in descending score order within this frame.
    """
    if iou_thresh not in result_stat:
        raise KeyError(f"calculate_tp_fp: result_stat has no IoU threshold {iou_thresh!r}; has {sorted(result_stat)}")
    gt_np = _to_numpy(gt_boxes)
    gt_np = np.zeros((0, 8, 3)) if gt_np is None else gt_np.reshape(-1, 8, 3)
    fp: List[int] = []
    tp: List[int] = []
    det_np = _to_numpy(det_boxes)
    if det_np is not None:
        det_np = det_np.reshape(-1, 8, 3)
        sc = _to_numpy(det_scores)
        if sc is None:
            raise ValueError("calculate_tp_fp: det_boxes given without det_scores")
        sc = sc.reshape(-1)
        if sc.shape[0] != det_np.shape[0]:
            raise ValueError(f"calculate_tp_fp: {det_np.shape[0]} boxes but {sc.shape[0]} scores")
        order = np.argsort(-sc)
        sc = sc[order]
        det_polys = _polygons(det_np) if det_np.shape[0] else []
        gt_polys = _polygons(gt_np) if gt_np.shape[0] else []
        for i in range(order.shape[0]):
            poly = det_polys[order[i]]
            ious = compute_iou(poly, gt_polys)
            if len(gt_polys) == 0 or np.max(ious) < iou_thresh:
                fp.append(1)
                tp.append(0)
                continue
            fp.append(0)
            tp.append(1)
            gt_polys.pop(int(np.argmax(ious)))
        result_stat[iou_thresh]["score"] += sc.tolist()
    result_stat[iou_thresh]["fp"] += fp
    result_stat[iou_thresh]["tp"] += tp
    result_stat[iou_thresh]["gt"] += int(gt_np.shape[0])


caluclate_tp_fp = calculate_tp_fp  # OpenCOOD's spelling


def voc_ap(rec: Sequence[float], prec: Sequence[float]) -> Tuple[float, list, list]:
    """VOC2010 AP: pad recall with 0 and 1, precision with 0 and 0, make precision non-increasing
    from the right, sum delta-recall x precision where recall changes. Returns (ap, mrec, mpre)."""
    mrec = [0.0] + [float(r) for r in rec] + [1.0]
    mpre = [0.0] + [float(p) for p in prec] + [0.0]
    for i in range(len(mpre) - 2, -1, -1):
        mpre[i] = max(mpre[i], mpre[i + 1])
    ap = 0.0
    for i in range(1, len(mrec)):
        if mrec[i] != mrec[i - 1]:
            ap += (mrec[i] - mrec[i - 1]) * mpre[i]
    return ap, mrec, mpre


def calculate_ap(result_stat: dict, iou: float, global_sort_detections: bool = False) -> Tuple[float, list, list]:
    """AP at one IoU threshold from accumulated stats (does not modify ``result_stat``)."""
    st = result_stat[iou]
    fp = np.asarray(st["fp"], dtype=np.float64)
    tp = np.asarray(st["tp"], dtype=np.float64)
    if fp.shape != tp.shape:
        raise ValueError(f"calculate_ap: {fp.shape[0]} fp flags but {tp.shape[0]} tp flags at IoU {iou}")
    if global_sort_detections:
        score = np.asarray(st["score"], dtype=np.float64)
        if score.shape != tp.shape:
            raise ValueError(f"calculate_ap: {score.shape[0]} scores but {tp.shape[0]} detections at IoU {iou}")
        idx = np.argsort(-score)
        fp, tp = fp[idx], tp[idx]
    gt_total = st["gt"]
    fp_c, tp_c = np.cumsum(fp), np.cumsum(tp)
    if gt_total == 0:
        return 0.0, [0.0, 1.0], [0.0, 0.0]
    rec = (tp_c / float(gt_total)).tolist()
    prec = (tp_c / np.maximum(fp_c + tp_c, 1e-300)).tolist()
    return voc_ap(rec, prec)


def eval_final_results(result_stat: dict, save_path: Optional[str] = None,
                       global_sort_detections: bool = False) -> Dict[str, float]:
    """``{'ap_30', 'ap_50', 'ap_70'}`` from ``result_stat``; with ``save_path`` also writes
    ``eval.yaml`` (or ``eval_global_sort.yaml``) atomically with OpenCOOD's keys
    (``ap30, ap_50, ap_70, mpre_X, mrec_X``, plus ``ap_30``)."""
    out, dump = {}, {}
    for thr, key in zip(IOU_THRESHOLDS, AP_KEYS):
        if thr not in result_stat:
            raise KeyError(f"eval_final_results: result_stat has no IoU threshold {thr}; has {sorted(result_stat)}")
        ap, mrec, mpre = calculate_ap(result_stat, thr, global_sort_detections)
        out[key] = float(ap)
        tag = key.split("_")[1]
        dump[key] = float(ap)
        dump[f"mpre_{tag}"] = [float(v) for v in mpre]
        dump[f"mrec_{tag}"] = [float(v) for v in mrec]
    dump["ap30"] = out["ap_30"]
    if save_path is not None:
        import yaml

        from opencood_radar.utils.atomic import atomic_write_text

        name = "eval_global_sort.yaml" if global_sort_detections else "eval.yaml"
        atomic_write_text(os.path.join(save_path, name), dump_yaml(dump, sort_keys=False))
    return out


def gt_within_range(gt_corners, limit_range):
    """GT (G, 8, 3) corners restricted to those whose corners all lie, in x-y, inside ``limit_range``
    ([xmin, ymin, zmin, xmax, ymax, zmax]; OpenCOOD ``get_mask_for_boxes_within_range_torch``)."""
    from opencood_radar.ops.boxes import mask_corners_within_range

    if gt_corners is None:
        return None
    return gt_corners[mask_corners_within_range(gt_corners, limit_range)]


class APAccumulator:
    """Accumulate frames and report OpenCOOD AP@0.3/0.5/0.7.

    ``add(det_corners (K, 8, 3) | None, det_scores (K,) | None, gt_corners (G, 8, 3))`` per frame;
    ``results(global_sort_detections=False) -> {'ap_30', 'ap_50', 'ap_70'}``. ``gt_range`` (optional)
    restricts GT boxes like OpenCOOD's ``GT_RANGE`` filter.
    """

    def __init__(self, thresholds: Sequence[float] = IOU_THRESHOLDS, gt_range: Optional[Sequence[float]] = None):
        self.thresholds = tuple(float(t) for t in thresholds)
        self.gt_range = None if gt_range is None else [float(v) for v in gt_range]
        self.result_stat = new_result_stat(self.thresholds)
        self.frames = 0

    def add(self, det_corners, det_scores, gt_corners) -> None:
        if self.gt_range is not None:
            gt_corners = gt_within_range(gt_corners, self.gt_range)
        for t in self.thresholds:
            calculate_tp_fp(det_corners, det_scores, gt_corners, self.result_stat, t)
        self.frames += 1

    def results(self, global_sort_detections: bool = False) -> Dict[str, float]:
        """``{'ap_30', 'ap_50', 'ap_70'}`` (``ap_<100 t>`` for custom thresholds t)."""
        if self.thresholds == IOU_THRESHOLDS:
            return eval_final_results(self.result_stat, global_sort_detections=global_sort_detections)
        return {
            f"ap_{int(round(t * 100))}": float(calculate_ap(self.result_stat, t, global_sort_detections)[0])
            for t in self.thresholds
        }
