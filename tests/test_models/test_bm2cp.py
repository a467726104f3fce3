"""BM2CP as published (point_pillar_bm2cp_radar): paper-grid build with its parameter count, one training step on
the tiny grid, torchvision ResNet state_dicts for the image trunk, depth supervision, the voxel-level modality
fusion and the adaptive communication threshold."""
import copy

import pytest
import torch

from opencood_radar.config import load_hypes
from opencood_radar.errors import CheckpointError, ModelConfigError
from opencood_radar.config.hypes_files import resolve_hypes_path
from opencood_radar.loss.point_pillar_depth_loss import depth_supervision_loss
from opencood_radar.models.bm2cp import (AdaptiveCommunication, ImgCamEncode, MultiModalFusion, ResNetTrunk,
                                         load_resnet_weights)
from opencood_radar.models.camera import LiftSplat
from opencood_radar.registry import create_loss, create_model
from opencood_radar.testing.synthetic_batch import make_batch

VARIANTS = ["lc", "rc", "rca"]


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def hypes(v, geo="tiny"):
    return load_hypes(resolve_hypes_path(f"{geo}/bm2cp_{v}.yaml"))


# ---- parameter counts from the architecture (independent of the implementation) --------------------------------
def conv(cin, cout, k, bias=False):
    return cin * cout * k * k + (cout if bias else 0)


def bn(c):
    return 2 * c


def basic_block(cin, planes, stride):
    n = conv(cin, planes, 3) + bn(planes) + conv(planes, planes, 3) + bn(planes)
    if stride != 1 or cin != planes:
        n += conv(cin, planes, 1) + bn(planes)
    return n


def bottleneck(cin, planes, stride):
    n = conv(cin, planes, 1) + bn(planes) + conv(planes, planes, 3) + bn(planes) + conv(planes, 4 * planes, 1) + bn(4 * planes)
    if stride != 1 or cin != 4 * planes:
        n += conv(cin, 4 * planes, 1) + bn(4 * planes)
    return n


def res_levels(block, cin, layers, filters, strides):
    n, c = 0, cin
    exp = 4 if block is bottleneck else 1
    for blocks, planes, s in zip(layers, filters, strides):
        for j in range(blocks):
            n += block(c, planes, s if j == 0 else 1)
            c = planes * exp
    return n


def resnet_trunk_params(name):
    block, layers = {"resnet18": (basic_block, [2, 2, 2, 2]), "resnet34": (basic_block, [3, 4, 6, 3]),
                     "resnet50": (bottleneck, [3, 4, 6, 3])}[name]
    return conv(3, 64, 7) + bn(64) + res_levels(block, 64, layers, [64, 128, 256, 512], [1, 2, 2, 2])


def test_resnet_formula_matches_the_published_torchvision_sizes():
    # torchvision: resnet18 11,689,512 / resnet34 21,797,672 / resnet50 25,557,032 parameters with the
    # 1000-class fc layer (512 * 1000 + 1000, or 2048 * 1000 + 1000 for resnet50)
    assert resnet_trunk_params("resnet18") + 513_000 == 11_689_512
    assert resnet_trunk_params("resnet34") + 513_000 == 21_797_672
    assert resnet_trunk_params("resnet50") + 2_049_000 == 25_557_032
    for name in ("resnet18", "resnet34", "resnet50"):
        assert sum(p.numel() for p in ResNetTrunk(name).parameters()) == resnet_trunk_params(name)


def count(m):
    return sum(p.numel() for p in m.parameters())


@pytest.mark.parametrize("v", ["lc", "rca"])
def test_official_config_builds_at_the_paper_grid_with_the_expected_parameter_count(v):
    h = hypes(v, "opv2v_r")
    model = create_model(h)
    C, D, chain, Z = 64, 48, 256, 2  # bev_dim, depth bins, BM2CP's neck width, height slices (4 m over [-4, 4] m)
    trunk = 3_595_388  # efficientnet_pytorch's efficientnet-b0 without its head (test_efficientnet.py checks the keys)
    neck = conv(320 + 112, chain, 3) + bn(chain) + conv(chain + 40, chain, 3) + bn(chain)  # Up s32->16, Up 16->8
    heads_img = conv(chain, D, 1, True) + conv(chain, C, 1, True)
    fusion = conv(C, C, 1, True) + conv(2 * C, C, 1, True) + (C * C + C)  # 3D 1x1 = 2D 1x1 count; no adapt_conv (released)
    backbone = res_levels(basic_block, C * Z, [3, 4, 5], [64, 128, 256], [2, 2, 2])
    deblocks = sum(conv(c, 128, k) + bn(128) for c, k in ((64, 1), (128, 2), (256, 4)))
    shrink = conv(384, 256, 3, True) + conv(256, 256, 3, True)
    det_head = conv(256, 2, 1, True) + conv(256, 14, 1, True)
    assert count(model.camera.encoder.trunk) == trunk
    assert count(model.camera.encoder) == trunk + neck + heads_img
    assert count(model.modality_fusion) == fusion
    assert count(model.pipeline.backbone) == backbone + deblocks
    assert count(model.pipeline.shrink) == shrink and count(model.pipeline.head) == det_head
    big = trunk + neck + heads_img + fusion + backbone + deblocks + shrink + det_head
    total = count(model)
    print(f"BM2CP-{v.upper()} (official OPV2V config, paper grid): {total:,} parameters "
          f"(image trunk {trunk:,}, BEV backbone {backbone + deblocks:,})")
    # the rest: the pillar VFE (one 64-wide PFN layer; radar: + the Eq. (5) velocity MLP) and, for RCA, the
    # Doppler stages: channel gate on the backbone output (384 channels, MLP 384 -> 24 -> 384), spatial
    # attention (7x7 conv on 3 maps, BN(1)), three gains
    gates = (384 * 24 + 24 + 24 * 384 + 384) + 3 * 49 + 2 + 3 if v == "rca" else 0
    assert count(model.pipeline.attention) == gates
    vfe = total - big - gates
    assert 0 < vfe <= 5_000 and count(model.pillar) == vfe
    # (the official model also holds EfficientNet's unused classifier head, 1,693,160 more parameters)
    assert 14_000_000 < total < 15_000_000


# ---- one training step on the tiny grid --------------------------------------------------------------------------
def _labels(h, out, g):
    B, A, H, W = out["psm"].shape
    pos = (torch.rand(B, H, W, A, generator=g) > 0.97).float()
    return {"pos_equal_one": pos, "neg_equal_one": 1 - pos, "targets": torch.randn(B, H, W, 7 * A, generator=g)}


def _grad(p):
    return 0.0 if p.grad is None else float(p.grad.abs().sum())


@pytest.mark.parametrize("v", VARIANTS)
def test_one_training_step_on_the_tiny_grid(v):
    torch.manual_seed(0)
    h = hypes(v)
    model = create_model(h).train()
    crit = create_loss(h)
    opt = torch.optim.Adam(model.parameters(), lr=h["optimizer"]["lr"])
    batch = make_batch(h, record_len=(2, 1), proj_first=False, n_pillars=60)
    out = model(batch)
    loss = crit(out, _labels(h, out, torch.Generator().manual_seed(1)))
    assert torch.isfinite(loss)
    loss.backward()
    enc = model.camera.encoder
    assert _grad(enc.trunk.conv1.weight) > 0 and _grad(enc.trunk.layer4[1].conv2.weight) > 0  # image trunk
    assert _grad(enc.depth_head.weight) > 0 and _grad(enc.image_head.weight) > 0  # depth net, context head
    mf = model.modality_fusion
    assert _grad(mf.multifuse.weight) > 0 and _grad(mf.multigate.weight) > 0  # voxels seen by both modalities
    assert _grad(mf.img_fusion.proj.weight) == 0.0  # the released hard mask: proj gets no detection gradient
    assert _grad(model.pillar.vfe.pfn_layers[0].point_net[0].weight) > 0  # pillar VFE
    assert _grad(next(model.pipeline.backbone.parameters())) > 0
    before = enc.trunk.conv1.weight.detach().clone()
    opt.step()
    assert not torch.equal(before, enc.trunk.conv1.weight)
    with torch.no_grad():
        assert torch.isfinite(model(batch)["psm"]).all()


def test_threshold_map_learns_only_with_the_straight_through_option():
    """Official backward: the threshold enters a hard comparison, so adapt_conv gets no gradient; the option gives it one."""
    grads = {}
    for mode in ("none", "straight_through"):
        torch.manual_seed(0)
        h = hypes("rc")
        h["model"]["args"]["collaborative_fusion"]["communication"] = {"threshold_grad": mode}
        h["model"]["args"]["modality_fusion"]["learned_threshold"] = True  # our option: the learned part
        model = create_model(h).train()
        out = model(make_batch(h, record_len=(3,), proj_first=False))
        (out["psm"].pow(2).mean() + out["rm"].pow(2).mean()).backward()
        grads[mode] = _grad(model.modality_fusion.adapt_conv.weight)
    assert grads["none"] == 0.0 and grads["straight_through"] > 0


def test_camera_mask_learns_only_with_the_straight_through_option():
    """Released backward: the camera-only keep-mask is a hard threshold (``proj`` gets no gradient);
    ``mask_grad: straight_through`` (our option) passes the sigmoid's gradient."""
    grads = {}
    for mode in ("none", "straight_through"):
        torch.manual_seed(0)
        h = hypes("lc")
        h["model"]["args"]["modality_fusion"]["mask_grad"] = mode
        model = create_model(h).train()
        out = model(make_batch(h, record_len=(2, 1), proj_first=False, n_pillars=60))
        (out["psm"].pow(2).mean() + out["rm"].pow(2).mean()).backward()
        grads[mode] = _grad(model.modality_fusion.img_fusion.proj.weight)
    assert grads["none"] == 0.0 and grads["straight_through"] > 0


def test_both_point_clouds_as_the_pillar_modality():
    h = hypes("lc")
    rc = hypes("rc")
    h["modality"]["radar"] = True
    a = h["model"]["args"]
    a["pillar_modality"] = "both"
    a["radar_pc_params"] = copy.deepcopy(rc["model"]["args"]["pc_params"])
    model = create_model(h).train()
    out = model(make_batch(h, record_len=(2,), proj_first=False))
    out["psm"].sum().backward()
    assert _grad(model.radar_pillar.vfe.pfn_layers[0].point_net[0].weight) > 0
    assert _grad(model.pillar.vfe.pfn_layers[0].point_net[0].weight) > 0
    a["pillar_modality"] = "radar"
    a["pc_params"] = copy.deepcopy(rc["model"]["args"]["pc_params"])
    with pytest.raises(ModelConfigError, match="radar_pc_params"):
        create_model(h)


def test_camera_grid_is_the_point_cloud_grid_in_x_y_and_its_slice_count_in_z():
    """x / y must be the point-cloud voxel grid; z may span another height with as many slices (BM2CP's own
    OPV2V YAML lifts into one [-10, 10] m slab over one 4 m pillar slice; before, ours refused any other zbound)."""
    h = hypes("lc")
    h["model"]["args"]["img_params"]["grid_conf"]["zbound"] = [-10.0, 10.0, 10.0]  # 2 slices, as the pillars'
    assert create_model(h).camera.zb == [-10.0, 10.0, 10.0]
    h["model"]["args"]["img_params"]["grid_conf"]["zbound"] = [-10.0, 10.0, 20.0]  # 1 slice vs the pillars' 2
    with pytest.raises(ModelConfigError, match=r"img_params\.grid_conf\.zbound: .*1 height slice\(s\).* has 2"):
        create_model(h)
    h = hypes("lc")
    step = h["model"]["args"]["img_params"]["grid_conf"]["xbound"][2]
    h["model"]["args"]["img_params"]["grid_conf"]["xbound"][2] = 2 * step
    with pytest.raises(ModelConfigError, match=r"img_params\.grid_conf\.xbound: expected"):
        create_model(h)
    h = hypes("lc")
    h["model"]["args"]["img_params"]["lift_splat"] = {"index": "nearest"}
    with pytest.raises(ModelConfigError, match=r"model\.args\.img_params\.lift_splat\.index"):
        create_model(h)
    h["model"]["args"]["img_params"]["lift_splat"] = {"index": "floor", "depth_guidance": "nearest_bin"}
    assert create_model(h).camera.options == {"depth_samples": "bin_start", "pixel_samples": "linspace",
                                              "index": "floor", "depth_guidance": "nearest_bin"}
    h = hypes("lc")
    h["model"]["args"]["img_params"]["bev_dim"] = 8
    with pytest.raises(ModelConfigError, match="bev_dim"):
        create_model(h)


# ---- torchvision ResNet state_dicts ------------------------------------------------------------------------------
def torchvision_state_dict(name, g):
    """The key set and shapes of torchvision's resnet18 / 34 / 50 state_dict, written out from the architecture."""
    bottle = name == "resnet50"
    layers = {"resnet18": [2, 2, 2, 2], "resnet34": [3, 4, 6, 3], "resnet50": [3, 4, 6, 3]}[name]
    sd = {}

    def put_bn(prefix, c):
        sd[f"{prefix}.weight"] = torch.rand(c, generator=g) + 0.5
        sd[f"{prefix}.bias"] = torch.randn(c, generator=g)
        sd[f"{prefix}.running_mean"] = torch.randn(c, generator=g)
        sd[f"{prefix}.running_var"] = torch.rand(c, generator=g) + 0.5
        sd[f"{prefix}.num_batches_tracked"] = torch.tensor(1000)

    def put_conv(key, cout, cin, k):
        sd[key] = torch.randn(cout, cin, k, k, generator=g) * 0.05

    put_conv("conv1.weight", 64, 3, 7)
    put_bn("bn1", 64)
    cin = 64
    for i, (n, planes) in enumerate(zip(layers, [64, 128, 256, 512])):
        for j in range(n):
            p = f"layer{i + 1}.{j}"
            stride = 2 if (i > 0 and j == 0) else 1
            out = planes * (4 if bottle else 1)
            if bottle:
                put_conv(f"{p}.conv1.weight", planes, cin, 1)
                put_bn(f"{p}.bn1", planes)
                put_conv(f"{p}.conv2.weight", planes, planes, 3)
                put_bn(f"{p}.bn2", planes)
                put_conv(f"{p}.conv3.weight", out, planes, 1)
                put_bn(f"{p}.bn3", out)
            else:
                put_conv(f"{p}.conv1.weight", planes, cin, 3)
                put_bn(f"{p}.bn1", planes)
                put_conv(f"{p}.conv2.weight", planes, planes, 3)
                put_bn(f"{p}.bn2", planes)
            if j == 0 and (stride != 1 or cin != out):
                put_conv(f"{p}.downsample.0.weight", out, cin, 1)
                put_bn(f"{p}.downsample.1", out)
            cin = out
    sd["fc.weight"] = torch.randn(1000, cin, generator=g)
    sd["fc.bias"] = torch.randn(1000, generator=g)
    return sd


@pytest.mark.parametrize("name", ["resnet18", "resnet34", "resnet50"])
def test_torchvision_resnet_state_dict_loads_key_for_key(name, tmp_path):
    sd = torchvision_state_dict(name, torch.Generator().manual_seed(0))
    path = tmp_path / f"{name}.pth"
    torch.save(sd, path)
    enc = ImgCamEncode(48, 16, 8, {"name": name, "pretrained": str(path)})
    own = enc.trunk.state_dict()
    assert set(own) == set(sd) - {"fc.weight", "fc.bias"}
    for k, v in own.items():
        assert torch.equal(v, sd[k]), k
    assert enc.pretrained_report["ignored"] == ["fc.bias", "fc.weight"]
    # a DataParallel-style checkpoint under "state_dict" with "module." prefixes loads the same
    trunk = ResNetTrunk(name)
    load_resnet_weights(trunk, {"state_dict": {f"module.{k}": v for k, v in sd.items()}})
    assert torch.equal(trunk.layer1[0].conv1.weight, sd["layer1.0.conv1.weight"])


def test_bad_or_missing_weights_are_clear_errors(tmp_path):
    sd = torchvision_state_dict("resnet18", torch.Generator().manual_seed(0))
    with pytest.raises(CheckpointError, match="never downloaded"):
        ImgCamEncode(48, 16, 8, {"name": "resnet18", "pretrained": str(tmp_path / "nope.pth")})
    broken = dict(sd)
    del broken["layer3.1.bn2.running_var"]
    with pytest.raises(CheckpointError, match="layer3.1.bn2.running_var"):
        load_resnet_weights(ResNetTrunk("resnet18"), broken)
    with pytest.raises(CheckpointError, match="shape mismatch"):  # a resnet50 file for a resnet18 trunk
        load_resnet_weights(ResNetTrunk("resnet18"), {**torchvision_state_dict("resnet50", torch.Generator().manual_seed(1))})


# ---- depth supervision ---------------------------------------------------------------------------------------------
GRID = {"xbound": [-16.0, 16.0, 0.8], "ybound": [-8.0, 8.0, 0.8], "zbound": [-4.0, 4.0, 4.0],
        "ddiscr": [2.0, 50.0, 48], "mode": "LID"}


def _front_camera(Hi, Wi):
    K = torch.tensor([[Wi / 2.0, 0, (Wi - 1) / 2.0], [0, Wi / 2.0, (Hi - 1) / 2.0], [0, 0, 1.0]])
    E = torch.eye(4)
    E[:3, :3] = torch.tensor([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])
    E[2, 3] = 1.5
    return K, E


def test_depth_supervision_reaches_the_depth_head_where_the_guidance_blocks_the_detection_gradient():
    """Every feature cell has a projected depth: the guided distribution is one-hot everywhere, so a loss on the
    camera features gives the depth head no gradient at all; the supervision loss on the raw logits does."""
    torch.manual_seed(0)
    enc = ImgCamEncode(48, 8, 8, {"name": "resnet18", "base_channels": 8, "chain_channels": 16})
    ls = LiftSplat(GRID, 8, 8, encoder=enc, voxel_output=True).train()
    K, E = _front_camera(32, 64)
    inp = {"imgs": torch.randn(1, 1, 3, 32, 64), "intrins": K[None, None], "extrinsics": E[None, None],
           "depth_map": torch.full((1, 1, 1, 32, 64), 12.0)}
    out = ls(inp)
    assert bool((out["depth_target"] >= 0).all())
    out["camera_voxels"].pow(2).sum().backward(retain_graph=True)
    g_det = enc.depth_head.weight.grad
    assert g_det is None or float(g_det.abs().sum()) == 0.0
    assert float(enc.image_head.weight.grad.abs().sum()) > 0  # the context path does learn
    enc.zero_grad()
    depth_supervision_loss(out["depth_logits"], out["depth_target"]).backward()
    assert float(enc.depth_head.weight.grad.abs().sum()) > 0


def test_depth_supervision_loss_decreases_on_a_scripted_toy_case():
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(2, 48, 3, 4, generator=g).requires_grad_(True)
    target = torch.randint(0, 48, (2, 3, 4), generator=g)
    target[0, 0, :] = -1  # cells without a measurement do not count
    opt = torch.optim.SGD([logits], lr=50.0)
    losses = []
    for _ in range(40):
        opt.zero_grad()
        loss = depth_supervision_loss(logits, target)
        loss.backward()
        losses.append(float(loss.detach()))
        opt.step()
    assert all(b < a for a, b in zip(losses, losses[1:])), losses
    assert losses[-1] < 0.1 * losses[0]
    valid = target >= 0
    assert torch.equal(logits.argmax(1)[valid], target[valid])
    assert float(logits.grad[0, :, 0, :].abs().sum()) == 0.0  # unmeasured cells get no gradient
    none = depth_supervision_loss(logits, torch.full_like(target, -1))
    none.backward()
    assert float(none.detach()) == 0.0


def test_depth_loss_adds_to_the_detection_loss_through_the_registry():
    torch.manual_seed(0)
    h = hypes("rc")
    h["model"]["args"]["img_params"]["depth_supervision"] = True
    h["loss"] = {"core_method": "point_pillar_depth_loss", "args": {"cls_weight": 1.0, "reg": 2.0, "depth_weight": 0.5}}
    model = create_model(h).train()
    out = model(make_batch(h, record_len=(2,), proj_first=False))
    labels = _labels(h, out, torch.Generator().manual_seed(2))
    crit = create_loss(h)
    total = crit(out, labels)
    det = create_loss({"loss": {"core_method": "point_pillar_loss", "args": {"cls_weight": 1.0, "reg": 2.0}}})(out, labels)
    assert float(total.detach()) == pytest.approx(float(det.detach()) + 0.5 * float(crit.loss_dict["depth_loss"]), rel=1e-5)
    assert float(crit.loss_dict["depth_loss"]) > 0
    total.backward()
    assert _grad(model.camera.encoder.depth_head.weight) > 0
    with pytest.raises(KeyError, match="depth_supervision"):
        h["model"]["args"]["img_params"]["depth_supervision"] = False
        crit(create_model(h)(make_batch(h, record_len=(1,))), labels)


# ---- voxel-level modality fusion and the adaptive threshold ---------------------------------------------------------
def test_default_threshold_map_is_the_released_fixed_one_and_the_learned_conv_an_option():
    C, Z = 4, 2
    assert MultiModalFusion(C, Z).adapt_conv is None
    assert sum(p.numel() for p in MultiModalFusion(C, Z, learned_threshold=True).parameters()) - \
        sum(p.numel() for p in MultiModalFusion(C, Z).parameters()) == C * Z * 9 + 1
    pc = torch.zeros(1, C, Z, 2, 2)
    img = torch.zeros(1, C, Z, 2, 2)
    pc[:, :, 0, 0, 0] = 1.0  # point cloud only
    img[:, :, 1, 0, 1] = 1.0  # camera only
    pc[:, :, 1, 1, 1] = 1.0  # both (slice 1)
    img[:, :, 1, 1, 1] = 1.0
    with torch.no_grad():
        t = MultiModalFusion(C, Z)(img, pc, [1])["thres_map"][0, 0]
    # by hand, the released rule: 0 where some slice holds both, 0.5 elsewhere (min over Z)
    assert t.tolist() == [[0.5, 0.5], [0.5, 0.0]]
    with pytest.raises(ModelConfigError, match="learned_threshold"):
        MultiModalFusion(C, Z, learned_threshold="yes")


def test_modality_fusion_per_voxel_cases_and_static_threshold():
    torch.manual_seed(0)
    C, Z, Y, X = 4, 2, 3, 3
    f = MultiModalFusion(C, Z, learned_threshold=True)
    torch.nn.init.zeros_(f.adapt_conv.weight)
    torch.nn.init.zeros_(f.adapt_conv.bias)  # learned part = sigmoid(0) = 0.5
    pc = torch.zeros(2, C, Z, Y, X)
    img = torch.zeros(2, C, Z, Y, X)
    pc[:, :, 0, 0, 0] = torch.rand(2, C) + 0.1  # point cloud only
    img[:, :, 0, 1, 1] = torch.rand(2, C) + 0.1  # camera only
    pc[:, :, 1, 2, 2] = torch.rand(2, C) + 0.1  # both
    img[:, :, 1, 2, 2] = torch.rand(2, C) + 0.1
    with torch.no_grad():
        out = f(img, pc, [2])  # one sample: CAV 0 is the ego, CAV 1 a collaborator
        keep = f.img_fusion(img, pc, [2])[1, :, 0, 1, 1]
    fused = out["fused"].view(2, C, Z, Y, X)
    assert torch.equal(fused[:, :, 0, 0, 0], pc[:, :, 0, 0, 0])
    assert torch.equal(fused[0, :, 0, 1, 1], img[0, :, 0, 1, 1])  # the ego keeps its camera-only voxels
    assert set(keep.tolist()) <= {0.0, 1.0} and torch.equal(fused[1, :, 0, 1, 1], img[1, :, 0, 1, 1] * keep)
    assert float(fused[:, :, :, 0, 1].abs().sum()) == 0.0  # empty stays empty
    assert out["modality_mask"][0, 0, 0, 0] == 2 and out["modality_mask"][0, 0, 1, 1] == 3
    assert out["modality_mask"][0, 0, 2, 2] == 1 and out["modality_mask"][0, 0, 0, 1] == 4
    t = out["thres_map"][0, 0]
    assert float(t[2, 2]) == pytest.approx(0.25) and float(t[0, 0]) == pytest.approx(0.5)  # both modalities: lower


def test_adaptive_threshold_selects_fewer_cells_when_the_confidence_is_lower():
    g = torch.Generator().manual_seed(0)
    comm = AdaptiveCommunication()
    thres = 0.2 + 0.6 * torch.rand(3, 1, 8, 10, generator=g)
    base = torch.randn(3, 2, 8, 10, generator=g)
    counts = []
    for shift in (4.0, 1.0, 0.0, -1.0, -4.0, -30.0):
        masks, rate = comm(base + shift, thres, [3])
        assert torch.equal(masks[0], torch.ones_like(masks[0]))  # the ego keeps its full map
        assert float(rate) == pytest.approx(float(masks[1:].sum()) / (2 * 8 * 10))
        counts.append(int(masks[1:].sum()))
    assert all(a >= b for a, b in zip(counts, counts[1:])) and counts[0] > counts[2] > counts[-1] == 0
    # the same confidence against a lower threshold map sends more
    m_hi, _ = comm(base, thres, [3])
    m_lo, _ = comm(base, thres - 0.15, [3])
    assert int(m_lo.sum()) > int(m_hi.sum()) and bool((m_lo >= m_hi).all())
    # padded cells are never sent nor counted
    masks, rate = comm(base + 30.0, thres, [3], valid_hw=(6, 7))
    assert float(masks[1:, :, 6:].sum()) == 0.0 and float(rate) == pytest.approx(1.0)


def test_model_comm_rate_falls_as_the_confidence_falls():
    torch.manual_seed(0)
    h = hypes("rc")
    model = create_model(h).eval()
    batch = make_batch(h, record_len=(3,), proj_first=True)
    rates = []
    with torch.no_grad():
        for b in (30.0, 1.0, 0.0, -1.0, -30.0):
            model.pipeline.head.cls_head.bias.fill_(b)
            rates.append(float(model(batch)["comm_rate"]))
    assert all(a >= b for a, b in zip(rates, rates[1:])), rates
    assert rates[0] == pytest.approx(1.0) and rates[-1] == 0.0
