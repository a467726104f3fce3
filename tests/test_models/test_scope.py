"""Scope (LiDAR, Yang et al. ICCV 2023): the temporal gate and motion LSTM, the deformable cross-agent attention,
the importance-aware fusion (each against a naive reference), the detector forward / loss / backward, its
record_len forms, the communication volume and the config errors."""
import copy
import math

import pytest
import torch
import torch.nn as nn

from opencood_radar.testing.synthetic_batch import make_batch
from opencood_radar.config import load_hypes
from opencood_radar.data.fusion.temporal_frames import HISTORY_KEY, repeat_current_as_history
from opencood_radar.errors import DataError, ModelConfigError
from opencood_radar.config.hypes_files import shipped_hypes
from opencood_radar.models.scope import (ConfidenceAwareCrossAgent, ContextAwareTemporal, adaptive_fusion,
                                         importance_weights, motion_lstm_step, select_queries,
                                         temporal_gate)
from opencood_radar.registry import create_loss, create_model

TINY = shipped_hypes("tiny")["scope_l"]


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _hypes():
    return copy.deepcopy(load_hypes(TINY))


def _batch(h, record_len=(2, 1), frames=1, seed=0, proj_first=False):
    b = make_batch(h, record_len=record_len, n_pillars=40, seed=seed, proj_first=proj_first)
    return repeat_current_as_history(b, frames)


def _labels(out, seed=0):
    g = torch.Generator().manual_seed(seed)
    B, A, H, W = out["psm"].shape
    pos = (torch.rand(B, H, W, A, generator=g) > 0.99).float()
    return {"pos_equal_one": pos, "neg_equal_one": 1 - pos, "targets": torch.randn(B, H, W, 7 * A, generator=g) * 0.3}


# -- temporal: context-aware information aggregation -------------------------------------------------------------

def test_temporal_gate_matches_a_cell_by_cell_reference():
    torch.manual_seed(0)
    cur, past = torch.randn(1, 5, 4, 6), torch.randn(3, 5, 4, 6)
    conv = nn.Conv2d(2, 1, 3, padding=1, bias=False)
    out = temporal_gate(cur, past, conv)
    s = past.sum(0, keepdim=True)
    d = torch.zeros(1, 2, 4, 6)
    for y in range(4):
        for x in range(6):
            d[0, 0, y, x] = cur[0, :, y, x].mean() + s[0, :, y, x].mean()
            d[0, 1, y, x] = cur[0, :, y, x].max() + s[0, :, y, x].max()
    w = torch.sigmoid(conv(d))
    for k in range(3):
        ref = (1 - w[0]) * torch.tanh(cur[0]) + w[0] * past[k]
        torch.testing.assert_close(out[k], ref)
    assert out.shape == past.shape


def test_motion_lstm_step_is_the_official_cell():
    torch.manual_seed(0)
    mods = {g: nn.Conv2d(3, 3, 1) for g in "ifco"}
    U = nn.ModuleDict(mods)
    V = nn.ModuleDict({g: nn.Conv2d(3, 3, 1) for g in "ifco"})
    b = nn.ParameterDict({g: nn.Parameter(torch.randn(1, 3, 2, 2)) for g in "ifco"})
    x, h, c = torch.randn(1, 3, 2, 2), torch.randn(1, 3, 2, 2), torch.randn(1, 3, 2, 2)
    h1, c1 = motion_lstm_step(x, h, c, U, V, b)
    i = torch.sigmoid(U["i"](x) + V["i"](h) + b["i"])
    f = torch.sigmoid(U["f"](x) + V["f"](h) + b["f"])
    g = torch.tanh(U["c"](x) + V["c"](h) + b["c"])
    o = torch.sigmoid(U["o"](x) + V["o"](x) + b["o"])  # the official output gate reads the input twice
    torch.testing.assert_close(c1, f * c + i * g)
    torch.testing.assert_close(h1, o * torch.tanh(f * c + i * g))


def test_temporal_module_runs_oldest_to_current_and_its_order_matters():
    torch.manual_seed(0)
    m = ContextAwareTemporal(8, 4, 8, compressed_channels=4, attention_kernel=3).eval()
    frames = torch.randn(3, 8, 4, 8)  # [t, t-1, t-2]
    with torch.no_grad():
        out = m.forward_sample(frames)
        x = torch.cat([frames[:1], temporal_gate(frames[:1], frames[1:], m.gate_conv)], 0)
        x = m.compress(x)
        h, c = x[2:3], m.init_c[None]
        h, c = motion_lstm_step(x[1:2], h, c, m.U, m.V, m.b)
        h, c = motion_lstm_step(x[0:1], h, c, m.U, m.V, m.b)
        ref = m.expand(h)
        torch.testing.assert_close(out, ref)
        swapped = m.forward_sample(frames[[0, 2, 1]])
    assert out.shape == (1, 8, 4, 8)
    assert not torch.allclose(out, swapped)
    with pytest.raises(ValueError, match=r"expected maps \(K\+1, 8, 4, 8\)"):
        m.forward_sample(torch.randn(2, 8, 4, 6))


def test_temporal_module_grid_keys_are_checked():
    with pytest.raises(ModelConfigError, match=r"temporal_fusion\.height: 7 .* 4 x 8"):
        ContextAwareTemporal.from_config({"height": 7}, 8, (4, 8))
    with pytest.raises(ModelConfigError, match=r"temporal_fusion: unknown key\(s\) heigth"):
        ContextAwareTemporal.from_config({"heigth": 4}, 8, (4, 8))
    with pytest.raises(ModelConfigError, match=r"compressed_channels: expected 1 \.\. 8"):
        ContextAwareTemporal.from_config({"compressed_channels": 16}, 8, (4, 8))
    m = ContextAwareTemporal.from_config({"height": 4, "width": 8, "compressed_channels": 8}, 8, (4, 8))
    assert m.compress is None and tuple(m.init_c.shape) == (8, 4, 8)


# -- deformable cross-agent attention -----------------------------------------------------------------------------

def _naive_sample(value, loc, w):
    """Explicit bilinear interpolation, align_corners=False (pixel i's centre at (i + 0.5) / W), zeros outside."""
    L, M, D, H, W = value.shape
    Q, _, _, P, _ = loc.shape
    out = torch.zeros(Q, M, D, dtype=torch.float64)
    v = value.double()
    for q in range(Q):
        for m in range(M):
            for lv in range(L):
                for p in range(P):
                    px = float(loc[q, m, lv, p, 0]) * W - 0.5
                    py = float(loc[q, m, lv, p, 1]) * H - 0.5
                    x0, y0 = math.floor(px), math.floor(py)
                    acc = torch.zeros(D, dtype=torch.float64)
                    for yy, wy in ((y0, 1 - (py - y0)), (y0 + 1, py - y0)):
                        for xx, wx in ((x0, 1 - (px - x0)), (x0 + 1, px - x0)):
                            if 0 <= yy < H and 0 <= xx < W:
                                acc += wy * wx * v[lv, m, :, yy, xx]
                    out[q, m] += float(w[q, m, lv, p]) * acc
    return out.reshape(Q, M * D).float()


def test_deformable_sample_matches_explicit_bilinear():
    """The shared sampler with Scope's layout: the agents are the value levels (one batch row)."""
    from opencood_radar.models.fusion.deformable_attention import ms_deform_attn_sample

    torch.manual_seed(0)
    value = torch.randn(3, 2, 4, 5, 7)  # (agents, heads, D, H, W)
    loc = torch.rand(6, 2, 3, 2, 2) * 1.2 - 0.1  # (Q, M, agents, P, 2), some outside the map
    w = torch.rand(6, 2, 3, 2).flatten(2).softmax(-1).view(6, 2, 3, 2)
    got = ms_deform_attn_sample(list(value[:, None]), loc[None], w[None])[0]
    torch.testing.assert_close(got, _naive_sample(value, loc, w), atol=1e-5, rtol=1e-5)


def test_queries_are_the_confident_cells_at_least_min_queries():
    conf = torch.zeros(1, 2, 1, 2, 3)
    conf[0, 0, 0] = torch.tensor([[0.5, 0.0, 0.0], [0.0, 0.2, 0.0]])
    conf[0, 1, 0] = torch.tensor([[0.0, 0.0, 0.1], [0.0, 0.0, 0.0]])
    assert select_queries(conf, 0.15, 0).tolist() == [[True, False, False, False, True, False]]
    # at least 3 queries: the three highest summed scores (0.5, 0.2, 0.1)
    assert select_queries(conf, 0.15, 3).tolist() == [[True, False, True, False, True, False]]
    assert select_queries(conf, 0.9, 100).all()  # more than there are cells: all


def _cross(levels=3, seed=0):
    torch.manual_seed(seed)
    m = ConfidenceAwareCrossAgent(8, levels, heads=2, head_dim=4, points=2, mlp_dim=16, dropout=0.0,
                                  min_queries=0, query_threshold=0.5).eval()
    with torch.no_grad():  # leave the zero initialisation so that the queries steer the sampling
        for p in m.attn.parameters():
            p.add_(torch.randn_like(p) * 0.3)
    return m


def test_cross_agent_matches_a_per_query_reference():
    m = _cross()
    agents = torch.randn(1, 3, 8, 4, 5)
    present = torch.tensor([[True, True, False]])
    conf = torch.zeros(1, 3, 1, 4, 5)
    conf[0, 0, 0, 1, 2] = 0.9
    conf[0, 1, 0, 3, 4] = 0.7
    with torch.no_grad():
        out = m(agents, present, conf)
        a = m.attn
        src = m.norm(agents[0].flatten(2).transpose(1, 2))  # (L, HW, C)
        v = a.value_proj(src) * present[0].float()[:, None, None]
        v = v.view(3, 4, 5, a.M, a.D).permute(0, 3, 4, 1, 2)
        for (y, x) in ((1, 2), (3, 4)):
            q = agents[0, 0, :, y, x]
            pos = torch.tensor([x / 5, y / 4])
            qq = m.norm(q) + m.pos_embedding(pos)
            off = a.sampling_offsets(qq).view(1, a.M, 3, a.P, 2)
            w = a.attention_weights(qq).view(a.M, 3 * a.P).softmax(-1).view(1, a.M, 3, a.P)
            loc = pos + off / torch.tensor([5.0, 4.0])
            att = a.output_proj(_naive_sample(v, loc, w))[0]
            ref = q + att
            ref = ref + m.ffn(m.ffn_norm(ref))
            torch.testing.assert_close(out[0, :, y, x], ref, atol=1e-5, rtol=1e-5)
    # every other cell is the ego's own feature, untouched
    keep = torch.ones(4, 5, dtype=torch.bool)
    keep[1, 2] = keep[3, 4] = False
    assert torch.equal(out[0][:, keep], agents[0, 0][:, keep])


def test_gathered_and_dense_queries_agree():
    m = _cross(seed=2)
    agents = torch.randn(2, 3, 8, 4, 5)
    present = torch.tensor([[True, True, False], [True, False, False]])
    conf = torch.rand(2, 3, 1, 4, 5) * present[:, :, None, None, None]
    with torch.no_grad():
        gathered = m(agents, present, conf)
        m.dense_queries = True
        dense = m(agents, present, conf)
    torch.testing.assert_close(gathered, dense, atol=1e-5, rtol=1e-5)
    assert not torch.equal(gathered, agents[:, 0])  # some cells were selected and changed


def test_absent_agent_slots_change_nothing_and_collaborators_do():
    m = _cross(seed=1)
    agents = torch.randn(1, 3, 8, 4, 5)
    present = torch.tensor([[True, True, False]])
    conf = torch.full((1, 3, 1, 4, 5), 0.3)
    conf[:, 2] = 0
    with torch.no_grad():
        out = m(agents, present, conf)
        junk = agents.clone()
        junk[0, 2] = torch.randn(8, 4, 5) * 10
        assert torch.equal(m(junk, present, conf), out)
        # told that the first 2 slots are the agents, the absent slot is not sampled at all: the same result
        torch.testing.assert_close(m(junk, present, conf, lens=[2]), out)
        other = agents.clone()
        other[0, 1] = torch.randn(8, 4, 5)
        assert not torch.allclose(m(other, present, conf), out)


# -- importance-aware adaptive fusion -----------------------------------------------------------------------------

def test_importance_weights_are_the_softmax_of_the_smoothed_confidences():
    torch.manual_seed(0)
    psms = [torch.randn(2, 2, 3, 4) for _ in range(3)]
    w = importance_weights(psms, None)
    conf = torch.stack([p.sigmoid().max(1).values for p in psms], 1)
    torch.testing.assert_close(w, torch.exp(conf) / torch.exp(conf).sum(1, keepdim=True))
    k = torch.zeros(1, 1, 3, 3)
    k[0, 0, 1, 1] = 2.0  # a "smoothing" that doubles: weights from 2 * confidence
    torch.testing.assert_close(importance_weights(psms, k), torch.softmax(2 * conf, 1))
    feats = [torch.randn(2, 5, 3, 4) for _ in range(3)]
    fused = adaptive_fusion(feats, w)
    torch.testing.assert_close(fused, sum(w[:, s:s + 1] * feats[s] for s in range(3)))
    # equal confidences: the plain mean
    same = [psms[0]] * 3
    torch.testing.assert_close(adaptive_fusion(feats, importance_weights(same, None)), sum(feats) / 3)


# -- the detector ---------------------------------------------------------------------------------------------------

def test_forward_loss_backward_on_a_tiny_batch():
    torch.manual_seed(0)
    h = _hypes()
    model = create_model(h).train()
    batch = _batch(h, frames=2)
    out = model(batch)
    A = int(h["model"]["args"]["anchor_number"])
    assert out["psm"].shape == (2, A, 20, 40) and out["rm"].shape == (2, 7 * A, 20, 40)
    assert out["psm_single"].shape == (3, A, 20, 40)
    for k in ("psm_temporal", "psm_cross"):
        assert out[k].shape == (2, A, 20, 40)
    assert out["fusion_weights"].shape == (2, 3, 20, 40)
    torch.testing.assert_close(out["fusion_weights"].sum(1), torch.ones(2, 20, 40))
    loss = create_loss(h)(out, _labels(out))
    assert torch.isfinite(loss)
    loss.backward()
    grads = {n: p.grad for n, p in model.named_parameters()}
    for name in ("lidar.vfe", "backbone.blocks.0", "shrink", "head.cls_head", "temporal.gate_conv",
                 "temporal.U.i", "temporal.V.f", "temporal.b.o", "temporal.init_c", "temporal.compress",
                 "collaboration.fusers.0.attn.value_proj", "collaboration.fusers.2.attn.output_proj",
                 "collaboration.fusers.1.attn.sampling_offsets.bias", "collaboration.fusers.0.ffn"):
        got = [g for n, g in grads.items() if n.startswith(name)]
        assert got and any(g is not None and float(g.abs().sum()) > 0 for g in got), name
    # the positional embedding reaches the output only through the offset / weight projections, which start at 0
    # (Deformable DETR's initialisation): no gradient at the start, a gradient once they moved
    assert float(grads["collaboration.fusers.0.pos_embedding.weight"].abs().sum()) == 0
    with torch.no_grad():
        model.collaboration.fusers[0].attn.attention_weights.weight.normal_(0, 0.1)
    model.zero_grad()
    out = model(batch)
    create_loss(h)(out, _labels(out)).backward()
    assert float(model.collaboration.fusers[0].pos_embedding.weight.grad.abs().sum()) > 0


def test_history_changes_the_output_and_record_len_forms_agree():
    torch.manual_seed(0)
    h = _hypes()
    model = create_model(h).eval()
    batch = _batch(h)
    with torch.no_grad():
        a = model(batch)
        b2 = dict(batch, record_len=torch.tensor([2, 1]))
        b = model(b2)
        torch.testing.assert_close(a["psm"], b["psm"])
        moved = dict(batch)
        moved[HISTORY_KEY] = dict(batch[HISTORY_KEY])
        c = batch[HISTORY_KEY]["voxel_coords"].clone()
        c[:, 3] = (c[:, 3] + 7) % 80
        moved[HISTORY_KEY]["voxel_coords"] = c
        m = model(moved)
    assert not torch.allclose(a["psm"], m["psm"])
    torch.testing.assert_close(a["psm_single"], m["psm_single"])  # the single-agent maps ignore the history


def test_comm_volume_schema_and_lone_ego():
    torch.manual_seed(0)
    h = _hypes()
    model = create_model(h).eval()
    model.comm_threshold = 0.0  # every real cell is sent
    with torch.no_grad():
        out = model(_batch(h, record_len=(2, 1)))
    v = out["comm_volume"]
    for k in ("bytes_per_message", "bytes_per_frame", "log2_bytes_per_frame", "mbit_per_s", "sent_cells",
              "channels", "bytes_per_value", "modality", "rate_hz"):
        assert k in v, k
    C0 = int(h["model"]["args"]["base_bev_backbone"]["num_filters"][0])
    assert v["channels"] == C0 and v["modality"] == "lidar"
    assert v["sent_cells"].tolist() == [0.0, 20 * 40, 0.0]  # the egos (agents 0 and 2) send nothing
    assert v["bytes_per_frame"].tolist() == [20 * 40 * C0 * 4, 0.0]
    assert float(out["comm_rate"]) == 1.0
    model.comm_threshold = 1.0  # nothing is sent
    with torch.no_grad():
        out1 = model(_batch(h, record_len=(1,)))
        out2 = model(_batch(h, record_len=(2,)))
    assert out2["comm_volume"]["bytes_per_frame"].tolist() == [0.0] and float(out2["comm_rate"]) == 0.0
    assert out1["psm"].shape[0] == 1
    with pytest.raises(ModelConfigError, match=r"communication\.thre: expected a number in \[0, 1\]"):
        model.comm_threshold = 2.0


def test_collaborator_pose_is_warped():
    """With pairwise transforms (proj_first false) the collaborator's map is warped onto the ego grid: the
    cross-agent output differs from the identity-transform one."""
    torch.manual_seed(0)
    h = _hypes()
    model = create_model(h).eval()
    model.comm_threshold = 0.0
    b = _batch(h, record_len=(2,), proj_first=False)
    with torch.no_grad():
        a = model(b)
        ident = dict(b, pairwise_t_matrix=torch.eye(4).expand_as(b["pairwise_t_matrix"]).clone())
        c = model(ident)
    assert not torch.allclose(a["psm_cross"], c["psm_cross"])
    torch.testing.assert_close(a["psm_single"], c["psm_single"])


def test_missing_history_names_the_dataset_key():
    h = _hypes()
    model = create_model(h)
    b = make_batch(h, record_len=(1,), n_pillars=20)
    with pytest.raises(DataError, match=r"temporal: \{frames: K\}"):
        model(b)


@pytest.mark.parametrize("path, value, msg", [
    (("fusion_args", "multi_scale"), False, r"fusion_args\.multi_scale: .*expected true"),
    (("fusion_args", "in_channels"), 7, r"fusion_args\.in_channels: expected 32"),
    (("fusion_args", "fuser"), {}, r"fusion_args: unknown key\(s\) fuser"),
    (("fusion_args", "cross_agent", "heads"), 0, r"cross_agent\.heads: expected a positive integer"),
    (("fusion_args", "cross_agent", "dropout"), 1.5, r"cross_agent\.dropout: expected a number in \[0, 1\)"),
    (("fusion_args", "cross_agent", "dense_queries"), "yes", r"cross_agent\.dense_queries: expected true or false"),
    (("fusion_args", "temporal_fusion", "width"), 39, r"temporal_fusion\.width: 39"),
    (("fusion_args", "late_fusion", "gaussian_smooth", "k_size"), 4, r"late_fusion\.gaussian_smooth\.k_size"),
    (("fusion_args", "communication", "thre"), -1, r"communication\.thre: expected a number in \[0, 1\]"),
    (("attention",), {}, r"point_pillar_scope_radar\): unknown key\(s\) attention"),
])
def test_config_errors_name_the_key(path, value, msg):
    h = _hypes()
    node = h["model"]["args"]
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    with pytest.raises(ModelConfigError, match=msg):
        create_model(h)


def test_paper_grid_builds_with_the_official_sizes(capsys):
    h = load_hypes(shipped_hypes("opv2v_r")["scope_l"])
    m = create_model(h)
    n = sum(p.numel() for p in m.parameters())
    parts = {k: sum(p.numel() for p in getattr(m, k).parameters())
             for k in ("lidar", "backbone", "shrink", "temporal", "collaboration", "head")}
    with capsys.disabled():
        print(f"\nScope-L paper grid: {n:,} parameters; " + ", ".join(f"{k} {v:,}" for k, v in parts.items()))
    assert tuple(m.temporal.init_c.shape) == (64, 100, 352)  # the 704 x 200 padded grid at stride 2
    assert len(m.collaboration.fusers) == 3 and m.collaboration.fusers[0].attn.L == 5
    assert m.collaboration.fusers[2].attn.value_proj.in_features == 256
    assert sum(parts.values()) == n


def test_scope_lr_reads_the_radar_of_every_frame():
    torch.manual_seed(0)
    h = load_hypes(shipped_hypes("tiny")["scope_lr"])
    model = create_model(h).train()
    batch = _batch(h)
    assert "processed_radar_history" in batch
    out = model(batch)
    assert out["comm_volume"]["modality"] == "lidar+radar"
    create_loss(h)(out, _labels(out)).backward()
    assert float(sum(p.grad.abs().sum() for p in model.radar.parameters() if p.grad is not None)) > 0
    # the backbone reads LiDAR then radar channels
    assert model.backbone.input_channels == model.lidar.out_channels + model.radar.out_channels
    model.eval()
    with torch.no_grad():
        a = model(batch)
        moved = dict(batch)
        moved["processed_radar_history"] = dict(batch["processed_radar_history"])
        c = batch["processed_radar_history"]["voxel_coords"].clone()
        c[:, 2] = (c[:, 2] + 5) % 40
        moved["processed_radar_history"]["voxel_coords"] = c
        assert not torch.allclose(model(moved)["psm"], a["psm"])
    no_radar = dict(batch)
    no_radar.pop("processed_radar_history")
    with pytest.raises(DataError, match=r"processed_radar_history.*radar_pillar"):
        model(no_radar)


@pytest.mark.parametrize("geo", ["tiny", "opv2v_r"])
def test_scope_lr_differs_from_scope_l_only_in_the_radar(geo):
    def flat(d, p=""):
        out = {}
        for k, v in d.items():
            key = f"{p}.{k}" if p else str(k)
            out.update(flat(v, key) if isinstance(v, dict) else {key: v})
        return out

    a = flat(load_hypes(shipped_hypes(geo)["scope_l"]))
    b = flat(load_hypes(shipped_hypes(geo)["scope_lr"]))
    diff = {k for k in set(a) | set(b) if a.get(k) != b.get(k) and not k.startswith("__")}
    assert diff - {"name", "modality.radar"} == {k for k in diff if k.startswith("model.args.radar_pillar.")}
    assert "modality.radar" in diff and a["temporal.frames"] == b["temporal.frames"] == 1
