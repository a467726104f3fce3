"""Where2comm-L/LR/LRA (and the Table 4 baselines) at the paper grid with the ResNet BEV backbone: they build,
and their parameter counts are printed (run with -s to see them)."""
import pytest
import torch

from opencood_radar.config import load_hypes
from opencood_radar.config.hypes_files import resolve_hypes_path
from opencood_radar.models.bev import ResNetBEVBackbone
from opencood_radar.registry import create_model

NAMES = ["where2comm_l", "where2comm_lr", "where2comm_lr_a", "where2comm_lr_vel_a", "where2comm_lra",
         "where2comm_lr_attfuse", "where2comm_lr_fcooper", "where2comm_lr_s_adafusion"]


def n_params(m):
    return sum(p.numel() for p in m.parameters())


@pytest.mark.parametrize("name", NAMES)
def test_paper_grid_builds_with_the_resnet_backbone(name):
    h = load_hypes(str(resolve_hypes_path(f"opv2v_r/{name}.yaml")))
    model = create_model(h)
    bb = model.pipeline.backbone
    assert isinstance(bb, ResNetBEVBackbone)
    assert [len(s) for s in bb.blocks] == [3, 4, 5] and bb.level_channels == [64, 128, 256]
    assert model.grid_size == [700, 200, 2]
    total, backbone = n_params(model), n_params(bb)
    print(f"{name}: {total:,} parameters (BEV backbone {backbone:,}, fuser {n_params(model.pipeline.fusion):,})")
    # the backbone dominates; radar adds its VFE and a wider first stage
    assert 0.5 * total < backbone < total
    if name == "where2comm_l":
        assert bb.input_channels == 128  # 64 LiDAR pillar features x nz = 2
    else:
        assert bb.input_channels == 256


def test_resnet_parameter_names_follow_torchvision():
    bb = ResNetBEVBackbone(64, [3, 4, 5], [2, 2, 2], [64, 128, 256], [1, 2, 4], [128, 128, 128])
    names = set(bb.state_dict())
    for k in ("resnet.layer1.0.conv1.weight", "resnet.layer1.0.bn1.running_mean", "resnet.layer2.0.downsample.0.weight",
              "resnet.layer2.0.downsample.1.weight", "resnet.layer3.4.conv2.weight", "deblocks.2.0.weight"):
        assert k in names, k
    # layer1 keeps 64 -> 64 at stride 2: the first block needs the 1x1 shortcut (stride), none after
    assert "resnet.layer1.0.downsample.0.weight" in names and "resnet.layer1.1.downsample.0.weight" not in names
    y = bb(torch.randn(1, 64, 32, 64))
    assert y.shape == (1, 384, 16, 32)
    lv = bb.forward_levels(torch.randn(1, 64, 32, 64))
    assert [t.shape[1] for t in lv] == [64, 128, 256] and [t.shape[-1] for t in lv] == [32, 16, 8]


def test_one_resnet_bev_implementation_with_each_upstream_names():
    """Where2comm's and BM2CP's ResNet BEV backbones are one class with the released stage names (both
    ``resnet.layer1..``, their ``ResNetModified``), so either upstream checkpoint loads by name."""
    from opencood_radar.models.bm2cp import ResNetBEVBackbone as Bm2cpResNet

    args = (16, [2, 1], [2, 2], [16, 24], [1, 2], [8, 8])
    torch.manual_seed(0)
    w = ResNetBEVBackbone(*args)
    torch.manual_seed(0)
    b = Bm2cpResNet(*args)
    assert issubclass(Bm2cpResNet, ResNetBEVBackbone) and Bm2cpResNet.forward is ResNetBEVBackbone.forward
    kw, kb = list(w.state_dict()), list(b.state_dict())
    assert kw[0] == "resnet.layer1.0.conv1.weight" and kb == kw
    assert "resnet.layer1.0.downsample.0.weight" in kw and "resnet.layer2.0.conv2.weight" in kw
    b.load_state_dict(w.state_dict(), strict=True)
    w.eval()
    b.eval()
    x = torch.randn(1, 16, 16, 16)
    torch.testing.assert_close(w(x), b(x), rtol=0, atol=0)
