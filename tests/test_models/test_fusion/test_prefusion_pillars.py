"""Where2comm LRA: the pre-fusion gate (Eq. 6) applied per pillar and the single preallocated canvas give the
same outputs as the dense path (scatter per modality, torch.cat, F.pad, gate on the dense map)."""
import os

import pytest
import torch

from opencood_radar.config import load_hypes
from opencood_radar.models.bev import PointPillarScatter
from opencood_radar.models.fusion.collaborative_pipeline import scatter_pillars_into
from opencood_radar.testing.synthetic_batch import make_batch
from opencood_radar.registry import create_model

ROOT = os.path.join(os.path.dirname(__file__), "..", "..", "..", "hypes_yaml", "tiny")
TINY = [-32.0, -16.0, -4.0, 32.0, 16.0, 4.0]
PADDED = [-32.0, -16.0, -4.0, 30.4, 15.2, 4.0]  # 78 x 39 cells: not a multiple of the backbone strides (8)


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _replace_lists(node, table):
    """Every numeric list found in ``table`` (tuple -> list) is replaced, in every section of the hypes."""
    if isinstance(node, dict):
        for k, v in node.items():
            if isinstance(v, list) and all(isinstance(x, (int, float)) for x in v) and \
                    tuple(float(x) for x in v) in table:
                node[k] = list(table[tuple(float(x) for x in v)])
            else:
                _replace_lists(v, table)
    elif isinstance(node, list):
        for v in node:
            _replace_lists(v, table)


def _hypes(rng):
    h = load_hypes(os.path.join(ROOT, "where2comm_lra.yaml"))
    if rng != TINY:  # range and the scatter's grid_size (80 x 40 x 2 -> 78 x 39 x 2)
        _replace_lists(h, {tuple(TINY): rng, (80.0, 40.0, 2.0): [78, 39, 2]})
    return h


def _dense_reference(model, batch):
    """The dense path: one scattered BEV per modality, torch.cat, pipeline pads and gates the dense map."""
    record_len = batch["record_len"]
    n_cav = int(record_len.sum())
    S = torch.cat([b(batch, n_cav) for b in model.branches.values()], 1)
    r = batch["processed_radar"]
    M = model.doppler(r["voxel_features"], r["voxel_num_points"], r["voxel_coords"], n_cav)
    return model.pipeline(S, M, record_len, batch["pairwise_t_matrix"])


@pytest.mark.parametrize("rng", [TINY, PADDED], ids=["tiny", "padded"])
def test_per_pillar_gate_equals_dense_gate_same_weights(rng):
    torch.manual_seed(0)
    h = _hypes(rng)
    model = create_model(h).eval()
    assert model.pipeline.attention.pre is not None
    batch = make_batch(h, record_len=(2,), proj_first=False, seed=5)
    with torch.no_grad():
        at_zero = model(batch)["psm"]
        model.pipeline.attention.pre.gamma_raw.fill_(0.7)
        model.pipeline.attention.spatial.gamma_raw.fill_(0.3)
        out, ref = model(batch), _dense_reference(model, batch)
    for k in ("psm", "rm", "psm_single", "rm_single"):
        assert out[k].shape == ref[k].shape, k
        assert torch.allclose(out[k], ref[k], atol=1e-5, rtol=1e-5), (k, (out[k] - ref[k]).abs().max())
    assert torch.allclose(out["comm_rate"], ref["comm_rate"])
    # the gate is active at this gain (the comparison above could fail)
    assert not torch.allclose(out["psm"], at_zero, atol=1e-4)


def test_per_pillar_path_gradients_equal_dense_path():
    torch.manual_seed(1)
    h = _hypes(PADDED)
    model = create_model(h).eval()
    model.pipeline.attention.pre.gamma_raw.data.fill_(0.7)
    batch = make_batch(h, record_len=(2,), proj_first=False, seed=2)
    grads = []
    for fn in (model, lambda b: _dense_reference(model, b)):
        model.zero_grad()
        out = fn(batch)
        (out["psm"].square().mean() + out["rm"].abs().mean()).backward()
        grads.append({n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None})
    assert grads[0].keys() == grads[1].keys() and any("gamma_raw" in n for n in grads[0])
    for n in grads[0]:
        assert torch.allclose(grads[0][n], grads[1][n], atol=1e-5, rtol=1e-4), n


def test_scatter_into_one_canvas_equals_scatter_and_cat(monkeypatch):
    g = torch.Generator().manual_seed(0)
    nx, ny, nz, n = 10, 6, 2, 3
    parts, coords_all = [], []
    for C, k in ((5, 40), (3, 25)):
        flat = torch.randperm(n * nz * ny * nx, generator=g)[:k]
        c = torch.stack([flat // (nz * ny * nx), flat // (ny * nx) % nz, flat // nx % ny, flat % nx], 1).int()
        parts.append(torch.randn(k, C, generator=g))
        coords_all.append(c)
    ref = torch.cat([PointPillarScatter(f.shape[1], (nx, ny, nz))(f, c, n) for f, c in zip(parts, coords_all)], 1)
    canvas = torch.zeros(n, 8 * nz, ny + 2, nx + 6)  # padded canvas
    scatter_pillars_into(canvas, parts[0], coords_all[0], 0, nz)
    scatter_pillars_into(canvas, parts[1], coords_all[1], 5, nz)
    assert torch.equal(canvas[..., :ny, :nx], ref)
    assert canvas[..., ny:, :].abs().sum() == 0 and canvas[..., nx:].abs().sum() == 0
    bad = coords_all[1].clone()
    bad[0, 3] = nx + 6
    monkeypatch.setenv("OPENCOOD_RADAR_DEBUG", "1")  # value checks read the device: debug mode only
    with pytest.raises(ValueError, match="out of the canvas"):
        scatter_pillars_into(canvas, parts[1], bad, 5, nz)
    with pytest.raises(ValueError, match="do not fit"):
        scatter_pillars_into(canvas, parts[1], coords_all[1], 6, nz)


def test_pillar_write_values_and_gradients_equal_an_out_of_place_scatter():
    """scatter_pillars_into writes in place with its own backward (no whole-canvas copy): two modalities into one
    canvas give the values and pillar gradients of an out-of-place scatter (nz = 2, channel layout c * nz + z)."""
    from opencood_radar.models.fusion.collaborative_pipeline import scatter_pillars_into
    torch.manual_seed(0)
    n, nz, h, w, M = 2, 2, 6, 7, 15
    cells = torch.randperm(n * nz * h * w)[:M]
    coords = torch.stack([cells // (nz * h * w), (cells // (h * w)) % nz, (cells // w) % h, cells % w], 1)
    weights = torch.randn(n, 5 * nz, h, w)

    def run(in_place):
        pf1, pf2 = (torch.randn(M, k, generator=torch.Generator().manual_seed(k)).requires_grad_() for k in (3, 2))
        if in_place:
            out = scatter_pillars_into(scatter_pillars_into(torch.zeros(n, 5 * nz, h, w), pf1, coords, 0, nz),
                                       pf2, coords, 3, nz)
        else:
            ix = (coords[:, 0:1], None, coords[:, 1:2], coords[:, 2:3], coords[:, 3:4])
            ref = torch.zeros(n, 5, nz, h, w)
            ref = ref.index_put(ix[:1] + (torch.arange(3)[None],) + ix[2:], pf1)
            out = ref.index_put(ix[:1] + (torch.arange(3, 5)[None],) + ix[2:], pf2).view(n, 5 * nz, h, w)
        return out, torch.autograd.grad((out * weights).sum(), (pf1, pf2))

    (a, ga), (b, gb) = run(True), run(False)
    assert torch.equal(a, b) and all(torch.equal(x, y) for x, y in zip(ga, gb))
    assert int((a != 0).sum()) == M * 5  # every pillar's 5 channels written, nothing else
