"""Radar-only Where2comm (R, R+A): built from the shipped YAMLs, trained one step on a dataset batch that holds
radar only (the LiDAR files removed), and the output depends on the radar input."""
import os
import shutil

import pytest
import torch

from opencood_radar.config import load_hypes
from opencood_radar.registry import build_dataset, create_loss, create_model

ROOT = os.path.join(os.path.dirname(__file__), "..", "..", "hypes_yaml")


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def radar_only_root(tiny_opv2v, tmp_path_factory):
    """A copy of the tiny dataset's train split without a single LiDAR file."""
    dst = tmp_path_factory.mktemp("radar_only") / "train"
    shutil.copytree(tiny_opv2v / "train", dst)
    removed = 0
    for d, _, files in os.walk(dst):
        for f in files:
            if f.endswith(".pcd"):
                os.remove(os.path.join(d, f))
                removed += 1
    assert removed > 0
    return dst


@pytest.mark.parametrize("name", ["where2comm_r", "where2comm_r_a"])
def test_radar_only_variant_trains_on_a_radar_only_dataset_batch(name, radar_only_root):
    h = load_hypes(os.path.join(ROOT, "tiny", f"{name}.yaml"))
    h["root_dir"] = h["validate_dir"] = str(radar_only_root)
    ds = build_dataset(h, visualize=False, train=True)
    batch = ds.collate_batch_train([ds[0], ds[1]])["ego"]
    assert "processed_radar" in batch and "processed_lidar" not in batch
    assert batch["processed_radar"]["voxel_features"].shape[0] > 0
    torch.manual_seed(0)
    model = create_model(h).train()
    assert list(model.branches) == ["radar"]
    assert ("attention" in h["model"]["args"]) == (model.pipeline.attention.pre is not None)
    out = model(batch)
    assert out["psm"].shape[-2:] == batch["label_dict"]["pos_equal_one"].shape[1:3]
    assert out["doppler_mask"].shape[0] == 2
    loss = create_loss(h)(out, batch["label_dict"])
    assert torch.isfinite(loss)
    loss.backward()
    grads = [p.grad for p in model.branches["radar"].parameters() if p.grad is not None]
    assert grads and any(float(g.abs().sum()) > 0 for g in grads)  # the radar branch is trained
    # the detections come from the radar: other radar features give another output
    model.eval()
    with torch.no_grad():
        a = model(batch)["psm"]
        batch["processed_radar"]["voxel_features"] = batch["processed_radar"]["voxel_features"] * 0.0
        b = model(batch)["psm"]
    assert not torch.allclose(a, b)


@pytest.mark.parametrize("name", ["where2comm_r", "where2comm_r_a"])
def test_paper_scale_radar_only_variant_builds_without_a_lidar_branch(name):
    h = load_hypes(os.path.join(ROOT, "opv2v_r", f"{name}.yaml"))
    model = create_model(h)
    assert list(model.branches) == ["radar"]
    lr = create_model(load_hypes(os.path.join(ROOT, "opv2v_r", f"{name.replace('_r', '_lr', 1)}.yaml")))
    # LR's parameters minus its LiDAR branch and the backbone's wider first convolution
    n = sum(p.numel() for p in model.parameters())
    assert n < sum(p.numel() for p in lr.parameters())
