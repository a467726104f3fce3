"""Mixed-sensor fleets through Where2comm-LR / -LRA: every missing-modality pattern runs forward + loss +
backward on the tiny simulated OPV2V-R set, an agent without radar has an empty Doppler mask, and a missing
sensor means zero features of that agent (the output equals the one of the same batch with that agent's
voxels removed by hand)."""
import pytest
import torch

from opencood_radar.config import load_hypes
from opencood_radar.config.hypes_files import resolve_hypes_path
from opencood_radar.registry import build_dataset, create_loss, create_model


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _hypes(name, root, fleet=None):
    h = load_hypes(resolve_hypes_path(f"tiny/{name}.yaml"))
    h["root_dir"] = str(root / "train")
    h["validate_dir"] = str(root / "test")
    if fleet is not None:
        h["fleet"] = fleet
    return h


def _collab_id(h):
    ds = build_dataset(h, visualize=False, train=False)
    scen = ds.scenarios[0]
    return ds, [c for c in scen.cavs if c != scen.cavs[0]][0]


def _patterns(collab):
    return {
        "ego_without_radar": ({"agents": {"ego": {"radar": False}}}, {"radar": [False, True], "lidar": [True, True]}),
        "collaborator_without_radar": ({"agents": {collab: {"radar": False}}},
                                       {"radar": [True, False], "lidar": [True, True]}),
        "collaborator_without_lidar": ({"agents": {collab: {"lidar": False}}},
                                       {"radar": [True, True], "lidar": [True, False]}),
        "nobody_with_radar": ({"default": {"radar": False}}, {"radar": [False, False], "lidar": [True, True]}),
    }


def _batch(h, idx=1):
    ds = build_dataset(h, visualize=False, train=False)
    return ds, ds.collate_batch_test([ds[idx]])["ego"]


@pytest.mark.parametrize("name", ["where2comm_lr", "where2comm_lra"])
@pytest.mark.parametrize("pattern", ["ego_without_radar", "collaborator_without_radar", "collaborator_without_lidar",
                                     "nobody_with_radar"])
def test_missing_modality_pattern_forward(name, pattern, tiny_opv2v):
    _, collab = _collab_id(_hypes(name, tiny_opv2v))
    fleet, want = _patterns(collab)[pattern]
    h = _hypes(name, tiny_opv2v, fleet)
    ds, batch = _batch(h)
    assert batch["record_len"].tolist() == [2]
    got = {k: v.tolist() for k, v in batch["modality_available"].items()}
    assert got == want
    # the agents without a sensor have no voxels of it
    for kind, key in (("lidar", "processed_lidar"), ("radar", "processed_radar")):
        agents = set(batch[key]["voxel_coords"][:, 0].tolist())
        for i, has in enumerate(want[kind]):
            assert (i in agents) == has, (kind, i, agents)
    torch.manual_seed(0)
    model = create_model(h).train()
    out = model(batch)
    for k in ("psm", "rm", "psm_single", "rm_single"):
        assert torch.isfinite(out[k]).all(), k
    assert "comm_volume" in out
    loss = create_loss(h)(out, batch["label_dict"])
    assert torch.isfinite(loss)
    loss.backward()
    # the Doppler mask of an agent without radar is empty
    r = batch["processed_radar"]
    with torch.no_grad():
        M = model.doppler(r["voxel_features"], r["voxel_num_points"], r["voxel_coords"], 2, r.get("voxel_dynamic"))
        M = M * batch["modality_available"]["radar"].float().view(-1, 1, 1, 1)
    for i, has in enumerate(want["radar"]):
        if not has:
            assert float(M[i].abs().sum()) == 0.0
    if not want["radar"][0]:
        assert float(out["doppler_mask"].abs().sum()) == 0.0
    else:  # the ego has radar and the tiny scene has movers: its mask is not empty
        assert float(out["doppler_mask"].sum()) > 0.0


@pytest.mark.parametrize("name", ["where2comm_lr", "where2comm_lra"])
def test_mask_equals_removing_the_voxels(name, tiny_opv2v):
    """A full batch with ``modality_available.radar = [True, False]`` gives the same outputs as the batch whose
    collaborator radar voxels were removed: the mask really zeroes that agent's radar features and mask."""
    h = _hypes(name, tiny_opv2v)
    _, full = _batch(h)
    assert full["modality_available"]["radar"].tolist() == [True, True]
    masked = dict(full, modality_available={"lidar": torch.tensor([True, True]), "radar": torch.tensor([True, False])})
    r = full["processed_radar"]
    keep = r["voxel_coords"][:, 0] == 0
    assert 0 < int(keep.sum()) < keep.numel()
    removed = dict(full, processed_radar={k: v[keep] for k, v in r.items()})
    torch.manual_seed(0)
    model = create_model(h).eval()
    with torch.no_grad():
        a, b, c = model(masked), model(removed), model(full)
    for k in ("psm", "rm", "psm_single"):
        assert torch.allclose(a[k], b[k], atol=1e-5), k
    assert not torch.allclose(a["psm_single"][1], c["psm_single"][1], atol=1e-5)  # the mask did change something


def test_modality_table_reaches_the_fuser(tiny_opv2v):
    """The fuser sees the per-agent (N, K) table built from ``modality_available`` (columns = branches)."""
    h = _hypes("where2comm_lra", tiny_opv2v)
    _, batch = _batch(h)
    batch = dict(batch, modality_available={"lidar": torch.tensor([True, False]), "radar": torch.tensor([False, True])})
    model = create_model(h).eval()
    seen = []
    for fuser in model.pipeline.fusion.fusers:
        orig = fuser.forward

        def spy(inputs, orig=orig):
            seen.append((inputs.modality.clone(), tuple(inputs.modality_names)))
            return orig(inputs)
        fuser.forward = spy
    with torch.no_grad():
        model(batch)
    assert seen
    table, names = seen[0]
    assert names == ("lidar", "radar")
    assert table.tolist() == [[True, False], [False, True]]


def test_wrong_length_is_named(tiny_opv2v):
    h = _hypes("where2comm_lr", tiny_opv2v)
    _, batch = _batch(h)
    bad = dict(batch, modality_available={"lidar": torch.tensor([True]), "radar": torch.tensor([True, True])})
    with pytest.raises(ValueError, match=r"modality_available.*lidar.*expected 2"):
        create_model(h).eval()(bad)


def test_point_pillar_radar_without_radar():
    """Single-vehicle PointPillarRadar: a sample flagged radar-less gets an empty Doppler mask and the output of
    the same batch without its radar voxels."""
    from opencood_radar.testing.synthetic_batch import make_batch

    h = load_hypes(resolve_hypes_path("tiny/pp_lr_a.yaml"))
    torch.manual_seed(0)
    model = create_model(h).eval()
    batch = make_batch(h, record_len=(1, 1), proj_first=True, n_pillars=200)
    r = batch["processed_radar"]
    keep = r["voxel_coords"][:, 0] == 0
    masked = dict(batch, modality_available={"lidar": torch.tensor([True, True]), "radar": torch.tensor([True, False])})
    removed = dict(batch, processed_radar={k: v[keep] for k, v in r.items()})
    with torch.no_grad():
        a, b = model(masked), model(removed)
    assert float(a["doppler_mask"][1].abs().sum()) == 0.0
    assert torch.allclose(a["psm"], b["psm"], atol=1e-5)

