"""AttFuse w/MDD (LiDAR-radar, V2X-R's diffusion denoiser): schedule closed forms, the reverse step, the AttFuse
backbone's attention, the detector in training (clean LiDAR target) and evaluation, config errors, device safety."""
import copy
import math

import numpy as np
import pytest
import torch

from opencood_radar.testing.synthetic_batch import make_batch
from opencood_radar.config import load_hypes
from opencood_radar.errors import DataError, ModelConfigError
from opencood_radar.config.hypes_files import shipped_hypes
from opencood_radar.loss.point_pillar_loss import PointPillarLoss
from opencood_radar.loss.point_pillar_loss_mdd import feature_loss, feature_loss_weight
from opencood_radar.models.bev.att_bev_backbone import AttBEVBackbone
from opencood_radar.models.bev.build_bev_backbone import build_bev_backbone
from opencood_radar.models.mdd import CondDiffDenoise, DiffusionSchedule
from opencood_radar.registry import create_loss, create_model

TINY = shipped_hypes("tiny")["attfuse_lr_mdd"]


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _hypes():
    return copy.deepcopy(load_hypes(TINY))


def _batch(h, record_len=(2, 1), clean=True, seed=0):
    b = make_batch(h, record_len=record_len, n_pillars=40, seed=seed)
    if clean:
        b["processed_de_lidar"] = make_batch(h, record_len=record_len, n_pillars=40, seed=seed + 100)["processed_lidar"]
    return b


def _labels(out, seed=0):
    g = torch.Generator().manual_seed(seed)
    B, A, H, W = out["psm"].shape
    pos = (torch.rand(B, H, W, A, generator=g) > 0.99).float()
    return {"pos_equal_one": pos, "neg_equal_one": 1 - pos, "targets": torch.randn(B, H, W, 7 * A, generator=g) * 0.3}


# -- schedule --------------------------------------------------------------------------------------------------

def test_schedule_buffers_match_closed_forms():
    T, b0, b1 = 5, 5e-3, 5e-2
    s = DiffusionSchedule(T, b0, b1)
    betas = [(math.sqrt(b0) + t / (T - 1) * (math.sqrt(b1) - math.sqrt(b0))) ** 2 for t in range(T)]
    ac, prod = [], 1.0
    for b in betas:
        prod *= 1.0 - b
        ac.append(prod)
    ac_prev = [1.0] + ac[:-1]
    var = [betas[t] * (1 - ac_prev[t]) / (1 - ac[t]) for t in range(T)]
    want = {
        "betas": betas, "alphas_cumprod": ac, "alphas_cumprod_prev": ac_prev,
        "sqrt_alphas_cumprod": [math.sqrt(a) for a in ac], "sqrt_one_minus_alphas_cumprod": [math.sqrt(1 - a) for a in ac],
        "posterior_variance": var, "posterior_log_variance_clipped": [math.log(max(v, 1e-20)) for v in var],
        "posterior_mean_coef1": [betas[t] * math.sqrt(ac_prev[t]) / (1 - ac[t]) for t in range(T)],
        "posterior_mean_coef2": [(1 - ac_prev[t]) * math.sqrt(1 - betas[t]) / (1 - ac[t]) for t in range(T)],
    }
    for name, w in want.items():
        got = getattr(s, name)
        assert got.dtype == torch.float32 and got.shape == (T,)
        np.testing.assert_allclose(got.numpy(), np.array(w), rtol=1e-6, atol=1e-9, err_msg=name)
    assert betas[0] == pytest.approx(b0) and betas[-1] == pytest.approx(b1)
    assert s.posterior_variance[0] == 0 and s.posterior_log_variance_clipped[0] == pytest.approx(math.log(1e-20))
    assert set(dict(s.named_buffers())) == set(want)


def test_q_sample_has_the_closed_form_mean_and_variance():
    s = DiffusionSchedule(4, 5e-3, 5e-2)
    torch.manual_seed(0)
    x0 = torch.full((2, 1, 300, 300), 2.0)
    t = torch.tensor([3, 1])
    xt = s.q_sample(x0, t, torch.randn_like(x0))
    for i, ti in enumerate(t.tolist()):
        a = float(s.alphas_cumprod[ti])
        assert xt[i].mean().item() == pytest.approx(math.sqrt(a) * 2.0, abs=0.01)
        assert xt[i].var().item() == pytest.approx(1.0 - a, rel=0.02)


def test_posterior_mean_and_variance_equal_the_bayes_product_by_hand():
    """q(x_{t-1} | x_t, x_0) from the product of q(x_{t-1} | x_0) = N(sqrt(ab') x0, 1 - ab') and q(x_t | x_{t-1}) =
    N(sqrt(a) x_{t-1}, b): precision 1 / (1 - ab') + a / b, mean = var (sqrt(ab') x0 / (1 - ab') + sqrt(a) x_t / b)."""
    s = DiffusionSchedule(3, 5e-3, 5e-2)
    x0, xt = torch.tensor([[0.7], [-1.3]]), torch.tensor([[0.2], [2.5]])
    t = torch.tensor([2, 1])
    mean, var, logvar = s.q_posterior(x0, xt, t)
    for i, ti in enumerate(t.tolist()):
        b = float(s.betas[ti])
        a, abp = 1 - b, float(s.alphas_cumprod_prev[ti])
        v = 1.0 / (1.0 / (1 - abp) + a / b)
        m = v * (math.sqrt(abp) * x0[i, 0].item() / (1 - abp) + math.sqrt(a) * xt[i, 0].item() / b)
        assert mean[i, 0].item() == pytest.approx(m, rel=1e-5)
        assert var[i, 0].item() == pytest.approx(v, rel=1e-5)
        assert logvar[i, 0].item() == pytest.approx(math.log(v), rel=1e-5)


def _tiny_mdd(T=3, c=8, cr=4):
    cfg = {"model": {"in_channels": c, "out_ch": c, "ch": 8, "ch_mult": [1, 1], "num_res_blocks": 1},
           "diffusion": {"num_diffusion_timesteps": T}}
    return CondDiffDenoise.from_config(cfg, c, cr)


def test_p_sample_is_posterior_mean_plus_scaled_noise_of_the_x0_estimate():
    m = _tiny_mdd()
    x0_hat = torch.full((2, 8, 4, 6), 0.5)
    m.predict_x0 = lambda cond, x, t: x0_hat  # the x_0 parameterisation: the network's output is x0_hat
    xt = torch.randn(2, 8, 4, 6)
    t = torch.tensor([2, 1])
    torch.manual_seed(5)
    got = m.p_sample(torch.zeros(2, 4, 4, 6), xt, t)
    torch.manual_seed(5)
    z = torch.randn_like(xt)
    s = m.schedule
    c1, c2 = s.posterior_mean_coef1[t].view(2, 1, 1, 1), s.posterior_mean_coef2[t].view(2, 1, 1, 1)
    std = s.posterior_variance[t].sqrt().view(2, 1, 1, 1)
    torch.testing.assert_close(got, c1 * x0_hat + c2 * xt + std * z)


def test_chain_ends_with_the_x0_estimate_at_step_zero_and_visits_every_step():
    m = _tiny_mdd(T=4)
    seen = []
    unet = m.denoiser

    def spy(x, t):
        seen.append(t.tolist())
        return unet.__class__.forward(unet, x, t)

    m.denoiser.forward = spy
    torch.manual_seed(0)
    lid, rad = torch.randn(2, 8, 4, 6), torch.randn(2, 4, 4, 6)
    out = m(lid, rad)
    assert seen == [[3, 3], [2, 2], [1, 1], [0, 0]]
    assert out.shape == lid.shape and torch.isfinite(out).all()


def test_unet_rejects_a_map_it_cannot_downsample():
    m = _tiny_mdd()
    with pytest.raises(ValueError, match="multiples of 2"):
        m(torch.randn(1, 8, 5, 6), torch.randn(1, 4, 5, 6))


# -- AttFuse backbone -------------------------------------------------------------------------------------------

BB = {"layer_nums": [1, 1], "layer_strides": [2, 2], "num_filters": [8, 16], "upsample_strides": [1, 2],
      "num_upsample_filter": [8, 8]}


def test_att_backbone_equals_base_backbone_for_a_lone_ego_and_fuses_by_ego_row_attention():
    torch.manual_seed(0)
    att = AttBEVBackbone.from_config(dict(BB, compression=0), 6).eval()
    base = build_bev_backbone(BB, 6).eval()
    base.load_state_dict(att.state_dict())  # same parameter names: the fusion has no parameters
    x = torch.randn(3, 6, 8, 12)
    with torch.no_grad():
        torch.testing.assert_close(att(x[2:], [1]), base(x[2:]))
        levels = att.forward_levels(x)
        fused = att.fuse_levels(levels, [2, 1])
        for f, lv in zip(fused, levels):
            a = lv[:2]  # sample 0: agents 0 (ego) and 1; OpenCOOD's self-attention, row of the ego
            C = a.shape[1]
            q = a.flatten(2).permute(2, 0, 1)  # (cells, agents, C)
            w = torch.softmax(q @ q.transpose(1, 2) / math.sqrt(C), dim=-1)
            want0 = (w @ q)[:, 0].T.reshape(C, *a.shape[-2:])
            torch.testing.assert_close(f[0], want0, rtol=1e-4, atol=1e-5)
            torch.testing.assert_close(f[1], lv[2])  # a lone ego keeps its features
        assert att(x, [2, 1]).shape == (2, 16, 4, 6)


def test_att_backbone_compression_is_refused():
    with pytest.raises(ModelConfigError, match="compression"):
        AttBEVBackbone.from_config(dict(BB, compression=2), 6)


# -- detector ---------------------------------------------------------------------------------------------------

def test_training_forward_loss_backward_shapes_and_gradient_paths():
    h = _hypes()
    torch.manual_seed(0)
    model = create_model(h).train()
    batch = _batch(h)
    out = model(batch)
    nx, ny, nz = model.grid_size
    C = model.lidar.out_channels
    assert out["psm"].shape == (2, 2, ny // 2, nx // 2) and out["rm"].shape == (2, 14, ny // 2, nx // 2)
    assert out["pred_feature"].shape == out["gt_feature"].shape == (3, C, ny, nx)
    assert out["gt_feature"].grad_fn is None and not out["gt_feature"].requires_grad
    assert out["gt_feature"].abs().sum() > 0
    # the denoised map is kept only where the (noisy) LiDAR map is non-zero
    with torch.no_grad():
        L = model.lidar(batch, 3)
    assert bool((out["pred_feature"][L == 0] == 0).all()) and bool((out["pred_feature"][L != 0] != 0).any())
    crit = create_loss(h)
    loss = crit(out, _labels(out))
    assert set(crit.loss_dict) == {"total_loss", "reg_loss", "conf_loss", "diff_loss"}
    det = PointPillarLoss({"cls_weight": 1.0, "reg": 2.0})(out, _labels(out))
    want = det + feature_loss(out["pred_feature"], out["gt_feature"]) * feature_loss_weight(3.0, 0)
    torch.testing.assert_close(loss, want)
    loss.backward()
    for name in ("mdd.denoiser.conv_in.weight", "mdd.denoiser.conv_out.weight", "radar.vfe", "lidar.vfe",
                 "backbone.blocks.0", "head.cls_head.weight"):
        grads = [p.grad for n, p in model.named_parameters() if n.startswith(name)]
        assert grads and all(g is not None for g in grads) and any(g.abs().sum() > 0 for g in grads), name


def test_clean_target_is_the_shared_lidar_branch_on_the_clean_points():
    """gt_feature = the same LiDAR VFE + scatter applied to processed_de_lidar (no separate encoder), without
    gradient; it differs from the noisy LiDAR map when the clean points differ."""
    h = _hypes()
    torch.manual_seed(0)
    model = create_model(h).train()
    batch = _batch(h)
    out = model(batch)
    with torch.no_grad():
        want = model.lidar({"processed_lidar": batch["processed_de_lidar"]}, 3)
        noisy = model.lidar(batch, 3)
    torch.testing.assert_close(out["gt_feature"], want)
    assert not torch.equal(out["gt_feature"], noisy)
    assert not any(p.requires_grad for p in [out["gt_feature"]])


def test_training_without_the_clean_lidar_is_a_clear_error():
    h = _hypes()
    model = create_model(h).train()
    with pytest.raises(DataError, match="processed_de_lidar"):
        model(_batch(h, clean=False))


def test_eval_forward_needs_no_clean_lidar_and_the_loss_is_the_detection_loss():
    h = _hypes()
    torch.manual_seed(0)
    model = create_model(h).eval()
    with torch.no_grad():
        out = model(_batch(h, clean=False))
    assert "gt_feature" not in out and torch.isfinite(out["psm"]).all()
    lab = _labels(out)
    torch.testing.assert_close(create_loss(h)(out, lab), PointPillarLoss({"cls_weight": 1.0, "reg": 2.0})(out, lab))


def test_forward_is_repeatable_under_a_seed_and_the_noise_matters():
    h = _hypes()
    torch.manual_seed(0)
    model = create_model(h).eval()
    batch = _batch(h, clean=False)
    outs = []
    with torch.no_grad():
        for seed in (7, 7, 8):
            torch.manual_seed(seed)
            outs.append(model(batch)["pred_feature"])
    torch.testing.assert_close(outs[0], outs[1], rtol=0, atol=0)
    assert not torch.equal(outs[0], outs[2])


def test_non_identity_pairwise_matrix_is_refused():
    h = _hypes()
    model = create_model(h).eval()
    b = make_batch(h, record_len=(2,), n_pillars=40, proj_first=False)
    with pytest.raises(DataError, match="proj_first"):
        model(b)


@pytest.mark.parametrize("path, key", [
    (("model", "args"), "stray"),
    (("model", "args", "mdd_block"), "stray_block"),
    (("model", "args", "mdd_block", "model"), "chanels"),
    (("model", "args", "mdd_block", "diffusion"), "num_steps"),
    (("model", "args", "base_bev_backbone"), "layer_num"),
    (("model", "args", "radar_pillar", "pillar_vfe"), "use_velocty"),
    (("loss", "args"), "diff_weight"),
])
def test_unknown_key_is_refused_naming_it(path, key):
    h = _hypes()
    d = h
    for p in path:
        d = d[p]
    d[key] = 1
    with pytest.raises(ModelConfigError, match=key):
        create_loss(h) if path[0] == "loss" else create_model(h)


def test_mdd_width_must_match_the_lidar_map():
    h = _hypes()
    h["model"]["args"]["mdd_block"]["model"]["in_channels"] = 16
    with pytest.raises(ModelConfigError, match="in_channels"):
        create_model(h)


def test_feature_loss_and_its_epoch_weight_by_hand():
    p, g = torch.zeros(1, 2, 1, 2), torch.tensor([[[[1.0, 2.0]], [[3.0, 0.0]]]])
    assert feature_loss(p, g).item() == pytest.approx(((1 + 9) + (4 + 0)) / 2)
    assert feature_loss_weight(3.0, 20) == pytest.approx(1.5)
    assert feature_loss_weight(3.0, 0) == pytest.approx(1.5 * (1 + math.tanh(5)))
    crit = create_loss(_hypes())
    crit.set_epoch(40)
    assert crit.diff_weight() == pytest.approx(1.5 * (1 - math.tanh(5)))


def test_no_tensor_without_a_device():
    """Under a 'meta' default device a tensor made without ``device=`` lands on meta and mixing it with the CPU
    inputs raises: forward, loss and backward must not do that."""
    h = _hypes()
    torch.manual_seed(0)
    model = create_model(h).train()
    batch = _batch(h)
    with torch.no_grad():
        labels = _labels(model(batch))
    crit = create_loss(h)
    with torch.device("meta"):
        out = model(batch)
        loss = crit(out, labels)
        loss.backward()
    assert out["psm"].device.type == "cpu" and loss.device.type == "cpu" and torch.isfinite(loss)


def test_paper_yaml_builds_with_the_official_sizes():
    h = load_hypes(shipped_hypes("opv2v_r")["attfuse_lr_mdd"])
    model = create_model(h)
    assert model.grid_size == [700, 200, 2] and model.pad_multiple == 8
    u = model.mdd.denoiser
    assert (u.ch, u.num_resolutions, u.num_res_blocks, model.mdd.num_timesteps) == (8, 2, 2, 3)
    assert not any(len(lvl.attn) for lvl in list(u.down) + list(u.up))  # attn_resolutions [16]: none built
    assert model.backbone.out_channels == 384 and model.backbone.input_channels == 256


@pytest.mark.parametrize("voxelize_on", ["dataset", "device"])
def test_dataset_with_reference_lidar_trains_one_step(tiny_opv2v, tmp_path, voxelize_on):
    """tiny OPV2V-R with ``reference_lidar`` -> RadarIntermediateFusionDataset -> the model -> point_pillar_loss_mdd:
    the batch carries processed_de_lidar (voxels or deferred points), the loss has its feature term. The clean copy
    holds the same files, so the target equals the LiDAR map."""
    import shutil

    from opencood_radar.registry import build_dataset

    clean = tmp_path / "clean"
    shutil.copytree(tiny_opv2v / "train", clean)
    h = _hypes()
    h["root_dir"] = h["validate_dir"] = str(tiny_opv2v / "train")
    h["reference_lidar"] = {"root_dir": str(clean)}
    h["preprocess"]["args"]["voxelize_on"] = voxelize_on
    ds = build_dataset(h, visualize=False, train=True)
    batch = ds.collate_batch_train([ds[0], ds[1]])["ego"]
    assert "processed_de_lidar" in batch
    torch.manual_seed(0)
    model = create_model(h).train()
    out = model(batch)
    n = sum(int(v) for v in batch["record_len"])
    with torch.no_grad():
        torch.testing.assert_close(out["gt_feature"], model.lidar(batch, n))
    crit = create_loss(h)
    loss = crit(out, batch["label_dict"])
    assert torch.isfinite(loss) and "diff_loss" in crit.loss_dict
    loss.backward()
    assert model.mdd.denoiser.conv_in.weight.grad.abs().sum() > 0
