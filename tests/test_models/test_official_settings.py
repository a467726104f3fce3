"""Our baselines at their authors' settings against the released rules, computed here by hand (issue 29).

* Where2comm (MediaBrain): cells whose Gaussian-smoothed confidence exceeds ``thre`` are sent, in training as in
  inference (no random top-K); with the ResNet backbone every level comes from the unmasked input and only
  level 0 is masked; unsent cells enter the attention as zero features.
* BM2CP: the threshold map is 0 where both modalities saw a cell and 0.5 elsewhere, resized bilinearly to the
  confidence grid; a cell is sent where the confidence exceeds it.
"""
from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from opencood_radar.config import load_hypes
from opencood_radar.config.hypes_files import resolve_hypes_path
from opencood_radar.models.bev import ResNetBEVBackbone
from opencood_radar.models.fusion.where2comm_fusion import Where2commFusion
from opencood_radar.registry import create_model
from opencood_radar.testing.synthetic_batch import make_batch


def smooth_by_hand(conf, k=5, sigma=1.0):
    c = k // 2
    w = torch.tensor([[math.exp(-((x - c) ** 2 + (y - c) ** 2) / (2 * sigma ** 2)) / (2 * math.pi * sigma ** 2)
                       for x in range(k)] for y in range(k)])
    return F.conv2d(conf, w[None, None], padding=c)


def non_ego_share(mask, record_len):
    rows, start = [], 0
    for n in record_len:
        rows += list(range(start + 1, start + n))
        start += n
    return float(mask[rows].sum()) / float(len(rows) * mask.shape[-2] * mask.shape[-1])


@pytest.mark.parametrize("mode", ["eval", "train"])
def test_where2comm_send_share_is_the_threshold_rule_in_training_too(mode):
    torch.manual_seed(0)
    h = load_hypes(resolve_hypes_path("tiny/where2comm_l.yaml"))
    comm = h["model"]["args"]["fusion_args"]["communication"]
    assert not comm.get("train_random_k", False)  # MediaBrain's default: thresholds only
    model = create_model(h)
    model.train() if mode == "train" else model.eval()
    batch = make_batch(h, record_len=(3,), proj_first=True)
    with torch.no_grad():
        probe = model(batch)
        conf = smooth_by_hand(probe["psm_single"].sigmoid().max(dim=1, keepdim=True)[0])
        model.comm_threshold = float(conf[1:].median())  # about half the collaborators' cells pass
        torch.manual_seed(0)
        out = model(batch)
    conf = smooth_by_hand(out["psm_single"].sigmoid().max(dim=1, keepdim=True)[0])
    share = non_ego_share((conf > model.comm_threshold).float(), [3])
    assert 0.2 < share < 0.8
    assert float(out["comm_rate"]) == pytest.approx(share, abs=1e-6)
    print(f"Where2comm ({mode}): send share {float(out['comm_rate']):.4f}, released rule by hand {share:.4f}")


def attention_with_zeros_by_hand(feats):
    """Where2comm's AttenFusion on one sample (L, C, H, W): the ego attends to every agent (zeros included)."""
    L, C, H, W = feats.shape
    x = feats.reshape(L, C, H * W)
    score = (x * x[:1]).sum(1) / math.sqrt(C)  # (L, P)
    a = torch.softmax(score, dim=0)
    return (a[:, None] * x).sum(0).reshape(C, H, W)


def test_where2comm_multiscale_resnet_levels_from_the_unmasked_input():
    torch.manual_seed(0)
    bb = ResNetBEVBackbone(6, [1, 1], [2, 2], [8, 16], [1, 2], [8, 8]).eval()
    fusion = Where2commFusion([0.4, 0.4, 4.0], 1, 16, True, {"mode": "ATTEN"}, {"thre": 0.5},
                              level_channels=[8, 16]).eval()
    x = torch.relu(torch.randn(3, 6, 16, 16))
    psm = torch.randn(3, 2, 8, 8)
    tfm = torch.eye(4).repeat(1, 3, 3, 1, 1)
    with torch.no_grad():
        fused, rate = fusion(x, psm, [3], tfm, backbone=bb)
        levels = bb.forward_levels(x)
        m = (psm.sigmoid().max(dim=1, keepdim=True)[0] > 0.5).float()
        m[0] = 1.0
        by_hand = [attention_with_zeros_by_hand(levels[0] * m)[None], attention_with_zeros_by_hand(levels[1])[None]]
        want = bb.upsample_and_concat(by_hand)
    torch.testing.assert_close(fused, want, rtol=1e-5, atol=1e-5)
    assert float(rate) == pytest.approx(float(m[1:].mean()))
    chained = Where2commFusion([0.4, 0.4, 4.0], 1, 16, True, {"mode": "ATTEN"}, {"thre": 0.5},
                               level_channels=[8, 16], multi_scale_levels="masked_chain",
                               fuse_unsent="skip").eval()
    with torch.no_grad():
        other, _ = chained(x, psm, [3], tfm, backbone=bb)
    assert not torch.allclose(other, want, atol=1e-4)  # our earlier variant is a different model


def test_bm2cp_send_share_is_the_released_threshold_rule():
    torch.manual_seed(0)
    h = load_hypes(resolve_hypes_path("tiny/bm2cp_lc.yaml"))
    model = create_model(h).eval()
    assert model.modality_fusion.adapt_conv is None  # the released fixed threshold map
    batch = make_batch(h, record_len=(3,), proj_first=False, n_pillars=400)
    with torch.no_grad():
        probe = model(batch)["psm_single"].max(dim=1)[0]
        model.pipeline.head.cls_head.bias -= float(probe[1:].median())  # confidences straddle 0.5
        out = model(batch)
    t = out["thres_map"]
    # by hand: 0 where some height slice holds both modalities (modality code 1), 0.5 elsewhere
    assert torch.equal(t, 0.5 * (out["modality_mask"] != 1).to(t.dtype))
    conf = out["psm_single"].sigmoid().max(dim=1, keepdim=True)[0]
    thr = F.interpolate(t, size=conf.shape[-2:], mode="bilinear", align_corners=False)
    share = non_ego_share((conf > thr).float(), [3])
    assert 0.2 < share < 0.9 and float(out["comm_rate"]) == pytest.approx(share, abs=1e-6)
    both = float((t == 0).float().mean())
    print(f"BM2CP: cells seen by both modalities {both:.3f}; send share {float(out['comm_rate']):.4f}, "
          f"released rule by hand {share:.4f}")


def test_bm2cp_collaboration_is_attencomm_by_hand():
    """BM2CP's AttenComm: every level from the unmasked fused map, level 0 times the send mask resized
    bilinearly to level 0's grid, per-level attention over agents (unsent cells as zeros), deblocks, shrink."""
    torch.manual_seed(0)
    h = load_hypes(resolve_hypes_path("tiny/bm2cp_lc.yaml"))
    model = create_model(h).eval()
    pipe = model.pipeline
    C = model.modality_fusion.out_channels
    ny, nx = pipe.padded_hw(40, 80)
    S = torch.relu(torch.randn(3, C, ny, nx))
    thres = 0.5 * (torch.rand(3, 1, ny, nx) > 0.3).float()
    tfm = torch.eye(4).repeat(1, 3, 3, 1, 1)
    with torch.no_grad():
        probe = pipe(S, thres, None, [3], tfm)["psm_single"].max(dim=1)[0]
        pipe.head.cls_head.bias -= float(probe[1:].median())  # confidences straddle 0.5: a partial send mask
        out = pipe(S, thres, None, [3], tfm)
        levels = pipe.backbone.forward_levels(S)
        feats = pipe.backbone.upsample_and_concat(levels)
        feats = pipe.shrink(feats) if pipe.shrink is not None else feats
        psm_single, _ = pipe.head(feats)
        conf = psm_single.sigmoid().max(dim=1, keepdim=True)[0]
        thr = F.interpolate(thres, size=conf.shape[-2:], mode="bilinear", align_corners=False)
        m = (conf > thr).float()
        m[0] = 1.0
        m0 = F.interpolate(m, size=levels[0].shape[-2:], mode="bilinear", align_corners=False) \
            if m.shape[-2:] != levels[0].shape[-2:] else m
        fused = [attention_with_zeros_by_hand(levels[0] * m0)[None]] + \
                [attention_with_zeros_by_hand(lv)[None] for lv in levels[1:]]
        f = pipe.backbone.upsample_and_concat(fused)
        f = pipe.shrink(f) if pipe.shrink is not None else f
        psm, _ = pipe.head(f)
    torch.testing.assert_close(out["psm"], psm[..., :out["psm"].shape[-2], :out["psm"].shape[-1]], rtol=1e-4, atol=1e-5)
    assert 0.2 < float(m[1:].mean()) < 0.95 and m0.shape[-2:] != m.shape[-2:]  # a partial mask, resized
    assert float(out["comm_rate"]) == pytest.approx(float(m[1:].mean()), abs=1e-6)
    for key, value in (("multi_scale_levels", "masked_chain"), ("mask_resize", "nearest")):  # the options differ
        old = getattr(pipe, key)
        setattr(pipe, key, value)
        with torch.no_grad():
            other = pipe(S, thres, None, [3], tfm)["psm"]
        setattr(pipe, key, old)
        assert not torch.allclose(other, out["psm"], atol=1e-4), key
