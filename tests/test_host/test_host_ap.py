"""OpenCOOD's eval_utils AP equals opencood_radar.eval.ap on the same detections."""
from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

pytestmark = pytest.mark.host


def _frames(seed=0, n_frames=6):
    """Frames of (det corners, det scores, gt corners): GT boxes, detections jittered around some of them
    (so IoUs spread over the 0.3 / 0.5 / 0.7 thresholds), plus false positives; one frame without detections."""
    from opencood_radar.ops.boxes import boxes_to_corners_3d

    rng = np.random.default_rng(seed)
    out = []
    for f in range(n_frames):
        n_gt = int(rng.integers(1, 6))
        gt = np.stack([rng.uniform(-30, 30, n_gt), rng.uniform(-12, 12, n_gt), np.full(n_gt, -1.0),
                       np.full(n_gt, 1.56), rng.uniform(1.6, 2.0, n_gt), rng.uniform(3.9, 4.8, n_gt),
                       rng.uniform(-np.pi, np.pi, n_gt)], 1)
        keep = rng.random(n_gt) < 0.8
        det = gt[keep].copy()
        det[:, :2] += rng.normal(0, 0.6, (len(det), 2))
        det[:, 6] += rng.normal(0, 0.15, len(det))
        fp = np.stack([rng.uniform(-30, 30, 2), rng.uniform(-12, 12, 2), np.full(2, -1.0), np.full(2, 1.56),
                       np.full(2, 1.6), np.full(2, 3.9), rng.uniform(-np.pi, np.pi, 2)], 1)
        det = np.concatenate([det, fp], 0)
        scores = rng.uniform(0.2, 1.0, len(det))
        dc = torch.from_numpy(boxes_to_corners_3d(det, "hwl")).float()
        gc = torch.from_numpy(boxes_to_corners_3d(gt, "hwl")).float()
        if f == 2:
            out.append((None, None, gc))
        else:
            out.append((dc, torch.from_numpy(scores).float(), gc))
    return out


def test_opencood_ap_equals_ours(host):
    from opencood.utils import eval_utils

    from opencood_radar.eval import ap as our_ap

    frames = _frames()
    oc_stat = {t: {"tp": [], "fp": [], "gt": 0} for t in (0.3, 0.5, 0.7)}
    ours_stat = our_ap.new_result_stat()
    for det, score, gt in frames:
        for t in (0.3, 0.5, 0.7):
            eval_utils.caluclate_tp_fp(det, score, gt, oc_stat, t)
            our_ap.calculate_tp_fp(det, score, gt, ours_stat, t)
    for t in (0.3, 0.5, 0.7):
        assert ours_stat[t]["tp"] == oc_stat[t]["tp"] and ours_stat[t]["fp"] == oc_stat[t]["fp"]
        assert ours_stat[t]["gt"] == oc_stat[t]["gt"]
    aps_oc = {t: eval_utils.calculate_ap(copy.deepcopy(oc_stat), t)[0] for t in (0.3, 0.5, 0.7)}
    aps_ours = {t: our_ap.calculate_ap(ours_stat, t)[0] for t in (0.3, 0.5, 0.7)}
    assert aps_ours == pytest.approx(aps_oc, abs=1e-12)
    # the detections are neither perfect nor useless at every threshold: the comparison is not vacuous
    assert 0.0 < aps_oc[0.7] < aps_oc[0.3] <= 1.0
    assert our_ap.eval_final_results(ours_stat) == pytest.approx(
        {"ap_30": aps_oc[0.3], "ap_50": aps_oc[0.5], "ap_70": aps_oc[0.7]}, abs=1e-12)
