"""Checkpoints saved by the official code bases load strictly into ours (opencood_radar.models.official_checkpoints).

The fixtures (tests/test_models/fixtures/official_keys/*.json) list the key names and shapes the official
constructors produce at an official YAML (scripts/official_checkpoint_fixture.py says how); each test builds our
model at the same configuration, turns the list into random tensors and loads it with no missing or unexpected key.
"""
from __future__ import annotations

import copy
import json
import os

import pytest
import torch

from opencood_radar.bench.official import set_geometry
from opencood_radar.config.hypes_files import resolve_hypes_path
from opencood_radar.errors import CheckpointError
from opencood_radar.models.official_checkpoints import load_official, map_official_state_dict
from opencood_radar.registry import create_model

FIX = os.path.join(os.path.dirname(__file__), "fixtures", "official_keys")


def fixture(layout):
    with open(os.path.join(FIX, f"{layout}.json")) as f:
        return json.load(f)


def random_state(doc, seed=0):
    g = torch.Generator().manual_seed(seed)
    sd = {}
    for k, shape in doc["keys"]:
        sd[k] = (torch.randint(0, 100, shape, generator=g) if k.endswith("num_batches_tracked")
                 else torch.randn(shape, generator=g))
    return sd


def hypes(name):
    """A shipped YAML before its parser (the geometry is set first, then :func:`parsed` fills the grids)."""
    from opencood_radar.config.load import read_yaml
    return copy.deepcopy(read_yaml(resolve_hypes_path(f"opv2v_r/{name}.yaml")))


def parsed(h):
    from opencood_radar.config.load import parse_hypes
    return parse_hypes(h)


def w2c_mediabrain():
    # dair_where2comm_attn_multiscale_resnet.yaml: ResNet [3, 4, 5], shrink stride 1, multi-scale, no communication
    h = set_geometry(hypes("where2comm_l"), [0.4, 0.4, 4.0], [-100.8, -40.0, -3.0, 100.8, 40.0, 1.0])
    h["model"]["args"]["fusion_args"]["communication"] = None
    return parsed(h)


def w2c_opencood():
    # V2X-R LiDAR/V2XR_where2comm.yaml: plain backbone [3, 5, 8], shrink stride 2 (the configuration the bench's
    # official section times next to the official model)
    from opencood_radar.bench.official import where2comm_v2xr_hypes
    return where2comm_v2xr_hypes()


def bm2cp():
    # BM2CP opv2v/opv2v_bm2cp.yaml: one 4 m height slice (64 channels), ResNet [3, 4, 5], shrink stride 2
    rng = [-140.8, -38.4, -3.0, 140.8, 38.4, 1.0]
    h = set_geometry(hypes("bm2cp_lc"), [0.4, 0.4, 4.0], rng)
    gc = h["model"]["args"]["img_params"]["grid_conf"]
    gc["xbound"], gc["ybound"], gc["zbound"] = [rng[0], rng[3], 0.4], [rng[1], rng[4], 0.4], [rng[2], rng[5], 4.0]
    return parsed(h)


def attfuse_mdd():
    # V2X-R L_4DR_Fusion_with_MDD/V2XR_AttFuse.yaml: 64-channel LiDAR and radar PillarVFE (x, y, z, intensity
    # decorated: 10 inputs), MDD UNet 64 -> 64, plain backbone [3, 5, 8] of [128, 256, 512]
    h = set_geometry(hypes("attfuse_lr_mdd"), [0.4, 0.4, 4.0], [-140.8, -40.0, -3.0, 140.8, 40.0, 1.0])
    a = h["model"]["args"]
    a["radar_pillar"]["pillar_vfe"]["use_velocity"] = False
    a["mdd_block"]["model"]["in_channels"] = 64
    a["mdd_block"]["model"]["out_ch"] = 64
    return parsed(h)


def scope():
    # V2X-R LiDAR/V2XR_scope.yaml: one 4 m slice (64 channels), plain backbone [3, 4, 5], shrink stride 2
    return parsed(set_geometry(hypes("scope_l"), [0.4, 0.4, 4.0], [-140.8, -40.0, -3.0, 140.8, 40.0, 1.0]))


CASES = {"bm2cp": bm2cp, "v2xr_scope": scope, "where2comm_mediabrain": w2c_mediabrain, "where2comm_opencood": w2c_opencood}


@pytest.mark.parametrize("layout", sorted(CASES))
def test_official_state_dict_loads_strictly(layout):
    doc = fixture(layout)
    torch.manual_seed(0)
    model = create_model(CASES[layout]())
    sd = random_state(doc)
    used, skipped = load_official(model, sd, layout)
    assert used == layout
    ours = model.state_dict()
    mapped = map_official_state_dict(sd, ours, layout)
    assert set(mapped) == set(ours)
    for k, v in mapped.items():  # every tensor of ours now holds the official one it was mapped from
        assert torch.equal(ours[k], v.to(ours[k].dtype)), k
    buffers = ("running_mean", "running_var", "num_batches_tracked")
    n_skip = sum(torch.Size(s).numel() for k, s in doc["keys"] if k in skipped and not k.endswith(buffers))
    ours_n = sum(p.numel() for p in model.parameters())
    print(f"{layout}: official {doc['parameters']:,} parameters ({n_skip:,} of them in modules ours does not hold: never run or fixed), ours {ours_n:,}")


def test_a_different_configuration_is_a_clear_error():
    doc = fixture("where2comm_mediabrain")
    model = create_model(w2c_opencood())
    with pytest.raises(CheckpointError, match="where2comm_mediabrain"):
        load_official(model, random_state(doc), "where2comm_mediabrain")


def test_v2xr_attfuse_mdd_maps_every_module_but_the_radar_pillar_input_layer():
    """V2X-R's radar branch is OpenCOOD's PillarVFE over 4 radar columns (10 PFN inputs); ours is the radar VFE
    (9 inputs without Doppler, 13 with), so that one layer cannot take the official weights. Every other
    tensor maps: shown by putting tensors of our shape in place of the official radar input layer."""
    doc = fixture("v2xr_attfuse_mdd")
    model = create_model(attfuse_mdd())
    sd = random_state(doc)
    with pytest.raises(CheckpointError, match=r"radar_pillar_vfe\.pfn_layers\.0\.linear\.weight \(64, 10\)"):
        load_official(model, sd, "v2xr_attfuse_mdd")
    ours = model.state_dict()
    sd["radar_pillar_vfe.pfn_layers.0.linear.weight"] = torch.randn(ours["radar.vfe.pfn_layers.0.point_net.0.weight"].shape)
    layout, skipped = load_official(model, sd, "v2xr_attfuse_mdd")
    assert layout == "v2xr_attfuse_mdd" and len(skipped) == 12  # the fixed diffusion schedule
    buffers = ("running_mean", "running_var", "num_batches_tracked")
    off = sum(torch.Size(s).numel() for k, s in doc["keys"] if k not in skipped and not k.endswith(buffers))
    print(f"v2xr_attfuse_mdd: official {off:,} learned parameters (+ fixed schedule), ours "
          f"{sum(p.numel() for p in model.parameters()):,}")


def test_train_pretrained_hook_loads_an_official_file(tmp_path):
    """``train --pretrained FILE``: the training setup loads an official checkpoint file into the new run's model
    (the same strict map), and a missing file is refused naming the flag."""
    from types import SimpleNamespace

    from opencood_radar.training.setup import _load_pretrained

    doc = fixture("where2comm_mediabrain")
    sd = random_state(doc, seed=3)
    path = tmp_path / "official.pth"
    torch.save(sd, path)
    model = create_model(w2c_mediabrain())
    said = []
    _load_pretrained(SimpleNamespace(model=model, say=said.append), str(path))
    mapped = map_official_state_dict(sd, model.state_dict(), "where2comm_mediabrain")
    assert all(torch.equal(model.state_dict()[k], v.to(model.state_dict()[k].dtype)) for k, v in mapped.items())
    assert "layout 'where2comm_mediabrain'" in said[0]
    with pytest.raises(FileNotFoundError, match="--pretrained .*missing.pth: not a file"):
        _load_pretrained(SimpleNamespace(model=model, say=said.append), str(tmp_path / "missing.pth"))
