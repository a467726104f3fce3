import pytest
import torch

from opencood_radar.config import load_hypes
from opencood_radar.config.hypes_files import resolve_hypes_path
from opencood_radar.data.doppler import dynamic_mask
from opencood_radar.models.doppler import ChannelGate, DopplerMask, MaskSpatialAttention, PreFusionGate, nonneg_gain
from opencood_radar.models.doppler.doppler_mask import motion_saliency
from opencood_radar.errors import ModelConfigError
from opencood_radar.registry import create_model


def _radar(v_r_per_point, coords, P=4):
    """One voxel per entry; v_r_per_point: list of lists of point v_r."""
    M = len(v_r_per_point)
    feats = torch.zeros(M, P, 8)
    num = torch.zeros(M, dtype=torch.long)
    for m, vs in enumerate(v_r_per_point):
        feats[m, : len(vs), 4] = torch.tensor(vs)
        num[m] = len(vs)
    return feats, num, torch.tensor(coords)


def test_saliency_hand_values():
    v = torch.tensor([0.0, 1.0, -3.0])
    s = motion_saliency(v, "soft", tau=2.0, eps=1.0)
    assert torch.allclose(s, torch.sigmoid(torch.tensor([-2.0, 0.0, 4.0])))
    assert motion_saliency(v, "hard", 2.0, 1.0).tolist() == [0.0, 0.0, 1.0]


def test_mask_static_zero_movers_positive_and_padding_excluded():
    feats, num, coords = _radar([[0.0, 0.1], [5.0], [0.0, 6.0, 0.0]], [[0, 0, 1, 1], [0, 0, 4, 6], [1, 0, 2, 2]])
    feats[0, 2:, 4] = 50.0  # padded garbage must not count
    dm = DopplerMask((8, 6, 1), mode="hard", eps=0.5, reduce="max")
    m = dm(feats, num, coords, 2)
    assert m.shape == (2, 1, 6, 8)
    assert m[0, 0, 1, 1] == 0 and m[0, 0, 4, 6] == 1 and m[1, 0, 2, 2] == 1
    assert m.sum() == 2  # empty cells zero
    mean = DopplerMask((8, 6, 1), mode="hard", eps=0.5, reduce="mean")(feats, num, coords, 2)
    assert torch.isclose(mean[1, 0, 2, 2], torch.tensor(1.0 / 3.0))
    soft = DopplerMask((8, 6, 1), mode="soft", tau=4.0, eps=1.0)(feats, num, coords, 2)
    assert soft.min() >= 0 and soft.max() <= 1
    assert soft[0, 0, 4, 6] > 0.99 and soft[0, 0, 1, 1] < 0.05


def test_mask_max_over_z():
    feats, num, coords = _radar([[0.0], [4.0]], [[0, 0, 2, 2], [0, 1, 2, 2]])
    m = DopplerMask((4, 4, 2), mode="hard", eps=1.0)(feats, num, coords, 1)
    assert m.shape == (1, 1, 4, 4) and m[0, 0, 2, 2] == 1 and m.sum() == 1


def test_dilation_grows_mask():
    feats, num, coords = _radar([[5.0]], [[0, 0, 4, 4]])
    plain = DopplerMask((9, 9, 1), mode="hard", eps=1.0, dilation=0)(feats, num, coords, 1)
    dil = DopplerMask.from_config({"mode": "hard", "eps": 1.0, "dilation": 3}, (9, 9, 1))(feats, num, coords, 1)
    assert plain.sum() == 1 and dil.sum() == 9 and torch.all(dil >= plain)
    assert torch.all(dil[0, 0, 3:6, 3:6] == 1)
    with pytest.raises(ModelConfigError, match="dilation"):
        DopplerMask((9, 9, 1), dilation=2)
    with pytest.raises(ModelConfigError, match="reduce"):
        DopplerMask((9, 9, 1), reduce="sum")
    with pytest.raises(ModelConfigError, match="threshold"):
        DopplerMask.from_config({"threshold": 1.0}, (9, 9, 1))


def test_resample_down_and_up():
    m = torch.zeros(1, 1, 8, 8)
    m[0, 0, 5, 2] = 0.7
    down = DopplerMask.resample(m, (4, 4))
    assert down.shape == (1, 1, 4, 4) and down[0, 0, 2, 1] == pytest.approx(0.7) and down.sum() == pytest.approx(0.7)
    up = DopplerMask.resample(m, (16, 16))
    assert up.shape == (1, 1, 16, 16) and torch.allclose(up[0, 0, 10:12, 4:6], torch.full((2, 2), 0.7)) and up.sum() == pytest.approx(2.8)
    odd = DopplerMask.resample(m, (3, 3))
    assert odd.shape == (1, 1, 3, 3) and odd.max() == pytest.approx(0.7)
    assert DopplerMask.resample(m, (8, 8)) is m


def _feat_mask(seed=0):
    g = torch.Generator().manual_seed(seed)
    F = torch.randn(2, 16, 6, 6, generator=g)
    M = torch.rand(2, 1, 6, 6, generator=g)
    return F, M


def test_nonneg_gain_value_and_gradient():
    raw = torch.tensor([-0.3, 0.0, 0.4], requires_grad=True)
    g = nonneg_gain(raw)
    assert g.tolist() == [0.0, 0.0, pytest.approx(0.4)]
    (g * torch.tensor([1.0, 2.0, 3.0])).sum().backward()
    assert raw.grad.tolist() == [1.0, 2.0, 3.0]


@pytest.mark.parametrize("make", [
    lambda: PreFusionGate(),
    lambda: MaskSpatialAttention(norm="bn"),
    lambda: MaskSpatialAttention(norm="gn"),
    lambda: MaskSpatialAttention(norm="none"),
    lambda: ChannelGate(16, reduction=4),
])
def test_gates_identity_at_zero_and_gradient_reaches_gamma(make):
    gate = make()
    F, M = _feat_mask()
    F.requires_grad_(True)
    out = gate(F) if isinstance(gate, ChannelGate) else gate(F, M)
    assert out.shape == F.shape
    assert torch.equal(out, F)  # exactly the identity at gamma = 0
    (out * torch.randn_like(out)).sum().backward()  # a loss that does not vanish at identity
    assert gate.gamma_raw.grad is not None and gate.gamma_raw.grad.abs() > 0
    # a positive gain changes the output
    with torch.no_grad():
        gate.gamma_raw.fill_(0.5)
    out2 = gate(F) if isinstance(gate, ChannelGate) else gate(F, M)
    assert not torch.allclose(out2, F)


def test_gate_negative_raw_is_identity_but_recovers():
    gate = PreFusionGate()
    F, M = _feat_mask()
    with torch.no_grad():
        gate.gamma_raw.fill_(-1.0)
    out = gate(F, M)
    assert torch.equal(out, F)
    (-(out * M).sum()).backward()  # loss wants a larger gain
    assert gate.gamma_raw.grad < 0  # gradient descent will increase raw again


def test_prefusion_gate_formula_and_mask_check():
    gate = PreFusionGate(init_gamma=0.5)
    F, M = _feat_mask()
    assert torch.allclose(gate(F, M), F * (1 + 0.5 * M))
    with pytest.raises(ValueError, match="resample"):
        gate(F, M[..., :3, :3])
    with pytest.raises(ModelConfigError, match="init_gamma"):
        PreFusionGate(init_gamma=-1.0)


def test_spatial_attention_uses_mask():
    att = MaskSpatialAttention(kernel_size=7, norm="gn", init_gamma=1.0)
    F, M = _feat_mask()
    A1 = att.attention(F, M)
    A2 = att.attention(F, torch.zeros_like(M))
    assert A1.shape == (2, 1, 6, 6) and (A1 > 0).all() and (A1 < 1).all()
    assert not torch.allclose(A1, A2)
    with pytest.raises(ModelConfigError, match="norm"):
        MaskSpatialAttention(norm="ln")
    with pytest.raises(ModelConfigError, match="kernel_size"):
        MaskSpatialAttention(kernel_size=6)


def test_channel_gate_weights_shape_and_formula():
    cg = ChannelGate(16, reduction=16, init_gamma=2.0)
    F, _ = _feat_mask()
    w = cg.channel_weights(F)
    assert w.shape == (2, 16, 1, 1) and (w > 0).all() and (w < 1).all()
    assert torch.allclose(cg(F), F * (1 + 2.0 * w))
    with pytest.raises(ValueError, match="ChannelGate"):
        cg(torch.randn(1, 8, 4, 4))


def test_prefusion_gate_per_pillar_equals_gate_on_scattered_map():
    from opencood_radar.models.bev import PointPillarScatter

    torch.manual_seed(0)
    grid = (6, 5, 2)  # nx, ny, nz: z slices are stacked into channels
    scatter = PointPillarScatter(3, grid)
    coords = torch.tensor([[0, 0, 1, 2], [0, 1, 1, 2], [0, 0, 4, 5], [1, 1, 0, 0], [1, 0, 3, 1]])
    pillars = torch.randn(len(coords), 3, requires_grad=True)
    M = torch.rand(2, 1, 5, 6)
    gate = PreFusionGate(init_gamma=0.7)
    dense = gate(scatter(pillars, coords, 2), M)
    sparse = scatter(gate.forward_pillars(pillars, coords, M), coords, 2)
    assert torch.allclose(dense, sparse, atol=1e-6)
    assert not torch.allclose(sparse, scatter(pillars, coords, 2))  # the gate did something
    sparse.sum().backward()
    assert gate.gamma_raw.grad is not None and float(gate.gamma_raw.grad) != 0.0


def test_mask_coordinate_check_runs_in_debug_mode(monkeypatch):
    """Coordinates outside the grid: caught when OPENCOOD_RADAR_DEBUG=1 (the check reads the device)."""
    from opencood_radar.models.doppler import DopplerMask

    dm = DopplerMask((4, 3, 1))
    f = torch.zeros(1, 2, 8)
    f[0, 0, 4] = 5.0
    bad = torch.tensor([[0, 0, 3, 0]])  # y = 3 outside ny = 3
    monkeypatch.setenv("OPENCOOD_RADAR_DEBUG", "1")
    with pytest.raises(ValueError, match="outside"):
        dm(f, torch.tensor([1]), bad, 1)
    monkeypatch.setenv("OPENCOOD_RADAR_DEBUG", "0")
    ok = dm(f, torch.tensor([1]), torch.tensor([[0, 0, 2, 3]]), 1)
    assert float(ok[0, 0, 2, 3]) > 0.9


def test_mask_from_a_dynamic_flag_when_speeds_are_absent():
    """Flag-encoded radar (V2X-R): v_r is zero everywhere, the per-point flag says which points move."""
    feats, num, coords = _radar([[0.0, 0.0], [0.0], [0.0, 0.0, 0.0]], [[0, 0, 1, 1], [0, 0, 4, 6], [1, 0, 2, 2]])
    dyn = torch.zeros(feats.shape[:2], dtype=torch.bool)
    dyn[1, 0] = True  # the voxel at (4, 6) of sample 0
    dyn[0, 3] = True  # a padded slot: must not count
    dm = DopplerMask((8, 6, 1), mode="soft", tau=4.0, eps=0.5, reduce="max")
    assert dm(feats, num, coords, 2).max() < 0.2  # without the flag: nothing moves
    m = dm(feats, num, coords, 2, voxel_dynamic=dyn)
    assert m[0, 0, 4, 6] == 1 and m.sum() == 1


def test_hard_saliency_is_the_datasets_dynamic_rule():
    """The mask's threshold is the dataset's rule (data.doppler.dynamic_mask), not a copy of it."""
    v = torch.tensor([-1.0, -0.5, -0.49, 0.0, 0.5, 0.51, 2.0])
    assert torch.equal(motion_saliency(v, "hard", 8.0, 0.5).bool(), dynamic_mask(v, 0.5))


def _doppler_eps_of(tmp_path, radar_eps, mask_eps_line):
    """Build tiny/where2comm_lra with radar.dynamic_eps = radar_eps and its doppler_mask.eps line replaced."""
    text = open(resolve_hypes_path("tiny/where2comm_lra.yaml")).read()
    assert "dynamic_eps: &dynamic_eps 0.5" in text and "      eps: *dynamic_eps\n" in text
    text = text.replace("dynamic_eps: &dynamic_eps 0.5", f"dynamic_eps: &dynamic_eps {radar_eps}")
    text = text.replace("      eps: *dynamic_eps\n", mask_eps_line)
    p = tmp_path / "where2comm_lra.yaml"
    p.write_text(text)
    masks = [m for m in create_model(load_hypes(str(p))).modules() if isinstance(m, DopplerMask)]
    assert masks
    return {m.eps for m in masks}


def test_doppler_mask_eps_follows_radar_dynamic_eps(tmp_path):
    """One key: without doppler_mask.eps the mask reads radar.dynamic_eps; a YAML's own doppler_mask.eps wins."""
    assert _doppler_eps_of(tmp_path, 0.8, "") == {0.8}
    assert _doppler_eps_of(tmp_path, 0.8, "      eps: 0.3\n") == {0.3}


@pytest.mark.parametrize("k", [1, 3, 5, 7])
@pytest.mark.parametrize("shape", [(2, 1, 40, 80), (1, 3, 7, 5), (1, 1, 2, 2)])
def test_max_filter_equals_max_pool_bit_for_bit(k, shape):
    """The dilation's shifted-maxima filter is max_pool2d at stride 1, value for value (negative values and the
    -inf border included), on maps smaller than the kernel too."""
    import torch.nn.functional as F
    from opencood_radar.models.doppler.doppler_mask import max_filter2d
    x = torch.randn(shape, generator=torch.Generator().manual_seed(k))
    assert torch.equal(max_filter2d(x, k), F.max_pool2d(x, k, stride=1, padding=k // 2))
