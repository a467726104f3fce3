import numpy as np
import pytest
import torch

from opencood_radar.errors import PostprocessConfigError
from opencood_radar.ops.box_coding import decode_boxes, encode_boxes
from opencood_radar.postprocess import VoxelPostprocessor
from opencood_radar.registry import POSTPROCESSORS, RegistryError, build_postprocessor
from opencood_radar.ops import boxes as bu


def test_registered_and_built_by_name(params):
    assert POSTPROCESSORS.get("VoxelPostprocessor") is VoxelPostprocessor
    assert isinstance(build_postprocessor(params, False), VoxelPostprocessor)
    params["core_method"] = "VoxelPostProcessr"
    with pytest.raises(RegistryError, match="VoxelPostprocessor"):
        build_postprocessor(params, False)


def test_config_errors_name_the_key(params):
    params["anchor_args"]["lenght"] = 4.0
    with pytest.raises(PostprocessConfigError, match="anchor_args.*lenght"):
        VoxelPostprocessor(params, True)
    del params["anchor_args"]["lenght"]
    params["anchor_args"]["num"] = 3
    with pytest.raises(PostprocessConfigError, match="anchor_args.num"):
        VoxelPostprocessor(params, True)
    params["anchor_args"]["num"] = 2
    del params["target_args"]["pos_threshold"]
    with pytest.raises(PostprocessConfigError, match="target_args.pos_threshold"):
        VoxelPostprocessor(params, True)


def test_grid_size_from_voxel_size_opencood_style(params):
    # OpenCOOD's parser passes W = nx (voxel grid) and vw; we divide by feature_stride
    params["anchor_args"].update({"W": 100, "H": 40, "vw": 0.4, "vh": 0.4, "vd": 4})
    pp = VoxelPostprocessor(params, True)
    assert (pp.H, pp.W) == (20, 50)
    params["anchor_args"]["W"] = 77
    with pytest.raises(PostprocessConfigError, match="anchor_args.W"):
        VoxelPostprocessor(params, True)


def test_anchor_shape_and_positions(pp):
    a = pp.generate_anchor_box()
    assert a.shape == (20, 50, 2, 7) and a.dtype == np.float32
    # cell size 0.8 m: first centre at range min + 0.4, last at range max - 0.4; x along W, y along H
    np.testing.assert_allclose(a[0, 0, 0, :2], [-19.6, -7.6], atol=1e-5)
    np.testing.assert_allclose(a[-1, -1, 1, :2], [19.6, 7.6], atol=1e-5)
    np.testing.assert_allclose(a[3, 7, 0, 0] - a[3, 6, 0, 0], 0.8, atol=1e-5)
    np.testing.assert_allclose(a[4, 7, 0, 1] - a[3, 7, 0, 1], 0.8, atol=1e-5)
    np.testing.assert_allclose(a[..., 2], -1.0)
    np.testing.assert_allclose(a[0, 0, :, 3:], [[1.56, 1.6, 3.9, 0.0], [1.56, 1.6, 3.9, np.pi / 2]], atol=1e-6)


def test_label_gt_on_anchor_is_positive_far_anchors_negative(pp):
    a = pp.generate_anchor_box()
    gt = np.zeros((pp.max_num, 7))
    gt[0] = a[10, 25, 0]            # exactly anchor (h=10, w=25, yaw 0)
    gt[1] = a[3, 5, 1]              # exactly anchor (3, 5, yaw 90)
    gt[1, 0] += 0.1                 # small offset: still the best anchor
    mask = np.zeros(pp.max_num)
    mask[:2] = 1
    lab = pp.generate_label(gt_box_center=gt, anchors=a, mask=mask)
    pos, neg, tg = lab["pos_equal_one"], lab["neg_equal_one"], lab["targets"]
    assert pos.shape == (20, 50, 2) and neg.shape == (20, 50, 2) and tg.shape == (20, 50, 14)
    assert pos[10, 25, 0] == 1 and neg[10, 25, 0] == 0
    assert pos[3, 5, 1] == 1
    np.testing.assert_allclose(tg[10, 25, 0:7], 0.0, atol=1e-6)
    np.testing.assert_allclose(tg[3, 5, 7], 0.1 / np.hypot(3.9, 1.6), atol=1e-6)
    # the crossing anchor at the same place (IoU ~ 0.26 < 0.45) is negative; far anchors are negative
    assert pos[10, 25, 1] == 0 and neg[10, 25, 1] == 1
    assert neg[0, 49].all() and neg[19, 0].all()
    assert not np.any((pos == 1) & (neg == 1))
    # padding rows (mask 0) are ignored: no positive far away from the two boxes
    assert pos.sum() == pos[8:13, 22:29].sum() + pos[1:6, 2:9].sum()


def test_label_matches_bruteforce_rotated_iou(pp):
    rng = np.random.default_rng(0)
    a = pp.generate_anchor_box()
    n = 6
    gt = np.zeros((pp.max_num, 7))
    gt[:n] = np.c_[rng.uniform(-18, 18, n), rng.uniform(-7, 7, n), np.full(n, -1.0), rng.uniform(1.4, 1.7, n),
                   rng.uniform(1.6, 2.0, n), rng.uniform(3.8, 4.6, n), rng.uniform(-np.pi, np.pi, n)]
    gt[n] = [3.3, -2.1, -1.0, 1.7, 0.6, 0.7, 0.4]   # pedestrian-sized: every IoU < neg_threshold
    gt[n + 1] = [-6.0, 5.0, -1.0, 3.0, 2.5, 11.0, 0.1]  # bus-sized: IoU bounded by area ratio < 0.45
    n += 2
    mask = np.zeros(pp.max_num)
    mask[:n] = 1
    lab = pp.generate_label(gt, a, mask)
    iou = bu.bev_iou_matrix(a.reshape(-1, 7), gt[:n])  # exact, all pairs
    want_pos = iou.max(1) > 0.6
    want_pos[iou.argmax(0)] = True
    want_neg = (iou.max(1) < 0.45) & ~want_pos
    np.testing.assert_array_equal(lab["pos_equal_one"].reshape(-1) == 1, want_pos)
    np.testing.assert_array_equal(lab["neg_equal_one"].reshape(-1) == 1, want_neg)


def test_label_without_gt(pp):
    a = pp.generate_anchor_box()
    lab = pp.generate_label(np.zeros((pp.max_num, 7)), a, np.zeros(pp.max_num))
    assert lab["pos_equal_one"].sum() == 0 and lab["neg_equal_one"].all() and not lab["targets"].any()


def test_encode_decode_round_trip(pp):
    rng = np.random.default_rng(4)
    an = pp.generate_anchor_box().reshape(-1, 7)[rng.choice(2000, 50)]
    gt = an + np.c_[rng.normal(0, 1, (50, 3)), np.zeros((50, 3)), rng.normal(0, 0.5, 50)]
    gt[:, 3:6] = an[:, 3:6] * rng.uniform(0.7, 1.4, (50, 3))
    d = encode_boxes(gt, an)
    back = decode_boxes(torch.as_tensor(d), torch.as_tensor(an, dtype=torch.float64))
    np.testing.assert_allclose(back.numpy(), gt, atol=1e-5)


def test_targets_decode_to_gt_through_delta_to_boxes3d(pp):
    a = pp.generate_anchor_box()
    gt = np.zeros((pp.max_num, 7))
    gt[0] = [2.3, 1.1, -0.8, 1.5, 1.8, 4.2, 0.2]
    mask = np.zeros(pp.max_num)
    mask[0] = 1
    lab = pp.collate_batch([pp.generate_label(gt, a, mask)] * 2)
    assert lab["pos_equal_one"].shape == (2, 20, 50, 2) and lab["targets"].shape == (2, 20, 50, 14)
    rm = lab["targets"].permute(0, 3, 1, 2)  # (B, 7A, H, W), the model's layout
    boxes = pp.delta_to_boxes3d(rm, torch.as_tensor(a))
    assert boxes.shape == (2, 20 * 50 * 2, 7)
    idx = torch.nonzero(lab["pos_equal_one"][0].reshape(-1)).reshape(-1)
    assert idx.numel() >= 1
    np.testing.assert_allclose(boxes[1, idx].numpy(), np.repeat(gt[:1], idx.numel(), 0), atol=1e-4)


def _synthetic_output(pp, boxes, logit_hi=4.0):
    """psm/rm that make exactly the best anchor of each box fire with the right deltas."""
    a = pp.generate_anchor_box()
    gt = np.zeros((pp.max_num, 7))
    gt[: len(boxes)] = boxes
    mask = np.zeros(pp.max_num)
    mask[: len(boxes)] = 1
    lab = pp.generate_label(gt, a, mask)
    psm = np.where(lab["pos_equal_one"] > 0, logit_hi, -6.0)  # H, W, A
    psm = torch.as_tensor(psm, dtype=torch.float32).permute(2, 0, 1)[None]
    rm = torch.as_tensor(lab["targets"]).permute(2, 0, 1)[None]
    data = {"ego": {"anchor_box": torch.as_tensor(a), "transformation_matrix": torch.eye(4)}}
    return data, {"ego": {"psm": psm, "rm": rm}}


def test_post_process_reconstructs_known_boxes(pp):
    boxes = np.array([[2.3, 1.1, -0.8, 1.5, 1.8, 4.2, 0.2], [-10.0, 4.0, -1.0, 1.5, 1.7, 4.0, 1.4]])
    data, out = _synthetic_output(pp, boxes)
    corners, scores = pp.post_process(data, out)
    assert corners.shape == (2, 8, 3) and scores.shape == (2,)
    np.testing.assert_allclose(scores.numpy(), 1 / (1 + np.exp(-4.0)), atol=1e-6)
    want = bu.boxes_to_corners_3d(boxes)
    got = corners.numpy()
    # NMS merges the duplicates of one box (several positive anchors) to one each
    for w in want:
        d = np.abs(got - w[None]).max(axis=(1, 2))
        assert d.min() < 1e-3


def test_post_process_filters_out_of_range_and_returns_empty(pp):
    data, out = _synthetic_output(pp, np.array([[19.0, 0.0, -1.0, 1.5, 1.6, 3.9, 0.0]]))
    corners, scores = pp.post_process(data, out)  # corners cross x = 20: dropped by the range filter
    assert corners.shape == (0, 8, 3) and scores.shape == (0,)
    out["ego"]["psm"][:] = -10.0
    corners, scores = pp.post_process(data, out)
    assert corners.shape == (0, 8, 3) and scores.shape == (0,)


def test_post_process_batch_and_transformation(pp):
    b1 = np.array([[2.3, 1.1, -0.8, 1.5, 1.8, 4.2, 0.2]])
    b2 = np.array([[-5.0, -3.0, -1.0, 1.5, 1.7, 4.0, -0.5]])
    d1, o1 = _synthetic_output(pp, b1)
    _, o2 = _synthetic_output(pp, b2)
    out = {"ego": {k: torch.cat([o1["ego"][k], o2["ego"][k]]) for k in ("psm", "rm")}}
    T = torch.eye(4)
    T[0, 3] = 1.0
    data = {"ego": {"anchor_box": d1["ego"]["anchor_box"], "transformation_matrix": T}}
    corners, scores = pp.post_process(data, out)
    assert isinstance(corners, list) and len(corners) == 2 and all(c.shape[0] == 1 for c in corners)
    np.testing.assert_allclose(corners[0][0].numpy(), bu.boxes_to_corners_3d(b1)[0] + [1, 0, 0], atol=1e-3)
    np.testing.assert_allclose(corners[1][0].numpy(), bu.boxes_to_corners_3d(b2)[0] + [1, 0, 0], atol=1e-3)


def test_generate_gt_bbx(pp):
    centre = torch.zeros((1, pp.max_num, 7))
    centre[0, 0] = torch.tensor([2.0, 1.0, -1.0, 1.5, 1.6, 3.9, 0.3])
    centre[0, 1] = torch.tensor([19.5, 0.0, -1.0, 1.5, 1.6, 3.9, 0.0])  # sticks out of the range
    mask = torch.zeros((1, pp.max_num))
    mask[0, :2] = 1
    data = {"ego": {"object_bbx_center": centre, "object_bbx_mask": mask, "object_ids": [[7, 9]],
                    "transformation_matrix": torch.eye(4)}}
    g = pp.generate_gt_bbx(data)
    assert g.shape == (1, 8, 3)
    np.testing.assert_allclose(g[0].numpy(), bu.boxes_to_corners_3d(centre[0, :1].numpy())[0], atol=1e-5)


def test_lwh_order_round_trip(params):
    params["order"] = "lwh"
    pp = VoxelPostprocessor(params, True)
    a = pp.generate_anchor_box()
    np.testing.assert_allclose(a[0, 0, 0, 3:6], [3.9, 1.6, 1.56], atol=1e-6)
    gt = np.zeros((pp.max_num, 7))
    gt[0] = [2.3, 1.1, -0.8, 4.2, 1.8, 1.5, 0.2]
    mask = np.zeros(pp.max_num)
    mask[0] = 1
    lab = pp.collate_batch([pp.generate_label(gt, a, mask)])
    boxes = pp.delta_to_boxes3d(lab["targets"].permute(0, 3, 1, 2), torch.as_tensor(a))[0]
    idx = torch.nonzero(lab["pos_equal_one"][0].reshape(-1)).reshape(-1)
    np.testing.assert_allclose(boxes[idx].numpy(), np.repeat(gt[:1], idx.numel(), 0), atol=1e-4)


def test_shape_mismatch_errors(pp):
    a = torch.as_tensor(pp.generate_anchor_box())
    with pytest.raises(ValueError, match="anchor"):
        pp.delta_to_boxes3d(torch.zeros(1, 7, 20, 50), a)
    data = {"ego": {"anchor_box": a, "transformation_matrix": torch.eye(4)}}
    with pytest.raises(ValueError, match="anchor_box"):
        pp.post_process(data, {"ego": {"psm": torch.zeros(1, 2, 10, 50), "rm": torch.zeros(1, 14, 10, 50)}})
    with pytest.raises(KeyError, match="rm"):
        pp.post_process(data, {"ego": {"psm": torch.zeros(1, 2, 20, 50)}})
    with pytest.raises(ValueError, match="mask"):
        pp.generate_label(np.zeros((3, 7)), a.numpy(), np.zeros(2))


def test_standup_iou_mode_uses_opencood_plus_one_convention(params):
    from opencood_radar.ops.anchor_iou import pairwise_standup_iou_plus1 as _pairwise_standup_iou_plus1

    # sides are max - min + 1: [0,0,1,1] vs [1.5,0,2.5,1] -> inter 0.5 * 2 = 1, areas 4 + 4 -> 1/7
    got = _pairwise_standup_iou_plus1(np.array([[0, 0, 1, 1.0]]), np.array([[1.5, 0, 2.5, 1.0]]))
    assert got[0] == pytest.approx(1 / 7, rel=1e-6)
    assert _pairwise_standup_iou_plus1(np.array([[0, 0, 1, 1.0]]), np.array([[2.5, 0, 3.5, 1.0]]))[0] == 0.0
    params["target_args"]["iou_mode"] = "standup"
    pp = VoxelPostprocessor(params, True)
    a = pp.generate_anchor_box()
    gt = np.zeros((pp.max_num, 7))
    gt[0] = a[10, 25, 0]
    mask = np.zeros(pp.max_num)
    mask[0] = 1
    lab = pp.generate_label(gt, a, mask)
    assert lab["pos_equal_one"][10, 25, 0] == 1
    # brute force over all anchors with the same convention
    sa = bu.corners_to_standup_bev(bu.boxes_to_corners_bev(a.reshape(-1, 7)))
    sg = bu.corners_to_standup_bev(bu.boxes_to_corners_bev(gt[:1]))
    iou = _pairwise_standup_iou_plus1(sa, np.repeat(sg, sa.shape[0], 0))
    want_pos = iou > 0.6
    want_pos[np.argmax(iou)] = True
    np.testing.assert_array_equal(lab["pos_equal_one"].reshape(-1) == 1, want_pos)
    np.testing.assert_array_equal(lab["neg_equal_one"].reshape(-1) == 1, (iou < 0.45) & ~want_pos)
    params["target_args"]["iou_mode"] = "bev"
    with pytest.raises(PostprocessConfigError, match="iou_mode"):
        VoxelPostprocessor(params, True)
