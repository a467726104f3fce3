"""The torch post-processing path: NMS and boxes equal to the numpy reference, batched, and AMP-safe decoding."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from opencood_radar.ops import boxes_torch as tg
from opencood_radar.ops.box_coding import decode_boxes
from opencood_radar.postprocess.voxel_postprocessor import NMS_PRE_MAX
from opencood_radar.ops import boxes as bu


def _random_boxes(n, seed, spread=8.0):
    rng = np.random.default_rng(seed)
    return np.c_[rng.uniform(-spread, spread, (n, 2)), np.zeros(n), np.full(n, 1.5), rng.uniform(1.5, 2, n),
                 rng.uniform(3.5, 4.5, n), rng.uniform(-np.pi, np.pi, n)], rng.uniform(0, 1, n)


@pytest.mark.parametrize("seed,n,spread,thresh", [(0, 150, 8.0, 0.01), (0, 150, 8.0, 0.15), (0, 150, 8.0, 0.5),
                                                   (1, 200, 4.0, 0.15), (2, 60, 30.0, 0.15),
                                                   (3, 1100, 20.0, 0.15)])  # > NMS_PRE_MAX candidates
def test_torch_nms_equals_numpy_reference(seed, n, spread, thresh):
    boxes, scores = _random_boxes(n, seed, spread)
    corners = bu.boxes_to_corners_3d(boxes)
    ref = bu.rotated_nms(corners, scores, thresh, pre_max=NMS_PRE_MAX)
    got = tg.rotated_nms(torch.as_tensor(corners), torch.as_tensor(scores), thresh, pre_max=NMS_PRE_MAX)
    assert got.tolist() == ref.tolist()


def test_tied_scores_keep_input_order_like_numpy():
    boxes, _ = _random_boxes(80, 5, 5.0)
    scores = np.round(np.random.default_rng(0).uniform(0, 1, 80), 1)  # many ties
    c = bu.boxes_to_corners_3d(boxes)
    assert tg.rotated_nms(torch.as_tensor(c), torch.as_tensor(scores), 0.1).tolist() == \
        bu.rotated_nms(c, scores, 0.1).tolist()


def test_long_suppression_chain_falls_back_and_stays_exact():
    # a row of boxes each overlapping the next: suppression chain as long as the row
    n = 90
    boxes = np.c_[np.arange(n) * 2.0, np.zeros((n, 2)), np.full(n, 1.5), np.full(n, 1.6), np.full(n, 3.9), np.zeros(n)]
    scores = np.linspace(1.0, 0.1, n)
    c = bu.boxes_to_corners_3d(boxes)
    ref = bu.rotated_nms(c, scores, 0.1).tolist()
    ia, ib = tg.overlap_hits(torch.as_tensor(c)[:, :4, :2], 0.1)
    assert tg.greedy_keep(n, ia, ib, max_rounds=3).nonzero().reshape(-1).tolist() == ref  # sequential fallback
    assert tg.greedy_keep(n, ia, ib, max_rounds=200).nonzero().reshape(-1).tolist() == ref  # fixed point
    assert ref == list(range(0, n, 2))


def test_batched_nms_never_suppresses_across_samples():
    boxes, scores = _random_boxes(200, 7, 6.0)
    c = torch.as_tensor(bu.boxes_to_corners_3d(boxes))
    s = torch.as_tensor(scores)
    # the same boxes twice, as samples 0 and 1, shuffled together
    perm = torch.randperm(400, generator=torch.Generator().manual_seed(0))
    cc, ss = torch.cat([c, c])[perm], torch.cat([s, s])[perm]
    bi = torch.cat([torch.zeros(200, dtype=torch.long), torch.ones(200, dtype=torch.long)])[perm]
    idx, kb = tg.batched_rotated_nms(cc, ss, bi, 0.15, pre_max=NMS_PRE_MAX)
    single = bu.rotated_nms(c.numpy(), scores, 0.15, pre_max=NMS_PRE_MAX).tolist()
    for b in (0, 1):
        kept = idx[kb == b]
        orig = [int((perm[k] - 200 * b).item()) for k in kept]
        assert orig == single
    assert kb.tolist() == sorted(kb.tolist())  # sample-major


def test_pre_max_is_per_sample():
    boxes, scores = _random_boxes(50, 9, 40.0)
    c = torch.as_tensor(bu.boxes_to_corners_3d(boxes))
    s = torch.as_tensor(scores)
    bi = torch.cat([torch.zeros(25, dtype=torch.long), torch.ones(25, dtype=torch.long)])
    idx, kb = tg.batched_rotated_nms(c, s, bi, 0.15, pre_max=3)
    assert (kb == 0).sum() <= 3 and (kb == 1).sum() <= 3 and (kb == 1).sum() >= 1


def test_intersection_equals_numpy():
    a, _ = _random_boxes(300, 11, 3.0)
    b, _ = _random_boxes(300, 12, 3.0)
    ca, cb = bu.boxes_to_corners_bev(a), bu.boxes_to_corners_bev(b)
    ref = bu.bev_intersection_pairs(ca, cb)
    got = tg.bev_intersection_pairs(torch.as_tensor(ca), torch.as_tensor(cb)).numpy()
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
    assert (ref > 0).sum() > 50  # the case exercises real overlaps


def test_corners_equal_numpy():
    boxes, _ = _random_boxes(100, 13)
    ref = bu.boxes_to_corners_3d(boxes)
    np.testing.assert_allclose(tg.boxes_to_corners_3d(torch.as_tensor(boxes)).numpy(), ref, atol=1e-12)
    T = torch.eye(4, dtype=torch.float64)
    T[:3, 3] = torch.tensor([3.0, -2.0, 0.5])
    per_box = T.expand(100, 4, 4)
    np.testing.assert_allclose(tg.project_corners(torch.as_tensor(ref), per_box).numpy(),
                               bu.project_box3d(ref, T.numpy()), atol=1e-12)


def _reference_post_process(pp, data_dict, output_dict):
    """The former numpy path: per sample and CAV decode, numpy corners, numpy filters and NMS."""
    out_c, out_s = [], []
    B = next(iter(output_dict.values()))["psm"].shape[0]
    for b in range(B):
        cs, ss = [], []
        for cav_id, cav in data_dict.items():
            psm, rm = output_dict[cav_id]["psm"].float(), output_dict[cav_id]["rm"].float()
            anchors = torch.as_tensor(cav["anchor_box"])
            prob = torch.sigmoid(psm.permute(0, 2, 3, 1)).reshape(B, -1)[b]
            keep = torch.nonzero(prob > pp.score_threshold).reshape(-1)
            deltas = rm[b].permute(1, 2, 0).reshape(-1, 7)[keep]
            boxes = decode_boxes(deltas, anchors.reshape(-1, 7).float()[keep], pp.order)
            c = torch.as_tensor(bu.boxes_to_corners_3d(boxes.numpy(), pp.order), dtype=torch.float32)
            T = cav.get("transformation_matrix")
            if T is not None:
                Tt = torch.as_tensor(T, dtype=torch.float32)
                c = bu.project_box3d(c, Tt[b] if Tt.dim() == 3 else Tt)
            cs.append(c)
            ss.append(prob[keep])
        c, s = torch.cat(cs), torch.cat(ss)
        k = bu.remove_large_pred_bbx(c) & bu.remove_bbx_abnormal_z(c)
        c, s = c[k], s[k]
        if c.shape[0]:
            idx = bu.rotated_nms(c, s, pp.nms_thresh, pre_max=NMS_PRE_MAX)
            c, s = c[idx], s[idx]
            inside = bu.mask_corners_within_range(c, pp.gt_range)
            c, s = c[inside], s[inside]
        out_c.append(c)
        out_s.append(s)
    return out_c, out_s


def _outputs(pp, B, seed, dtype=torch.float32):
    g = torch.Generator().manual_seed(seed)
    anchors = pp.generate_anchor_box()
    H, W, A, _ = anchors.shape
    psm = torch.randn(B, A, H, W, generator=g) * 2.0 - 1.0
    rm = torch.randn(B, 7 * A, H, W, generator=g) * 0.2
    T = torch.eye(4).repeat(B, 1, 1)
    T[:, 0, 3] = torch.linspace(-1, 1, B)
    data = {"ego": {"anchor_box": anchors, "transformation_matrix": T},
            "cav1": {"anchor_box": anchors, "transformation_matrix": T.clone()}}
    out = {"ego": {"psm": psm.to(dtype), "rm": rm.to(dtype)},
           "cav1": {"psm": (psm + 0.3).to(dtype), "rm": rm.flip(-1).to(dtype)}}
    return data, out


@pytest.mark.parametrize("B", [1, 3])
@pytest.mark.parametrize("nms", ["cpu_numpy", "torch_batched"])
def test_post_process_equals_former_numpy_path(pp, B, nms, monkeypatch):
    if nms == "torch_batched":  # the CUDA path, run on the CPU
        monkeypatch.setattr(pp, "_nms", lambda c, s, b: tg.batched_rotated_nms(c, s, b, pp.nms_thresh, pre_max=NMS_PRE_MAX))
    data, out = _outputs(pp, B, seed=B)
    got_c, got_s = pp.post_process_batch(data, out)
    ref_c, ref_s = _reference_post_process(pp, data, out)
    assert len(got_c) == B
    total = 0
    for gc, gs, rc, rs in zip(got_c, got_s, ref_c, ref_s):
        assert gc.shape == rc.shape and gc.dtype == torch.float32
        torch.testing.assert_close(gc, rc, rtol=0, atol=1e-5)
        torch.testing.assert_close(gs, rs, rtol=0, atol=0)
        total += gc.shape[0]
    assert total > 5  # the case has detections to compare


def test_amp_outputs_decode_in_fp32(pp):
    """bf16 outputs (CPU stand-in for fp16 autocast) give the boxes of the same (rounded) values decoded in
    fp32: the anchors are never cast to the output dtype."""
    data, out16 = _outputs(pp, 1, seed=4, dtype=torch.bfloat16)
    out32 = {k: {kk: vv.float() for kk, vv in v.items()} for k, v in out16.items()}
    c16, s16 = pp.post_process(data, out16)
    c32, s32 = pp.post_process(data, out32)
    assert c16.dtype == torch.float32 and c16.shape[0] > 0
    torch.testing.assert_close(c16, c32, rtol=0, atol=0)
    torch.testing.assert_close(s16, s32, rtol=0, atol=0)
