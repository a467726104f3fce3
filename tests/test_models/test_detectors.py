"""Cooperative detectors built from the tiny hypes YAMLs through the registry (Where2comm L/LR/LRA, BM2CP LC/RC/RCA)."""
import copy
import os
import time
import warnings

import pytest
import torch

from opencood_radar.testing.synthetic_batch import make_batch  # noqa: E402

from opencood_radar.config import load_hypes  # noqa: E402
from opencood_radar.errors import ModelConfigError  # noqa: E402
from opencood_radar.registry import create_model  # noqa: E402

ROOT = os.path.join(os.path.dirname(__file__), "..", "..", "hypes_yaml")
W2C = ["where2comm_l", "where2comm_lr", "where2comm_lra"]
BM2CP = ["bm2cp_lc", "bm2cp_rc", "bm2cp_rca"]


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """The CI box shares 2 cores: intra-op threads only add contention at these sizes (restored after)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def hypes(name, geo="tiny"):
    return load_hypes(os.path.join(ROOT, geo, f"{name}.yaml"))


def _expected_hw(h):
    rng, vox = h["preprocess"]["cav_lidar_range"], h["preprocess"]["args"]["voxel_size"]
    s = h["postprocess"]["anchor_args"]["feature_stride"]
    return round((rng[4] - rng[1]) / vox[1]) // s, round((rng[3] - rng[0]) / vox[0]) // s


#: the Where2comm ablation-ladder rows and Table 4 baselines (docs/reproduce.md, docs/extending.md)
W2C_MORE = ["where2comm_lr_a", "where2comm_lr_vel_a", "where2comm_l_attfuse", "where2comm_lr_attfuse",
            "where2comm_lr_fcooper", "where2comm_lr_s_adafusion"]


@pytest.mark.parametrize("name", W2C + W2C_MORE + BM2CP)
def test_tiny_yaml_builds_and_trains_one_step(name):
    torch.manual_seed(0)
    h = hypes(name)
    model = create_model(h).train()
    batch = make_batch(h, record_len=(2, 1), proj_first=False, n_pillars=40)
    out = model(batch)
    H, W = _expected_hw(h)
    A = h["postprocess"]["anchor_args"]["num"]
    assert out["psm"].shape == (2, A, H, W) and out["rm"].shape == (2, 7 * A, H, W)
    assert out["comm_rate"].dim() == 0 and 0.0 <= float(out["comm_rate"]) <= 1.0
    assert ("doppler_mask" in out) == (h["model"]["args"].get("doppler_mask") is not None)
    if "doppler_mask" in out:
        rng, vox = h["preprocess"]["cav_lidar_range"], h["preprocess"]["args"]["voxel_size"]
        assert out["doppler_mask"].shape == (2, 1, round((rng[4] - rng[1]) / vox[1]), round((rng[3] - rng[0]) / vox[0]))
    (out["psm"].pow(2).mean() + out["rm"].pow(2).mean()).backward()
    first = next(iter(model.pipeline.backbone.parameters()))
    assert first.grad is not None and float(first.grad.abs().sum()) > 0
    for branch in getattr(model, "branches", {}).values() if hasattr(model, "branches") else [model.pillar]:
        g = [p.grad for p in branch.vfe.parameters() if p.grad is not None]
        assert g and sum(float(x.abs().sum()) for x in g) > 0
    if name.startswith("bm2cp"):
        assert float(sum(p.grad.abs().sum() for p in model.camera.parameters() if p.grad is not None)) > 0
    if name.endswith(("lra", "rca")):
        att = model.pipeline.attention
        for gate in (att.pre, att.channel, att.spatial):
            assert gate.gamma_raw.grad is not None  # the gains learn from g = 0 (straight-through gain)


@pytest.mark.parametrize("name", ["where2comm_lr"])  # BM2CP: adaptive threshold map, tests/test_models/test_bm2cp.py
def test_comm_rate_falls_as_threshold_rises(name):
    torch.manual_seed(0)
    h = hypes(name)
    model = create_model(h).eval()
    batch = make_batch(h, record_len=(3,), proj_first=True)
    rates = []
    with torch.no_grad():
        for thre in (0.0, 0.45, 0.5, 0.55, 1.0):
            model.pipeline.fusion.communication.thre = thre
            rates.append(float(model(batch)["comm_rate"]))
    assert all(0.0 <= r <= 1.0 for r in rates)
    assert all(a >= b for a, b in zip(rates, rates[1:])), rates
    assert rates[0] == pytest.approx(1.0) and rates[-1] == 0.0 and len(set(rates)) > 2


@pytest.mark.parametrize("plain, gated", [("where2comm_lr", "where2comm_lr_a"), ("bm2cp_rc", "bm2cp_rc_a")])
def test_gated_variant_at_zero_gain_equals_plain_variant_with_same_weights(plain, gated):
    """The gates are exactly the identity at gain 0: LR (RC) with its weights loaded into LR+A (RC+A, the ladder row
    that adds the attention alone) with every gain 0 gives the same output; a non-zero gain changes it (so the
    check can fail)."""
    torch.manual_seed(0)
    hp, hg = hypes(plain), hypes(gated)
    mp, mg = create_model(hp).eval(), create_model(hg).eval()
    missing, unexpected = mg.load_state_dict(mp.state_dict(), strict=False)
    assert not unexpected
    assert missing and all(k.startswith("pipeline.attention.") for k in missing)
    batch = make_batch(hp, record_len=(2,), proj_first=False, seed=3)
    with torch.no_grad():
        for m in mg.modules():  # every gain at 0 (the shipped tiny recipes start them at 1)
            if hasattr(m, "gamma_raw"):
                m.gamma_raw.fill_(0.0)
        op, og = mp(batch), mg(batch)
        for k in ("psm", "rm", "comm_rate", "doppler_mask"):
            assert torch.allclose(op[k], og[k], atol=1e-6), k
        mg.pipeline.attention.spatial.gamma_raw.fill_(0.5)
        mg.pipeline.attention.pre.gamma_raw.fill_(0.5)
        assert not torch.allclose(mg(batch)["psm"], op["psm"], atol=1e-4)


def test_single_cav_gives_zero_comm_rate():
    h = hypes("where2comm_l")
    out = create_model(h).eval()(make_batch(h, record_len=(1, 1)))
    assert float(out["comm_rate"]) == 0.0


@pytest.mark.parametrize("path, bad", [
    (("lidar_pilar",), {}),
    (("fusion_args", "comunication"), {"thre": 0.1}),
    (("attention", "spatial_atention"), {}),
])
def test_stray_key_is_rejected_naming_it(path, bad):
    args = copy.deepcopy(hypes("where2comm_lra")["model"]["args"])
    node = args
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = bad
    with pytest.raises(ModelConfigError, match=path[-1]):
        create_model({"model": {"core_method": "point_pillar_where2comm_radar", "args": args}})


def test_inconsistent_geometry_is_rejected():
    args = copy.deepcopy(hypes("where2comm_l")["model"]["args"])
    args["fusion_args"]["downsample_rate"] = 2
    with pytest.raises(ModelConfigError, match="downsample_rate"):
        create_model({"model": {"core_method": "point_pillar_where2comm_radar", "args": args}})
    args = copy.deepcopy(hypes("bm2cp_lc")["model"]["args"])
    args["img_params"]["grid_conf"]["xbound"] = [-40.0, 40.0, 0.8]
    with pytest.raises(ModelConfigError, match="xbound"):
        create_model({"model": {"core_method": "point_pillar_bm2cp_radar", "args": args}})
    args = copy.deepcopy(hypes("bm2cp_lc")["model"]["args"])
    args["attention"] = {"pre_fusion_gate": {"init_gamma": 0.0}}
    with pytest.raises(ModelConfigError, match="doppler_mask"):
        create_model({"model": {"core_method": "point_pillar_bm2cp_radar", "args": args}})


def test_missing_modality_in_batch_is_a_clear_error():
    h = hypes("where2comm_lr")
    batch = make_batch(h)
    del batch["processed_radar"]
    with pytest.raises(KeyError, match="processed_radar"):
        create_model(h)(batch)


@pytest.mark.parametrize("name", ["where2comm_lra", "bm2cp_rca"])
def test_real_dataset_batch_trains(name, tiny_opv2v):
    """The tiny synthetic OPV2V-R through RadarIntermediateFusionDataset -> model -> point_pillar_loss."""
    from opencood_radar.registry import build_dataset, create_loss

    h = hypes(name)
    h["root_dir"] = str(tiny_opv2v / "train")
    h["validate_dir"] = str(tiny_opv2v / "test")
    ds = build_dataset(h, visualize=False, train=True)
    batch = ds.collate_batch_train([ds[0], ds[1]])["ego"]
    torch.manual_seed(0)
    model = create_model(h).train()
    out = model(batch)
    assert out["psm"].shape[-2:] == batch["label_dict"]["pos_equal_one"].shape[1:3]
    loss = create_loss(h)(out, batch["label_dict"])
    assert torch.isfinite(loss)
    loss.backward()


@pytest.mark.slow
@pytest.mark.parametrize("name", ["where2comm_lra", "bm2cp_rca"])
def test_paper_grid_forward_two_cavs(name):
    torch.manual_seed(0)
    h = hypes(name, "opv2v_r")
    model = create_model(h).eval()
    batch = make_batch(h, record_len=(2,), proj_first=False, n_pillars=2000)
    t0 = time.perf_counter()
    with torch.no_grad():
        out = model(batch)
    print(f"{name} paper grid forward, 2 CAVs: {time.perf_counter() - t0:.2f} s")
    assert out["psm"].shape == (1, 2) + _expected_hw(h)
    assert torch.isfinite(out["psm"]).all() and 0.0 <= float(out["comm_rate"]) <= 1.0


@pytest.mark.parametrize("mode", ["ATTEN", "MAX"])
def test_single_scale_variant_builds_and_runs(mode):
    h = hypes("where2comm_lr")
    fa = h["model"]["args"]["fusion_args"]
    fa["multi_scale"], fa["downsample_rate"], fa["agg_operator"] = False, 2, {"mode": mode}
    fa.pop("fuser")  # the old schema alone (still accepted)
    out = create_model(h).eval()(make_batch(h, record_len=(3,), proj_first=False))
    assert out["psm"].shape == (1, 2) + _expected_hw(h) and 0.0 <= float(out["comm_rate"]) <= 1.0


@pytest.mark.parametrize("variant", ["pp_l", "pp_lr_a_vel_temp"])
def test_pointpillar_checkpoint_of_the_earlier_release_loads_by_name(variant):
    """A PointPillarRadar checkpoint with the names of the release before the shared pillar branches
    (``lidar_vfe.*``, ``channel_gate.*``, ...; the key list of ``fixtures/pp_legacy_state_dict_keys.yaml`` was
    written by that release's code) loads into today's model with one FutureWarning and every tensor in place."""
    import yaml

    from opencood_radar.config.hypes_files import shipped_hypes

    with open(os.path.join(os.path.dirname(__file__), "fixtures", "pp_legacy_state_dict_keys.yaml")) as fh:
        legacy = yaml.safe_load(fh)[variant]
    h = load_hypes(shipped_hypes("tiny")[variant])
    torch.manual_seed(0)
    src = create_model(h)
    sd = src.state_dict()
    assert [list(t.shape) for t in sd.values()] == [s for _, s in legacy]  # same modules, in the same order
    old_format = {k: (t + 0.5 if t.is_floating_point() else t + 1) for (k, _), t in zip(legacy, sd.values())}
    assert any(k.startswith(("lidar_vfe.", "channel_gate.")) for k in old_format)
    torch.manual_seed(1)
    dst = create_model(h)
    with pytest.warns(FutureWarning, match="names of an earlier release"):
        dst.load_state_dict(old_format)  # strict: every key found
    for (k, t), v in zip(dst.state_dict().items(), old_format.values()):
        assert torch.equal(t, v), k
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        dst.load_state_dict(sd)  # today's names: no warning
