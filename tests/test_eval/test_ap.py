import os

import numpy as np
import pytest
import torch
import yaml

from opencood_radar.eval import ap
from opencood_radar.ops.boxes import boxes_to_corners_3d


def box(x, y=0.0, l=4.0, w=2.0, yaw=0.0):
    return [x, y, -1.0, 1.5, w, l, yaw]


def C(*boxes):
    """(N, 8, 3) corners of hwl boxes."""
    if not boxes:
        return np.zeros((0, 8, 3))
    return boxes_to_corners_3d(np.array(boxes, dtype=np.float64))


def run(frames, global_sort=False):
    acc = ap.APAccumulator()
    for det, sc, gt in frames:
        acc.add(det, None if sc is None else np.asarray(sc, dtype=np.float64), gt)
    return acc, acc.results(global_sort_detections=global_sort)


def test_new_result_stat_layout():
    st = ap.new_result_stat()
    assert list(st) == [0.3, 0.5, 0.7]
    assert st[0.5] == {"tp": [], "fp": [], "gt": 0, "score": []}


def test_perfect_detection_is_one():
    g1, g2 = C(box(0), box(10, 3)), C(box(-20, -5, yaw=0.7))
    _, res = run([(g1, [0.9, 0.8], g1), (g2, [0.7], g2)])
    assert res == {"ap_30": pytest.approx(1.0), "ap_50": pytest.approx(1.0), "ap_70": pytest.approx(1.0)}


def test_all_wrong_is_zero():
    _, res = run([(C(box(30), box(50)), [0.9, 0.8], C(box(0))), (C(box(-30)), [0.5], C(box(10)))])
    assert res == {"ap_30": 0.0, "ap_50": 0.0, "ap_70": 0.0}


def test_duplicates_are_false_positives_and_hand_computed_partial_ap():
    # 2 GT; detections: d1 on g1 (0.9), d2 duplicate of g1 (0.8), d3 on g2 (0.7)
    gt = C(box(0), box(20))
    det = C(box(0), box(0.05), box(20))
    acc, res = run([(det, [0.9, 0.8, 0.7], gt)])
    assert acc.result_stat[0.5]["tp"] == [1, 0, 1] and acc.result_stat[0.5]["fp"] == [0, 1, 0]
    assert acc.result_stat[0.5]["gt"] == 2
    # rec = [.5, .5, 1], prec = [1, .5, 2/3] -> AP = .5 * 1 + .5 * 2/3
    assert res["ap_50"] == pytest.approx(0.5 + 0.5 * 2 / 3)
    # a lone duplicate after a full match does not lower AP (recall already reached 1)
    _, res1 = run([(C(box(0), box(0.05)), [0.9, 0.8], C(box(0)))])
    assert res1["ap_50"] == pytest.approx(1.0)


def test_iou_thresholds_separate_tp_and_fp():
    # 4 x 2 box shifted 1 m along its length: IoU = 3 / 5 = 0.6 -> TP at 0.3 and 0.5, FP at 0.7
    _, res = run([(C(box(1.0)), [0.9], C(box(0.0)))])
    assert res == {"ap_30": pytest.approx(1.0), "ap_50": pytest.approx(1.0), "ap_70": 0.0}


def test_empty_frames_and_missed_gt():
    g = C(box(0))
    # perfect frame, frame without detections (None) but 1 GT, empty frame without GT
    acc, res = run([(g, [0.9], g), (None, None, C(box(5))), (C(), [], C())])
    assert acc.result_stat[0.5]["gt"] == 2 and acc.result_stat[0.5]["tp"] == [1]
    assert res["ap_50"] == pytest.approx(0.5)


def test_no_gt_at_all_gives_zero_without_error():
    _, res = run([(C(box(0)), [0.9], C()), (None, None, None)])
    assert res == {"ap_30": 0.0, "ap_50": 0.0, "ap_70": 0.0}
    _, res = run([(None, None, C())])
    assert res["ap_50"] == 0.0


def test_within_frame_order_is_by_score_greedy():
    # the higher-scored but worse det (IoU 0.6) takes the single GT; the better one becomes FP
    st = ap.new_result_stat()
    ap.calculate_tp_fp(C(box(0.0), box(1.0)), np.array([0.2, 0.9]), C(box(0.0)), st, 0.5)
    assert st[0.5]["tp"] == [1, 0] and st[0.5]["fp"] == [0, 1]
    assert st[0.5]["score"] == pytest.approx([0.9, 0.2])


def test_global_sort_differs_on_crafted_case():
    # frame 1: TP at 0.3; frame 2: FP at 0.9, TP at 0.8 (2 GT in all)
    frames = [(C(box(0)), [0.3], C(box(0))), (C(box(50), box(10)), [0.9, 0.8], C(box(10)))]
    _, local = run(frames)
    _, glob = run(frames, global_sort=True)
    # frame order: tp [1, 0, 1] -> AP = .5 + .5 * 2/3; global order: tp [0, 1, 1] -> AP = 2/3
    assert local["ap_50"] == pytest.approx(0.5 + 0.5 * 2 / 3)
    assert glob["ap_50"] == pytest.approx(2 / 3)


def test_voc_ap_hand_values():
    a, mrec, mpre = ap.voc_ap([0.5, 0.5, 1.0], [1.0, 0.5, 2 / 3])
    assert a == pytest.approx(0.5 + 1 / 3)
    assert mrec == [0.0, 0.5, 0.5, 1.0, 1.0] and mpre[0] == pytest.approx(1.0) and mpre[-1] == 0.0
    assert ap.voc_ap([], [])[0] == 0.0


def test_eval_final_results_does_not_mutate_and_writes_yaml(tmp_path):
    acc, _ = run([(C(box(0), box(0.05), box(20)), [0.9, 0.8, 0.7], C(box(0), box(20)))])
    before = {k: dict(v) for k, v in acc.result_stat.items()}
    r1 = ap.eval_final_results(acc.result_stat, save_path=str(tmp_path))
    r2 = ap.eval_final_results(acc.result_stat)
    assert r1 == r2 and acc.result_stat == before
    d = yaml.safe_load(open(os.path.join(tmp_path, "eval.yaml")))
    assert d["ap30"] == pytest.approx(r1["ap_30"]) and d["ap_50"] == pytest.approx(r1["ap_50"])
    assert "mrec_50" in d and "mpre_70" in d
    ap.eval_final_results(acc.result_stat, save_path=str(tmp_path), global_sort_detections=True)
    assert os.path.exists(os.path.join(tmp_path, "eval_global_sort.yaml"))


def test_torch_inputs_and_errors():
    g = torch.as_tensor(C(box(0), box(10)), dtype=torch.float32)
    st = ap.new_result_stat()
    ap.caluclate_tp_fp(g, torch.tensor([0.5, 0.6]), g, st, 0.7)
    assert st[0.7]["tp"] == [1, 1] and st[0.7]["gt"] == 2
    with pytest.raises(ValueError, match="scores"):
        ap.calculate_tp_fp(g, torch.tensor([0.5]), g, st, 0.7)
    with pytest.raises(KeyError, match="0.6"):
        ap.calculate_tp_fp(g, torch.tensor([0.5, 0.6]), g, st, 0.6)


def test_gt_range_restriction():
    gt = C(box(0), box(139.0))  # the second sticks out of x <= 140
    kept = ap.gt_within_range(gt, [-140, -40, -3, 140, 40, 1])
    assert kept.shape == (1, 8, 3)
    acc = ap.APAccumulator(gt_range=[-140, -40, -3, 140, 40, 1])
    acc.add(C(box(0)), np.array([0.9]), gt)
    assert acc.result_stat[0.5]["gt"] == 1 and acc.results()["ap_50"] == pytest.approx(1.0)
