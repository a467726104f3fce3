"""Anchor-GT IoU kernels of target assignment: candidate pairs from the standup (axis-aligned) rectangles,
OpenCOOD's "+1" standup IoU, and the exact rotated BEV IoU computed only where it can change a label."""
from __future__ import annotations

import numpy as np

from opencood_radar.ops.boxes import bev_intersection_pairs, polygon_area

TINY_IOU = 1e-12  # stands for "IoU below neg_threshold, not computed" in exact_iou_where_needed


def candidate_pairs(order_x: np.ndarray, sorted_standup: np.ndarray, standup_gt: np.ndarray):
    """(anchor, gt) index pairs whose standup rectangles overlap. Anchors come sorted by ``xmin``
    (``sorted_standup`` = standup[order_x]); each GT scans only the x-window that can overlap it."""
    if sorted_standup.shape[0] == 0 or standup_gt.shape[0] == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    xmin = sorted_standup[:, 0]
    max_w = float(np.max(sorted_standup[:, 2] - sorted_standup[:, 0]))
    ia, ig = [], []
    for j, (gx0, gy0, gx1, gy1) in enumerate(standup_gt):
        lo = np.searchsorted(xmin, gx0 - max_w, side="left")
        hi = np.searchsorted(xmin, gx1, side="left")
        s = sorted_standup[lo:hi]
        hit = (s[:, 2] > gx0) & (s[:, 1] < gy1) & (s[:, 3] > gy0)
        k = order_x[lo:hi][hit]
        ia.append(k)
        ig.append(np.full(k.shape[0], j, dtype=np.int64))
    return np.concatenate(ia), np.concatenate(ig)


def pairwise_standup_iou_plus1(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of (P, 4) x (P, 4) axis-aligned ``[xmin, ymin, xmax, ymax]`` rectangles pair by pair with
    OpenCOOD's ``box_overlaps.bbox_overlaps`` convention: every side length is ``max - min + 1``
    (the pixel convention of Faster R-CNN, applied by OpenCOOD to metres), in float32 like OpenCOOD so
    that near-ties break the same way."""
    a = np.asarray(a, dtype=np.float32)
    b = np.asarray(b, dtype=np.float32)
    one = np.float32(1.0)
    iw = np.minimum(a[:, 2], b[:, 2]) - np.maximum(a[:, 0], b[:, 0]) + one
    ih = np.minimum(a[:, 3], b[:, 3]) - np.maximum(a[:, 1], b[:, 1]) + one
    ok = (iw > 0) & (ih > 0)
    inter = iw * ih
    ua = (a[:, 2] - a[:, 0] + one) * (a[:, 3] - a[:, 1] + one) + (b[:, 2] - b[:, 0] + one) * (b[:, 3] - b[:, 1] + one) - inter
    return np.where(ok, inter / np.where(ok, ua, one), np.float32(0.0)).astype(np.float64)


def exact_iou_where_needed(ax: dict, cg: np.ndarray, sg: np.ndarray, ia: np.ndarray, ig: np.ndarray,
                            neg_threshold: float) -> np.ndarray:
    """Rotated IoU of candidate (anchor, gt) pairs, exact wherever it can change a label.

    Since the boxes' intersection lies inside their standup rectangles' intersection S,
    ``IoU <= S / (A_a + A_g - S)``. Pairs whose bound is below ``neg_threshold`` cannot make an anchor
    positive or non-negative, so their exact IoU is skipped (they get a tiny positive value) unless
    they may hold the best anchor of their GT, in which case they are computed.
    Returns per-pair IoU where every pair with IoU >= neg_threshold, and every GT's best pair, is exact;
    other pairs hold a value in (0, neg_threshold) or 0 (no overlap).
    """
    if ia.size == 0:
        return np.zeros(0)
    sa = ax["standup"][ia]
    s_g = sg[ig]
    iw = np.minimum(sa[:, 2], s_g[:, 2]) - np.maximum(sa[:, 0], s_g[:, 0])
    ih = np.minimum(sa[:, 3], s_g[:, 3]) - np.maximum(sa[:, 1], s_g[:, 1])
    area_a = ax["area"][ia]
    area_g = polygon_area(cg)[ig]
    S = np.minimum(np.clip(iw, 0, None) * np.clip(ih, 0, None), np.minimum(area_a, area_g))
    bound = S / np.maximum(area_a + area_g - S, 1e-12)
    need = bound >= neg_threshold
    out = np.zeros(ia.shape[0])

    def exact(sel):
        inter = bev_intersection_pairs(ax["corners"][ia[sel]], cg[ig[sel]])
        union = area_a[sel] + area_g[sel] - inter
        out[sel] = np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)

    exact(np.nonzero(need)[0])
    # GTs whose best computed IoU may be beaten by a skipped pair: compute their skipped pairs too
    n_g = cg.shape[0]
    best_done = np.zeros(n_g)
    np.maximum.at(best_done, ig[need], out[need])
    best_skip = np.zeros(n_g)
    np.maximum.at(best_skip, ig[~need], bound[~need])
    redo = (~need) & (best_skip[ig] > 0) & (best_skip[ig] >= best_done[ig])  # >=: ties go to np.argmax's pick
    exact(np.nonzero(redo)[0])
    # the remaining skipped pairs: IoU < neg_threshold; keep only whether they overlap at all
    rest = (~need) & (~redo)
    out[rest] = np.where(S[rest] > 0, TINY_IOU, 0.0)
    return out
