"""Per-location agent aggregation (the registered fusers of fusion/fusers.py on one sample) and the Where2comm
fusion net (where2comm_fusion.py)."""
import math

import pytest
import torch

from opencood_radar.models.bev import BaseBEVBackbone
from opencood_radar.models.fusion import Where2commFusion
from opencood_radar.models.fusion.fusers import (FCooperFuser, FuserInputs, Where2commAttentionFuser,
                                                 fuser_spec_from_config)
from opencood_radar.errors import ModelConfigError
from opencood_radar.testing.synthetic_batch import pose_matrix


def _one_sample(cls, x):
    """The fuser on one sample: x (L, C, H, W), every cell sent -> (C, H, W)."""
    sent = torch.ones((x.shape[0], 1) + tuple(x.shape[-2:]))
    return cls(x.shape[1])(FuserInputs(features=x, record_len=[x.shape[0]], comm_mask=sent))[0]


def test_attention_hand_computed_at_one_cell():
    ego, other = torch.tensor([1.0, 0.0]), torch.tensor([0.0, 2.0])
    x = torch.stack([ego, other]).reshape(2, 2, 1, 1)
    s = torch.tensor([ego @ ego, ego @ other]) / math.sqrt(2)  # ego query's scores
    w = torch.softmax(s, 0)
    want = w[0] * ego + w[1] * other
    assert torch.allclose(_one_sample(Where2commAttentionFuser, x)[:, 0, 0], want, atol=1e-6)


def test_single_agent_attention_is_identity_and_max_is_max():
    x = torch.randn(1, 4, 3, 5)
    assert torch.allclose(_one_sample(Where2commAttentionFuser, x), x[0], atol=1e-6)
    y = torch.randn(3, 4, 3, 5)
    assert torch.equal(_one_sample(FCooperFuser, y), y.max(0)[0])


def test_unknown_operator_lists_known():
    with pytest.raises(ModelConfigError, match="ATTEN"):
        fuser_spec_from_config({"agg_operator": {"mode": "MEAN"}}, "fusion_args")


def _fusion(multi_scale, mode="ATTEN", thre=0.0, ds=1):
    return Where2commFusion([1.0, 1.0, 4.0], ds, 8, multi_scale, {"mode": mode},
                            {"thre": thre, "train_random_k": False}).eval()


def test_single_scale_warps_collaborator_onto_ego_before_max():
    H, W = 8, 16
    x = torch.zeros(2, 8, H, W)
    x[1, :, 2, 3] = 5.0  # collaborator's feature at its cell (x=3, y=2)
    pw = torch.eye(4).repeat(1, 5, 5, 1, 1)
    T_j_to_ego = pose_matrix(4.0, 1.0, 0.0)  # collaborator 4 m ahead, 1 m left
    pw[0, 1, 0] = T_j_to_ego
    pw[0, 0, 1] = torch.linalg.inv(T_j_to_ego)
    out, rate = _fusion(False, "MAX")(x, torch.full((2, 2, H, W), 10.0), torch.tensor([2]), pw)
    assert out.shape == (1, 8, H, W) and float(rate) == pytest.approx(1.0)
    iy, ix = divmod(int(out[0, 0].argmax()), W)
    assert (ix, iy) == (3 + 4, 2 + 1)


def test_threshold_one_sends_nothing_so_max_fusion_keeps_ego():
    H, W = 8, 16
    x = torch.rand(3, 8, H, W)
    out, rate = _fusion(False, "MAX", thre=1.0)(x, torch.zeros(3, 2, H, W), torch.tensor([2, 1]),
                                                torch.eye(4).repeat(2, 5, 5, 1, 1))
    assert float(rate) == 0.0
    assert torch.allclose(out[0], x[0]) and torch.allclose(out[1], x[2])


def test_multi_scale_runs_the_backbone_levels():
    bb = BaseBEVBackbone(8, [1, 1], [2, 2], [8, 16], [1, 2], [8, 8]).eval()
    x = torch.randn(3, 8, 16, 32)
    fusion = Where2commFusion([1.0, 1.0, 4.0], 1, 16, True, {"mode": "ATTEN"}, {"thre": 0.5, "train_random_k": False}).eval()
    out, rate = fusion(x, torch.randn(3, 2, 8, 16), torch.tensor([2, 1]), torch.eye(4).repeat(2, 5, 5, 1, 1), bb)
    assert out.shape == (2, bb.out_channels, 8, 16) and 0.0 <= float(rate) <= 1.0
    # sample 1 has a single agent: its output equals the plain backbone on its map
    assert torch.allclose(out[1], bb(x[2:3])[0], atol=1e-5)


def test_single_scale_checks_channels():
    with pytest.raises(ModelConfigError, match="in_channels"):
        _fusion(False)(torch.randn(2, 4, 8, 8), torch.randn(2, 2, 8, 8), torch.tensor([2]), torch.eye(4).repeat(1, 5, 5, 1, 1))
