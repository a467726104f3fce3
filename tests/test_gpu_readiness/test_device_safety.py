"""CPU-only checks of what a GPU run needs: no tensor made without a device, AMP-safe loss and decoding, and a
ceiling on the host synchronisations of one forward pass, for every shipped tiny variant."""
from __future__ import annotations

import os

import pytest
import torch

from opencood_radar.testing.synthetic_batch import make_batch
from opencood_radar.config import load_hypes
from opencood_radar.config.hypes_files import shipped_hypes
from opencood_radar.registry import build_postprocessor, create_loss, create_model

from sync_counter import count_host_syncs

TINY = shipped_hypes("tiny")
COOPERATIVE = sorted(v for v in TINY if v.startswith(("where2comm", "bm2cp", "scope", "slimcomm")))

# Host syncs per forward (training mode, batch of 2 samples with 2 + 1 CAVs), measured on this code; a change
# that adds a sync must raise the ceiling on purpose. See docs/gpu.md for the before/after table.
# scope: 6 (Scope-L) / 12 (Scope-LR, the radar VFE) in the pillar encoders of the current and previous frames, plus
# one read per sample and backbone level of how many cells query the agents (6 here; dense_queries: true, none)
SYNC_CEILING = {"where2comm": 10, "bm2cp": 8, "scope": 18, "slimcomm": 6}


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _setup(variant, seed=0):
    torch.manual_seed(seed)
    h = load_hypes(TINY[variant])
    model = create_model(h)
    batch = make_batch(h, record_len=(2, 1), proj_first=False, n_pillars=40, seed=seed)
    if h.get("temporal"):  # temporal models (Scope): the ego's previous frames, here copies of the current one
        from opencood_radar.data.fusion.temporal_frames import repeat_current_as_history
        repeat_current_as_history(batch, h["temporal"]["frames"])
    return h, model, batch


def _labels(out, seed=0):
    g = torch.Generator().manual_seed(seed)
    B, A, H, W = out["psm"].shape
    pos = (torch.rand(B, H, W, A, generator=g) > 0.995).float()
    targets = torch.randn(B, H, W, 7 * A, generator=g) * 0.3
    return {"pos_equal_one": pos, "neg_equal_one": 1 - pos, "targets": targets}


@pytest.mark.parametrize("variant", COOPERATIVE)
def test_no_tensor_without_a_device(variant):
    """Under a 'meta' default device any tensor made without ``device=`` lands on meta and mixing it with the CPU
    inputs raises: forward, loss and backward must not do that."""
    h, model, batch = _setup(variant)
    model.train()
    with torch.no_grad():
        labels = _labels(model(batch))
    crit = create_loss(h)
    with torch.device("meta"):
        out = model(batch)
        loss = crit(out, labels)
        loss.backward()
    assert out["psm"].device.type == "cpu" and loss.device.type == "cpu"
    assert torch.isfinite(loss)


@pytest.mark.parametrize("variant", ["where2comm_lra", "bm2cp_rca", "bm2cp_lc"])
def test_autocast_loss_and_boxes_match_fp32(variant):
    """CPU bf16 autocast stands in for CUDA fp16: the loss is computed in fp32 from the autocast outputs, and the
    decoded boxes of bf16 outputs stay within what bf16 rounding of the outputs allows."""
    h, model, batch = _setup(variant)
    model.eval()
    crit = create_loss(h)
    with torch.no_grad():
        out32 = model(batch)
        labels = _labels(out32)
        loss32 = crit(out32, labels)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out16 = model(batch)
            loss16 = crit(out16, labels)
    assert loss16.dtype == torch.float32  # the loss ran outside autocast
    assert out16["psm"].dtype == torch.float32 and out16["rm"].dtype == torch.float32  # the head runs in fp32
    rel = abs(float(loss16) - float(loss32)) / max(abs(float(loss32)), 1e-6)
    assert rel < 0.05, f"{variant}: bf16 loss {float(loss16):.5f} vs fp32 {float(loss32):.5f} (rel {rel:.3f})"
    # decoding: the same logits decoded from fp32 and from their bf16 rounding give centres within bf16's
    # relative precision (2**-8) times the anchor diagonal scale of the deltas
    pp = build_postprocessor(h["postprocess"], train=False)
    anchors = torch.as_tensor(pp.generate_anchor_box())
    rm = out32["rm"][:1]
    b32 = pp.delta_to_boxes3d(rm, anchors)
    b16 = pp.delta_to_boxes3d(rm.to(torch.bfloat16).float(), anchors)
    err = (b32[..., :2] - b16[..., :2]).abs().max()
    assert float(err) < 0.05 + 4.7 * 2 ** -8 * float(rm.abs().max()), float(err)


@pytest.mark.parametrize("variant", COOPERATIVE)
def test_host_syncs_per_forward_under_ceiling(variant):
    h, model, batch = _setup(variant)
    model.train()
    family = variant.split("_")[0]
    # a list (no read) and the (B,) long tensor our collate gives, as OpenCOOD's models expect (read once: +1)
    for record_len, extra in (([2, 1], 0), (torch.tensor([2, 1]), 1)):
        batch["record_len"] = record_len
        model(batch)  # warm-up (lazy caches)
        with count_host_syncs() as c:
            model(batch)
        n = sum(c.values())
        assert n <= SYNC_CEILING[family] + extra, (
            f"{variant}: {n} host syncs per forward with record_len {record_len!r} ({dict(c)}); "
            f"ceiling {SYNC_CEILING[family] + extra}")


def test_batched_device_voxeliser_syncs_twice():
    """``preprocess.args.voxelize_on: device``: the batched torch voxeliser reads the device twice (the number
    of (agent, voxel) groups and of kept voxels size its outputs) and has no boolean-mask gather."""
    from opencood_radar.ops.voxelize import voxelize_torch_ops

    g = torch.Generator().manual_seed(0)
    pts = torch.rand(3000, 4, generator=g) * torch.tensor([20.0, 10.0, 4.0, 1.0]) - torch.tensor([10.0, 5.0, 3.0, 0.0])
    cav = torch.randint(0, 3, (3000,), generator=g, dtype=torch.int32)
    with count_host_syncs() as c:
        voxelize_torch_ops(pts, cav, 3, [0.4, 0.4, 4.0], [-8.0, -4.0, -3.0, 8.0, 4.0, 1.0], 4, 100)
    assert sum(c.values()) == 2, dict(c)


def test_sync_counter_counts():
    t = torch.arange(5)
    with count_host_syncs() as c:
        t.tolist()
        t[0].item()
        torch.nonzero(t > 2)
        bool(t[1] > 0)
        t[t > 1]
    assert c["tolist"] == 1 and c["item"] == 1 and c["nonzero"] == 1 and c["__bool__"] == 1
    assert c["bool_mask_gather"] == 1
