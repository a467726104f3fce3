"""No tensor made without a device, on batches from the dataset (not the synthetic ``make_batch``).

Every shipped variant builds its own dataset on a small simulated split (its geometry, radar history, temporal
frames, cameras; AttFuse w/MDD with its clean reference LiDAR) with a mixed fleet, so the per-agent
availability masks are in the batch (the ego without radar, the first collaborator without LiDAR). Forward,
loss and backward (training) and the forward of evaluation run with torch's default device set to ``meta``:
a tensor made in ``forward`` without ``device=`` lands on ``meta`` and mixing it with the CPU inputs raises.
Every tiny variant in the fast suite; the paper's two models at paper scale (opv2v_r grid), marked ``slow``. The
parameters and inputs are real CPU tensors, so a paper-grid forward + backward is computed on the CPU (up to
minutes for Scope); the other families at paper scale are checked on an accelerator by ``bench --gpu-check`` (its
CPU-vs-GPU equality part runs each family's paper-scale model with every input on the GPU, where a tensor made
without a device lands on the CPU and the forward raises), not here.
"""
from __future__ import annotations

import pytest
import torch

from opencood_radar.bench.common import variant_files
from opencood_radar.bench.gpu_inputs import dataset_batch, simulate_inputs, variant_hypes
from opencood_radar.registry import create_loss, create_model
from opencood_radar.training.epoch import outputs_to_float

TINY = variant_files(["tiny"])
#: the paper's two models at paper scale (their variants share every part the check exercises; a CPU forward +
#: backward at the paper grid costs 25-50 s for these two and 60-110 s for AttFuse w/MDD and Scope, which the GPU
#: check covers instead)
PAPER_FAMILIES = ("opv2v_r/where2comm_lra", "opv2v_r/bm2cp_rca")
PAPER = {k: v for k, v in variant_files(["opv2v_r"]).items() if k in PAPER_FAMILIES}
VOXELIZE_ON_DEVICE = ["tiny/where2comm_lra", "tiny/bm2cp_rca", "tiny/pp_lr_a_vel_temp", "tiny/scope_lr"]


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    return simulate_inputs(str(tmp_path_factory.mktemp("meta_inputs")), cavs=3)


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _check(path, inputs, max_cav=3, voxelize_on=None):
    torch.manual_seed(0)
    h = variant_hypes(path, inputs, max_cav=max_cav, voxelize_on=voxelize_on)
    batch, _ = dataset_batch(h, train=True)
    ego = batch["ego"]
    avail = ego.get("modality_available")
    assert avail is not None, "the dataset batch has no availability masks: the fleet did not reach it"
    assert not bool(avail["radar"][0]), avail  # the ego carries no radar
    if avail["lidar"].numel() > 1:
        assert not bool(avail["lidar"][1]), avail
    model = create_model(h).train()
    crit = create_loss(h)
    with torch.device("meta"):
        out = model(ego)
        loss = crit(outputs_to_float(out), ego["label_dict"])
        loss.backward()
    assert loss.device.type == "cpu" and torch.isfinite(loss), loss
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert grads and all(g.device.type == "cpu" for g in grads)
    eval_batch, _ = dataset_batch(h, train=False)
    model.eval()
    with torch.no_grad(), torch.device("meta"):
        out = model(eval_batch["ego"])
    assert all(v.device.type == "cpu" for v in out.values() if isinstance(v, torch.Tensor))


@pytest.mark.parametrize("variant", sorted(TINY))
def test_tiny_variant_on_a_dataset_batch_makes_nothing_without_a_device(variant, inputs):
    _check(TINY[variant], inputs)


@pytest.mark.parametrize("variant", VOXELIZE_ON_DEVICE)
def test_voxelize_on_device_makes_nothing_without_a_device(variant, inputs):
    _check(TINY[variant], inputs, voxelize_on="device")


def test_paper_families_are_shipped():
    assert sorted(PAPER) == sorted(PAPER_FAMILIES), "a paper-scale family named here is not a shipped YAML"


@pytest.mark.slow
@pytest.mark.parametrize("variant", sorted(PAPER))
def test_paper_scale_variant_on_a_dataset_batch_makes_nothing_without_a_device(variant, inputs):
    _check(PAPER[variant], inputs, max_cav=2)


def test_mask_pillars_by_agent_follows_the_features_device():
    """The mask as a list, a numpy array or a CPU tensor, under a ``meta`` default device: the kept rows are
    those of the available agents and nothing lands on ``meta``."""
    import numpy as np

    from opencood_radar.models.fusion.collaborative_pipeline import mask_pillars_by_agent, modality_availability

    feats = torch.ones(4, 2)
    coords = torch.tensor([[0, 0, 0, 0], [1, 0, 0, 1], [2, 0, 1, 0], [1, 0, 1, 1]])
    for given in ([True, False, True], np.array([True, False, True]), torch.tensor([True, False, True])):
        with torch.device("meta"):
            a = modality_availability({"modality_available": {"radar": given}}, "radar", 3)
            out = mask_pillars_by_agent(feats, coords, a)
        assert out.device.type == "cpu"
        assert out[:, 0].tolist() == [1.0, 0.0, 1.0, 0.0]
    with pytest.raises(ValueError, match=r"modality_available'\]\['radar'\]"):
        modality_availability({"modality_available": {"radar": [True]}}, "radar", 3)
