import numpy as np
import pytest
import torch
from shapely.geometry import Polygon

from opencood_radar.ops import boxes as bu


def _shapely_iou(a, b):
    pa, pb = Polygon(a), Polygon(b)
    return pa.intersection(pb).area / pa.union(pb).area


def _random_boxes(rng, n):
    return np.c_[rng.uniform(-3, 3, (n, 2)), np.zeros(n), rng.uniform(1, 2, n), rng.uniform(1, 3, n),
                 rng.uniform(2, 5, n), rng.uniform(-np.pi, np.pi, n)]


def test_bev_corners_match_bottom_face_of_3d_corners():
    rng = np.random.default_rng(1)
    b = _random_boxes(rng, 20)
    np.testing.assert_allclose(bu.boxes_to_corners_bev(b), bu.boxes_to_corners_3d(b)[:, :4, :2], atol=1e-12)
    t = bu.boxes_to_corners_bev(torch.as_tensor(b, dtype=torch.float32))
    assert isinstance(t, torch.Tensor) and t.shape == (20, 4, 2)


def test_iou_pairs_match_shapely_including_degenerate_cases():
    rng = np.random.default_rng(0)
    a, b = _random_boxes(rng, 300), _random_boxes(rng, 300)
    b[:20] = a[:20]                      # identical boxes
    b[20:40, :2] = a[20:40, :2]          # same centre, rotated 90 deg (cross shape)
    b[20:40, 6] = a[20:40, 6] + np.pi / 2
    b[40:60] = a[40:60]                  # nested: same box shrunk
    b[40:60, 3:6] *= 0.5
    b[60:80] = a[60:80]                  # shifted far apart: no overlap
    b[60:80, 0] += 100
    ca, cb = bu.boxes_to_corners_bev(a), bu.boxes_to_corners_bev(b)
    ref = np.array([_shapely_iou(x, y) for x, y in zip(ca, cb)])
    got = bu.bev_iou_pairs(ca, cb)
    np.testing.assert_allclose(got, ref, atol=1e-9)
    np.testing.assert_allclose(got[:20], 1.0, atol=1e-9)
    assert np.all(got[60:80] == 0)


def test_axis_aligned_touching_and_half_overlap():
    # two 2 x 2 squares: shifted by 1 -> IoU = 2 / 6; shifted by 2 -> touching, IoU = 0
    a = np.array([[0, 0, 0, 1, 2, 2, 0.0]])
    b1 = np.array([[1, 0, 0, 1, 2, 2, 0.0]])
    b2 = np.array([[2, 0, 0, 1, 2, 2, 0.0]])
    assert bu.bev_iou_pairs(a, b1)[0] == pytest.approx(1 / 3)
    assert bu.bev_iou_pairs(a, b2)[0] == pytest.approx(0.0, abs=1e-12)


def test_iou_matrix_matches_pairwise_and_accepts_corners_and_torch():
    rng = np.random.default_rng(2)
    a, b = _random_boxes(rng, 15), _random_boxes(rng, 9)
    m = bu.bev_iou_matrix(a, b)
    ca, cb = bu.boxes_to_corners_bev(a), bu.boxes_to_corners_bev(b)
    ref = np.array([[_shapely_iou(x, y) for y in cb] for x in ca])
    np.testing.assert_allclose(m, ref, atol=1e-9)
    m3 = bu.bev_iou_matrix(bu.boxes_to_corners_3d(a), bu.boxes_to_corners_3d(b))
    np.testing.assert_allclose(m3, ref, atol=1e-9)
    mt = bu.bev_iou_matrix(torch.as_tensor(a), torch.as_tensor(b))
    assert isinstance(mt, torch.Tensor) and mt.shape == (15, 9)
    assert bu.bev_iou_matrix(a, np.zeros((0, 7))).shape == (15, 0)


def test_rotated_nms_keeps_best_of_overlapping_and_disjoint_boxes():
    boxes = np.array([
        [0.0, 0, 0, 1.5, 1.6, 3.9, 0.0],
        [0.2, 0.1, 0, 1.5, 1.6, 3.9, 0.05],   # overlaps box 0 strongly
        [10.0, 0, 0, 1.5, 1.6, 3.9, 0.0],      # disjoint
        [0.0, 0, 0, 1.5, 1.6, 3.9, np.pi / 2],  # crossing box 0: IoU ~ 0.26
    ])
    scores = np.array([0.5, 0.9, 0.3, 0.4])
    keep = bu.rotated_nms(boxes, scores, 0.3)
    assert keep.tolist() == [1, 3, 2]
    keep = bu.rotated_nms(boxes, scores, 0.2)  # now the crossing box is suppressed as well
    assert keep.tolist() == [1, 2]
    kt = bu.rotated_nms(torch.as_tensor(bu.boxes_to_corners_3d(boxes)), torch.as_tensor(scores), 0.3)
    assert isinstance(kt, torch.Tensor) and kt.tolist() == [1, 3, 2]
    assert bu.rotated_nms(np.zeros((0, 7)), np.zeros(0), 0.1).shape == (0,)
    assert bu.rotated_nms(boxes, scores, 0.3, pre_max=2).tolist() == [1]


@pytest.mark.parametrize("eager_pairs_per_box", [10**9, -1])  # all-pairs path and lazy path
def test_rotated_nms_matches_bruteforce_shapely_greedy(monkeypatch, eager_pairs_per_box):
    monkeypatch.setattr(bu, "_NMS_EAGER_PAIRS_PER_BOX", eager_pairs_per_box)
    rng = np.random.default_rng(3)
    boxes = np.c_[rng.uniform(-6, 6, (120, 2)), np.zeros(120), np.full(120, 1.5), rng.uniform(1.5, 2, 120),
                  rng.uniform(3.5, 4.5, 120), rng.uniform(-np.pi, np.pi, 120)]
    scores = rng.uniform(0, 1, 120)
    c = bu.boxes_to_corners_bev(boxes)
    order = np.argsort(-scores)
    keep = []
    for i in order:
        if all(_shapely_iou(c[i], c[k]) <= 0.15 for k in keep):
            keep.append(i)
    assert bu.rotated_nms(boxes, scores, 0.15).tolist() == keep


def test_filters_and_projection():
    boxes = np.array([[0, 0, -1, 1.5, 1.6, 3.9, 0.3], [0, 0, -1, 1.5, 1.6, 8.0, 0.0], [0, 0, 3, 1.5, 1.6, 3.9, 0]])
    c = bu.boxes_to_corners_3d(boxes)
    assert bu.remove_large_pred_bbx(c).tolist() == [True, False, True]
    assert bu.remove_bbx_abnormal_z(c).tolist() == [True, True, False]
    assert bu.mask_corners_within_range(c, [-3, -3, -3, 3, 3, 1]).tolist() == [True, False, True]
    T = np.eye(4)
    T[:3, 3] = [5, 0, 0]
    np.testing.assert_allclose(bu.project_box3d(c, T)[..., 0], c[..., 0] + 5)
    with pytest.raises(ValueError, match="range"):
        bu.mask_corners_within_range(c, [0, 1, 2])
