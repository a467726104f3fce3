"""The public fuser registry, its contract test, the built-in fusers, the fused Doppler mask and the volume count."""
import copy
import math
import os

import pytest
import torch

from opencood_radar.testing.synthetic_batch import make_batch, pose_matrix
from opencood_radar.config import load_hypes
from opencood_radar.errors import ContractError, ModelConfigError, RegistryError
from opencood_radar.config.hypes_files import resolve_hypes_path
from opencood_radar.models.fusion import Where2commFusion
from opencood_radar.models.fusion.fusers import Fuser, FuserInputs, masked_agent_attention
from opencood_radar.models.fusion.where2comm_fusion import communication_volume
from opencood_radar.registry import FUSERS, create_model
from opencood_radar.testing import FUSER_INVARIANTS, check_fuser

BUILT_IN = ["where2comm", "att_fuse", "fcooper", "s_adafusion"]


def hypes(name):
    return load_hypes(str(resolve_hypes_path(f"tiny/{name}.yaml")))


def test_built_in_fusers_are_registered():
    assert set(BUILT_IN) <= set(FUSERS.names())


@pytest.mark.parametrize("name", BUILT_IN)
def test_every_built_in_fuser_keeps_the_contract(name):
    report = check_fuser(name)
    assert report == {k: "ok" for k in FUSER_INVARIANTS}


# -- deliberately broken fusers: each must fail the invariant it breaks ------------------------------------
class MeanOverAllAgents(Fuser):
    """Averages every agent, sent or not (breaks masked_out_collaborator)."""

    def forward(self, inputs):
        x, _ = inputs.padded()
        n = torch.as_tensor(inputs.record_len, dtype=x.dtype).view(-1, 1, 1, 1)
        return x.sum(1) / n


class WrongShape(Fuser):
    def forward(self, inputs):
        return inputs.padded()[0][:, 0, :-1]


class SlotWeighted(Fuser):
    """Weights each collaborator by its slot number (order-dependent; unsent cells still add nothing)."""

    def forward(self, inputs):
        x, valid = inputs.padded()
        w = torch.arange(x.shape[1], dtype=x.dtype).view(1, -1, 1, 1, 1)
        return x[:, 0] + (w * x * valid.to(x.dtype))[:, 1:].sum(1)


class IgnoresEgo(Fuser):
    def forward(self, inputs):
        x, valid = inputs.padded()
        return torch.zeros_like(x[:, 0])


class BatchMean(Fuser):
    """Mixes the samples of the batch (breaks batch_independence)."""

    def forward(self, inputs):
        x, valid = inputs.padded()
        ego = x[:, 0]
        return ego + ego.mean(dim=0, keepdim=True)


class NoGradient(Fuser):
    def forward(self, inputs):
        return inputs.padded()[0][:, 0].detach()


class NeedsAnArg(Fuser):
    def __init__(self, in_channels, width):
        super().__init__(in_channels)


@pytest.mark.parametrize("cls, invariant", [
    (MeanOverAllAgents, "masked_out_collaborator"),
    (WrongShape, "output_shape"),
    (SlotWeighted, "collaborator_order"),
    (IgnoresEgo, "ego_first"),
    (BatchMean, "batch_independence"),
    (NoGradient, "differentiable"),
    (NeedsAnArg, "construct"),
])
def test_contract_test_names_the_broken_invariant(cls, invariant):
    with pytest.raises(ContractError) as e:
        check_fuser(cls)
    assert e.value.invariant == invariant and str(e.value).startswith(invariant)


def test_registry_decorator_and_unknown_name():
    @FUSERS.register("test_only_mean_fuser")
    class _Tmp(Fuser):
        lone_ego_identity = True

        def forward(self, inputs):
            x, valid = inputs.padded()
            v = valid.to(x.dtype)
            return (x * v).sum(1) / v.sum(1)

    try:
        assert FUSERS.get_core_method("TestOnlyMeanFuser") is _Tmp
        assert check_fuser("test_only_mean_fuser")["masked_out_collaborator"] == "ok"
    finally:
        FUSERS._items.pop("test_only_mean_fuser")
    with pytest.raises(RegistryError, match="where2comm") as e:
        Where2commFusion([1, 1, 4], 1, 8, False, fuser={"core_method": "no_such_fuser"})
    assert "s_adafusion" in str(e.value) and "fcooper" in str(e.value)


def test_old_agg_operator_schema_maps_to_the_fusers():
    a = Where2commFusion([1, 1, 4], 1, 8, False, {"mode": "ATTEN"})
    b = Where2commFusion([1, 1, 4], 1, 8, False, {"mode": "MAX"})
    assert (a.fuser_name, b.fuser_name) == ("where2comm", "fcooper")
    with pytest.raises(ModelConfigError, match="disagree"):
        Where2commFusion([1, 1, 4], 1, 8, False, {"mode": "MAX"}, fuser={"core_method": "where2comm"})
    with pytest.raises(ModelConfigError, match="fcooper"):
        Where2commFusion([1, 1, 4], 1, 8, False, {"mode": "MEAN"})


# -- the built-in fusers against hand computations ---------------------------------------------------------
def test_attention_is_scaled_before_the_product_and_fp32():
    """fp16 features of size 300 would overflow q.k (300^2 * 8 > 65504) if multiplied before the scale."""
    x = torch.full((1, 2, 8, 1, 1), 300.0, dtype=torch.float16)
    x[0, 1] = 299.0
    out = masked_agent_attention(x, torch.ones(1, 2, 1, 1, 1, dtype=torch.bool))
    assert out.dtype == torch.float16 and torch.isfinite(out).all()
    q = x.float()[0, 0, :, 0, 0]
    s = torch.stack([q @ x.float()[0, j, :, 0, 0] for j in range(2)]) / math.sqrt(8)
    want = (torch.softmax(s, 0)[:, None] * x.float()[0, :, :, 0, 0]).sum(0)
    assert torch.allclose(out.float()[0, :, 0, 0], want, rtol=1e-3)


def test_attention_leaves_unsent_cells_out_of_the_softmax():
    ego, other = torch.tensor([1.0, 0.0]), torch.tensor([0.0, 2.0])
    x = torch.stack([ego, other]).reshape(1, 2, 2, 1, 1)
    sent = masked_agent_attention(x, torch.ones(1, 2, 1, 1, 1, dtype=torch.bool))[0, :, 0, 0]
    w = torch.softmax(torch.tensor([ego @ ego, ego @ other]) / math.sqrt(2), 0)
    assert torch.allclose(sent, w[0] * ego + w[1] * other, atol=1e-6)
    valid = torch.tensor([True, False]).reshape(1, 2, 1, 1, 1)
    assert torch.allclose(masked_agent_attention(x, valid)[0, :, 0, 0], ego)


def test_s_adafusion_is_a_3d_conv_over_max_and_mean():
    torch.manual_seed(0)
    f = FUSERS.get("s_adafusion")(4)
    x = torch.randn(3, 4, 5, 6)
    mask = torch.ones(3, 1, 5, 6)
    inp = FuserInputs(x, [3], mask)
    want = torch.relu(f.conv3d(torch.stack([x.max(0).values, x.mean(0)])[None]))[0, 0]
    assert torch.allclose(f(inp)[0], want, atol=1e-6)
    assert sum(p.numel() for p in f.parameters()) == 2 * 27 + 1


def test_fcooper_is_the_max_over_senders():
    x = torch.tensor([1.0, 5.0, 3.0]).reshape(3, 1, 1, 1)
    mask = torch.tensor([1.0, 0.0, 1.0]).reshape(3, 1, 1, 1)
    out = FUSERS.get("fcooper")(1)(FuserInputs(x * mask, [3], mask))
    assert float(out) == 3.0


# -- the framework around the fusers -----------------------------------------------------------------------
def test_yaml_switch_of_fuser_changes_only_the_fuser_part():
    base = hypes("where2comm_lr_a")
    keys = {}
    for name in BUILT_IN:
        h = copy.deepcopy(base)
        h["model"]["args"]["fusion_args"]["fuser"] = {"core_method": name, "args": {}}
        sd = create_model(h).state_dict()
        keys[name] = {k: tuple(v.shape) for k, v in sd.items() if not k.startswith("pipeline.fusion.fusers.")}
        inside = [k for k in sd if k.startswith("pipeline.fusion.fusers.")]
        assert bool(inside) == (name == "s_adafusion"), (name, inside)
    ref = keys["where2comm"]
    assert all(v == ref for v in keys.values())


def test_record_len_list_or_tensor_give_the_same_output():
    h = hypes("where2comm_lr_a")
    torch.manual_seed(0)
    model = create_model(h).eval()
    batch = make_batch(h, record_len=(2, 1), proj_first=False)
    with torch.no_grad():
        a = model(batch)
        batch = dict(batch, record_len=[2, 1])
        b = model(batch)
    assert torch.equal(a["psm"], b["psm"]) and torch.equal(a["rm"], b["rm"])


def test_comm_threshold_is_settable_at_run_time():
    h = hypes("where2comm_lr")
    torch.manual_seed(0)
    model = create_model(h).eval()
    batch = make_batch(h, record_len=(3,), proj_first=False)
    assert model.comm_threshold == pytest.approx(0.01)
    vols = []
    with torch.no_grad():
        for thre in (0.0, 0.5, 1.0):
            model.comm_threshold = thre
            out = model(batch)
            vols.append(float(out["comm_volume"]["bytes_per_frame"][0]))
    assert vols[0] > 0 and vols[-1] == 0.0 and vols[0] >= vols[1] >= vols[2]
    with pytest.raises(ModelConfigError, match="thre"):
        model.comm_threshold = 1.5


def test_communication_volume_against_a_hand_count():
    # two samples: [ego, collaborator sending 7 cells, collaborator sending 3], [lone ego]
    v = communication_volume(torch.tensor([0.0, 7.0, 3.0, 0.0]), channels=64, bytes_per_value=4, lens=[3, 1])
    assert v["bytes_per_message"].tolist() == [0.0, 7 * 64 * 4, 3 * 64 * 4, 0.0]
    assert v["bytes_per_frame"].tolist() == [10 * 64 * 4, 0.0]
    assert v["log2_bytes_per_frame"][0].item() == pytest.approx(math.log2(2560))
    assert v["mbit_per_s"][0].item() == pytest.approx(2560 * 8 * 10 / 1e6)


def test_model_reports_volume_of_the_level_zero_message_plus_doppler():
    h = hypes("where2comm_lr_a")
    torch.manual_seed(0)
    model = create_model(h).eval()
    model.comm_threshold = 0.0  # every real cell of the collaborator is sent
    batch = make_batch(h, record_len=(2,), proj_first=False)
    with torch.no_grad():
        out = model(batch)
    v = out["comm_volume"]
    rng, vox = h["preprocess"]["cav_lidar_range"], h["preprocess"]["args"]["voxel_size"]
    cells = round((rng[3] - rng[0]) / vox[0]) // 2 * (round((rng[4] - rng[1]) / vox[1]) // 2)
    c0 = h["model"]["args"]["base_bev_backbone"]["num_filters"][0]
    assert v["channels"] == c0 + 1 and v["modality"] == "lidar+radar"  # + the Doppler mask value
    assert v["sent_cells"].tolist() == [0.0, float(cells)]
    assert float(v["bytes_per_frame"][0]) == cells * (c0 + 1) * 4
    assert 0.0 < float(out["comm_rate"]) <= 1.0


def test_a_mover_seen_only_by_a_collaborator_is_in_the_fused_mask():
    """The collaborator (4 m ahead, 2 m left of the ego) has a mover at one cell; the ego's own mask is empty
    there. The fused mask marks the mover at the ego-frame cell, warped; the ego-only mask does not."""
    H, W = 8, 16
    fusion = Where2commFusion([1.0, 1.0, 4.0], 1, 4, False, fuser={"core_method": "where2comm"}).eval()
    x = torch.rand(2, 4, H, W)
    M = torch.zeros(2, 1, H, W)
    M[1, 0, 3, 5] = 1.0  # collaborator frame: x = 5, y = 3
    pw = torch.eye(4).repeat(1, 5, 5, 1, 1)
    T = pose_matrix(4.0, 2.0, 0.0)  # collaborator -> ego
    pw[0, 1, 0], pw[0, 0, 1] = T, torch.linalg.inv(T)
    _, _, ex = fusion(x, torch.zeros(2, 2, H, W), [2], pw, doppler_mask=M, return_extras=True)
    fused = ex["fused_doppler_mask"]
    assert fused.shape == (1, 1, H, W)
    iy, ix = divmod(int(fused[0, 0].argmax()), W)
    assert (ix, iy) == (5 + 4, 3 + 2) and float(fused[0, 0, iy, ix]) == pytest.approx(1.0)
    assert float(M[0, 0, iy, ix]) == 0.0  # not in the ego's own mask
    # a collaborator that did not send that cell does not bring its mover
    fusion_c = Where2commFusion([1.0, 1.0, 4.0], 1, 4, False, fuser={"core_method": "where2comm"},
                                communication={"thre": 0.99, "train_random_k": False}).eval()
    _, _, ex = fusion_c(x, torch.full((2, 2, H, W), -10.0), [2], pw, doppler_mask=M, return_extras=True)
    assert float(ex["fused_doppler_mask"].max()) == 0.0


def test_lra_final_attention_reads_the_fused_mask():
    h = hypes("where2comm_lra")
    torch.manual_seed(0)
    model = create_model(h).eval()
    batch = make_batch(h, record_len=(2,), proj_first=False)
    with torch.no_grad():
        out = model(batch)
    assert "fused_doppler_mask" in out and out["fused_doppler_mask"].shape[-2:] == out["psm"].shape[-2:]
    # the ego's own mask (pooled to the head grid) is contained in the fused one
    from opencood_radar.models.doppler import DopplerMask
    ego = DopplerMask.resample(out["doppler_mask"], tuple(out["psm"].shape[-2:]))
    assert bool((out["fused_doppler_mask"] + 1e-6 >= ego).all())
