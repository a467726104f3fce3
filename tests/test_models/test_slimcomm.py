"""SlimComm (Doppler-guided sparse queries, multi-scale gated deformable attention): the pure-torch deformable
attention against a naive loop, query selection, the sparse message (only the queries reach the ego), the volume,
gradients, a training step, config errors."""
import copy
import math

import pytest
import torch

from opencood_radar.testing.synthetic_batch import make_batch, pose_matrix
from opencood_radar.config import load_hypes
from opencood_radar.errors import ModelConfigError
from opencood_radar.config.hypes_files import shipped_hypes
from opencood_radar.models.fusion.deformable_attention import (deformable_sampling_locations, ms_deform_attn_sample,
                                                               reference_points)
from opencood_radar.models.slimcomm import (bilinear_gather, cells_to_metres, message_volume, metres_to_cells,
                                            receive_queries, reference_score, select_reference_queries,
                                            transform_positions)
from opencood_radar.registry import create_loss, create_model

TINY = shipped_hypes("tiny")["slimcomm_lr"]


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _hypes():
    return copy.deepcopy(load_hypes(TINY))


def _model(h=None, seed=0):
    torch.manual_seed(seed)
    return create_model(h or _hypes())


def _labels(out, seed=0):
    g = torch.Generator().manual_seed(seed)
    B, A, H, W = out["psm"].shape
    pos = (torch.rand(B, H, W, A, generator=g) > 0.99).float()
    return {"pos_equal_one": pos, "neg_equal_one": 1 - pos, "targets": torch.randn(B, H, W, 7 * A, generator=g) * 0.3}


# -- deformable attention ---------------------------------------------------------------------------------------

def _naive_bilinear(v, x, y):
    """v (D, H, W); (x, y) normalised in [0, 1] -> (D,), align_corners=False, zeros outside."""
    D, H, W = v.shape
    px, py = x * W - 0.5, y * H - 0.5
    x0, y0 = math.floor(px), math.floor(py)
    out = torch.zeros(D, dtype=torch.float64)
    for xi, yi in ((x0, y0), (x0 + 1, y0), (x0, y0 + 1), (x0 + 1, y0 + 1)):
        wgt = (1 - abs(px - xi)) * (1 - abs(py - yi))
        if 0 <= xi < W and 0 <= yi < H:
            out += wgt * v[:, yi, xi].double()
    return out


def test_deformable_attention_equals_a_naive_per_point_loop():
    g = torch.Generator().manual_seed(0)
    P, Q, M, D, K = 2, 3, 2, 3, 2
    shapes = [(4, 5), (2, 3)]
    values = [torch.randn(P, M, D, h, w, generator=g) for h, w in shapes]
    loc = torch.rand(P, Q, M, len(shapes), K, 2, generator=g) * 1.4 - 0.2  # some samples outside the map
    wts = torch.softmax(torch.randn(P, Q, M, len(shapes) * K, generator=g), -1).view(P, Q, M, len(shapes), K)
    got = ms_deform_attn_sample(values, loc, wts)
    assert got.shape == (P, Q, M * D)
    want = torch.zeros(P, Q, M, D, dtype=torch.float64)
    for p in range(P):
        for q in range(Q):
            for m in range(M):
                for l in range(len(shapes)):
                    for k in range(K):
                        x, y = float(loc[p, q, m, l, k, 0]), float(loc[p, q, m, l, k, 1])
                        want[p, q, m] += float(wts[p, q, m, l, k]) * _naive_bilinear(values[l][p, m], x, y)
    torch.testing.assert_close(got.double(), want.reshape(P, Q, M * D), atol=1e-5, rtol=1e-5)


def test_zero_offsets_sample_exactly_the_reference_cell():
    g = torch.Generator().manual_seed(1)
    P, M, D, H, W = 1, 2, 4, 3, 5
    v = torch.randn(P, M, D, H, W, generator=g)
    ref = reference_points(H, W, "cpu")  # (H*W, 2) cell centres
    off = torch.zeros(P, H * W, M, 1, 1, 2)
    loc = deformable_sampling_locations(ref, off, [(H, W)])
    out = ms_deform_attn_sample([v], loc, torch.ones(P, H * W, M, 1, 1))
    want = v.reshape(P, M, D, H * W).permute(0, 3, 1, 2).reshape(P, H * W, M * D)
    torch.testing.assert_close(out, want, atol=1e-6, rtol=0)
    # an offset of one cell of the level moves the sample to the neighbour exactly
    off[..., 0] = 1.0
    loc = deformable_sampling_locations(ref, off, [(H, W)])
    out = ms_deform_attn_sample([v], loc, torch.ones(P, H * W, M, 1, 1)).view(P, H, W, M * D)
    torch.testing.assert_close(out[:, :, :-1], want.view(P, H, W, M * D)[:, :, 1:], atol=1e-6, rtol=0)
    assert out[:, :, -1].abs().max() < 0.5 * want.abs().max()  # the last column reads half the zero padding


# -- queries -----------------------------------------------------------------------------------------------------

def test_query_selection_picks_dynamic_or_confident_cells_within_its_budget():
    H, W = 4, 6
    conf = torch.zeros(2, 1, H, W)
    dyn = torch.zeros(2, 1, H, W)
    conf[0, 0, 1, 2] = 0.9   # confident
    conf[0, 0, 3, 4] = 0.3   # confident (above 0.2)
    conf[0, 0, 0, 0] = 0.15  # below conf_thre: not a candidate
    dyn[0, 0, 2, 1] = 0.8    # dynamic
    dyn[0, 0, 0, 4] = 0.4    # below dyn_thre
    conf[1] = 0.5            # agent 1: every cell confident, one padded column excluded
    s = reference_score(conf, dyn, conf_thre=0.2, dyn_thre=0.5)
    pos, valid, idx = select_reference_queries(s, k=5, valid_hw=(H, W - 1))
    assert pos.shape == (2, 5, 2) and valid.shape == (2, 5)
    # agent 0: exactly the three candidates, ranked by max(C, D), then two empty slots
    assert valid[0].tolist() == [True, True, True, False, False]
    assert [tuple(int(v) for v in p) for p in pos[0, :3]] == [(2, 1), (1, 2), (4, 3)]  # (x, y)
    # agent 1: the budget caps it, nothing from the padded column x = W - 1
    assert bool(valid[1].all()) and int(pos[1, :, 0].max()) <= W - 2
    # a budget larger than the grid is cut to the grid
    pos, valid, _ = select_reference_queries(s, k=1000, valid_hw=(H, W))
    assert pos.shape[1] == H * W


def test_bilinear_gather_is_exact_at_cells_and_linear_between():
    f = torch.arange(12.0).view(1, 1, 3, 4)
    p = torch.tensor([[[1.0, 2.0], [1.5, 0.0], [3.0, 2.5], [-1.0, 0.0]]])
    out = bilinear_gather(f, p)[0, :, 0]
    assert out.tolist() == [9.0, 1.5, 11.0 * 0.5, 0.0]


def test_positions_are_moved_into_the_ego_frame():
    origin, cell = (-32.0, -16.0), (1.6, 1.6)
    c = torch.tensor([[[10.0, 5.0]]])
    xy = cells_to_metres(c, origin, cell)
    torch.testing.assert_close(xy, torch.tensor([[[-32 + 10.5 * 1.6, -16 + 5.5 * 1.6]]]))
    T = pose_matrix(3.2, -1.6, 90.0)[None]  # sender -> ego
    moved = transform_positions(xy, T)
    x, y = float(xy[0, 0, 0]), float(xy[0, 0, 1])
    torch.testing.assert_close(moved, torch.tensor([[[-y + 3.2, x - 1.6]]]))
    torch.testing.assert_close(metres_to_cells(xy, origin, cell), c)
    # received queries land on their nearest cell, averaged; outside / invalid ones are dropped
    feats = torch.tensor([[[1.0], [3.0], [5.0], [7.0]]])
    cells = torch.tensor([[[1.2, 0.9], [0.8, 1.1], [9.0, 0.0], [0.0, 0.0]]])
    valid = torch.tensor([[True, True, True, False]])
    m, occ = receive_queries(feats, cells, valid, (3, 4), (3, 4))
    assert m[0, 0].tolist() == [[0, 0, 0, 0], [0, 2.0, 0, 0], [0, 0, 0, 0]]
    assert occ.sum() == 1


# -- the sparse message ------------------------------------------------------------------------------------------

def _footprint(model, state, row):
    """Query-grid cells the sender `row` reads to build its message: the reference cells, the 2 x 2 cells around
    each first-stage probe and around each exploratory query."""
    msg = model.make_message(state)
    cells = metres_to_cells(msg.positions[row], model.bev_origin, model.query_cell)
    K = model.query_cfg["num_reference"]
    K = min(K, cells.shape[0])
    ref = cells[:K][None]
    f_ref = bilinear_gather(state["F0"][row:row + 1], ref)
    d1, _ = model.explore.two_stage_offset(state["F0"][row:row + 1], ref, f_ref)
    probes = (ref[:, :, None, :] + d1).reshape(-1, 2)
    used = set()
    for p in torch.cat([cells, probes]):
        x0, y0 = int(math.floor(float(p[0]))), int(math.floor(float(p[1])))
        for dx in (0, 1):
            for dy in (0, 1):
                used.add((x0 + dx, y0 + dy))
    return used, msg


def test_the_ego_receives_only_the_query_features():
    """Changing a collaborator's query-grid map outside what its message reads leaves the ego's output as it is;
    changing it at its queries changes it."""
    h = _hypes()
    model = _model(h).eval()
    batch = make_batch(h, record_len=(2,), proj_first=False, n_pillars=40, seed=3)
    with torch.no_grad():
        state = model.encode(batch)
        used, msg = _footprint(model, state, 1)
        base = model.fuse(state, msg, batch["pairwise_t_matrix"])["psm"]
        H0, W0 = state["F0"].shape[-2:]
        free = [(x, y) for y in range(H0) for x in range(W0) if (x, y) not in used]
        assert len(free) > 0.5 * H0 * W0 and int(msg.valid[1].sum()) > 0
        st = dict(state)
        st["F0"] = state["F0"].clone()
        for x, y in free:
            st["F0"][1, :, y, x] += 100.0
        same = model.fuse(st, model.make_message(st), batch["pairwise_t_matrix"])["psm"]
        assert torch.equal(same, base)
        # the ego's own map is untouched by the collaborator's, the message is what changes the output
        st["F0"] = state["F0"].clone()
        for x, y in used:
            if 0 <= x < W0 and 0 <= y < H0:
                st["F0"][1, :, y, x] += 100.0
        diff = model.fuse(st, model.make_message(st), batch["pairwise_t_matrix"])["psm"]
        assert (diff - base).abs().max() > 1e-3


def test_lone_ego_output_is_its_single_agent_output():
    model = _model().eval()
    batch = make_batch(_hypes(), record_len=(1,), n_pillars=40)
    with torch.no_grad():
        out = model(batch)
    torch.testing.assert_close(out["psm"], out["psm_single"])
    assert float(out["comm_volume"]["bytes_per_frame"][0]) == 0.0 and float(out["comm_rate"]) == 0.0


# -- volume ------------------------------------------------------------------------------------------------------

def test_comm_volume_of_a_known_case():
    valid = torch.zeros(5, 10, dtype=torch.bool)
    valid[0] = True          # an ego: never counted
    valid[1, :7] = True      # collaborator of sample 0: 7 queries
    valid[2, :3] = True      # collaborator of sample 0: 3 queries
    valid[4, :5] = True      # collaborator of sample 1: 5 queries
    vol = message_volume(valid, 64, 4, [3, 2])
    # each query: 64 feature values + 2 position values, fp32
    assert vol["bytes_per_message"].tolist() == [0.0, 7 * 66 * 4, 3 * 66 * 4, 0.0, 5 * 66 * 4]
    assert vol["bytes_per_frame"].tolist() == [2640.0, 1320.0]
    assert vol["log2_bytes_per_frame"][0].item() == pytest.approx(math.log2(2640))
    assert vol["mbit_per_s"][0].item() == pytest.approx(2640 * 8 * 10 / 1e6)
    assert vol["channels"] == 66 and vol["feature_channels"] == 64 and vol["sent_cells"].tolist() == [0, 7, 3, 0, 5]


def test_model_volume_counts_the_sent_queries():
    h = _hypes()
    model = _model(h).eval()
    batch = make_batch(h, record_len=(2, 1), n_pillars=40)
    with torch.no_grad():
        out = model(batch)
    v = out["comm_volume"]
    sent = int(out["query_valid"][1].sum())
    q = h["model"]["args"]["queries"]
    assert 0 < sent <= q["num_reference"] * (1 + q["num_exploratory"])
    assert v["bytes_per_message"].tolist() == [0.0, sent * (16 + 2) * 4.0, 0.0]
    assert v["bytes_per_frame"].tolist() == [sent * 72.0, 0.0] and v["modality"] == "lidar+radar"
    assert float(out["comm_rate"]) == pytest.approx(sent / (40 * 20))


# -- training ----------------------------------------------------------------------------------------------------

def test_forward_loss_backward_and_gradients_reach_the_offsets_and_weights():
    h = _hypes()
    model = _model(h).train()
    batch = make_batch(h, record_len=(2, 1), proj_first=False, n_pillars=40)
    out = model(batch)
    assert out["psm"].shape == (2, 2, 20, 40) and out["rm"].shape == (2, 14, 20, 40)
    assert out["psm_single"].shape == (3, 2, 20, 40) and out["dynamic_map"].shape == (2, 1, 20, 40)
    loss = create_loss(h)(out, _labels(out))
    assert torch.isfinite(loss)
    loss.backward()
    for l, attn in enumerate(model.fusion.attn):
        assert attn.sampling_offsets.weight.grad.abs().sum() > 0, l
        assert attn.attention_weights.weight.grad.abs().sum() > 0, l
    assert model.fusion.value_proj[0].weight.grad.abs().sum() > 0
    assert model.fusion.gate[0].weight.grad.abs().sum() > 0
    assert model.explore.stage1[-1].weight.grad.abs().sum() > 0  # the first-stage offset of the exploratory queries
    assert model.explore.stage2[-1].weight.grad.abs().sum() > 0  # the second stage
    for name, p in model.named_parameters():
        assert p.grad is None or torch.isfinite(p.grad).all(), name


def test_record_len_list_or_tensor_give_the_same_output():
    h = _hypes()
    model = _model(h).eval()
    batch = make_batch(h, record_len=(2, 1), proj_first=False, n_pillars=40)
    with torch.no_grad():
        a = model(dict(batch, record_len=[2, 1]))["psm"]
        b = model(dict(batch, record_len=torch.tensor([2, 1])))["psm"]
    torch.testing.assert_close(a, b)


@pytest.mark.parametrize("voxelize_on", ["dataset", "device"])
def test_dataset_batch_trains_one_step(tiny_opv2v, voxelize_on):
    from opencood_radar.registry import build_dataset

    h = _hypes()
    h["root_dir"] = h["validate_dir"] = str(tiny_opv2v / "train")
    h["preprocess"]["args"]["voxelize_on"] = voxelize_on
    ds = build_dataset(h, visualize=False, train=True)
    batch = ds.collate_batch_train([ds[0], ds[1]])["ego"]
    model = _model(h).train()
    out = model(batch)
    loss = create_loss(h)(out, batch["label_dict"])
    assert torch.isfinite(loss)
    loss.backward()
    assert model.fusion.attn[0].sampling_offsets.weight.grad is not None


# -- config ------------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("mutate, message", [
    (lambda a: a["queries"].update(num_refs=3), "model.args.queries: unknown key(s) num_refs"),
    (lambda a: a["queries"].update(num_reference=0), "model.args.queries.num_reference"),
    (lambda a: a["queries"].update(conf_thre=1.5), "model.args.queries.conf_thre"),
    (lambda a: a["queries"].update(num_exploratory=-1), "model.args.queries.num_exploratory"),
    (lambda a: a["fusion"].update(embed_dims=15), "model.args.fusion.embed_dims"),
    (lambda a: a["fusion"].update(heads=2), "model.args.fusion: unknown key(s) heads"),
    (lambda a: a["fusion"].pop("num_points"), "model.args.fusion: missing required key(s) num_points"),
    (lambda a: a["fusion"].update(bytes_per_value=0), "model.args.fusion.bytes_per_value"),
    (lambda a: a.update(radar_pillar=None), "model.args.radar_pillar"),
    (lambda a: a.pop("queries"), "missing required key(s) queries"),
    (lambda a: a.update(comm_threshold=0.1), "unknown key(s) comm_threshold"),
])
def test_config_errors_name_the_key(mutate, message):
    h = _hypes()
    mutate(h["model"]["args"])
    with pytest.raises(ModelConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        create_model(h)


def test_paper_yaml_builds_at_the_paper_grid():
    h = load_hypes(shipped_hypes("opv2v_r")["slimcomm_lr"])
    model = create_model(h)
    assert model.grid_size == [700, 200, 2] and model.pad_multiple == 8
    assert model.backbone.level_channels == [64, 128, 256] and model.backbone.out_channels == 384
    assert model.query_cell == (0.8, 0.8) and model.message_channels == 64
