"""Single-vehicle PointPillars family (PointPillarRadar): YAML diffs, forward + backward on a tiny batch."""
import glob
import os
import time

import pytest
import torch

from opencood_radar.config import load_hypes
from opencood_radar.loss.point_pillar_loss import PointPillarLoss
from opencood_radar.models.detectors.point_pillar_radar import PointPillarRadar
from opencood_radar.errors import ModelConfigError
from opencood_radar.registry import create_loss, create_model

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..", ".."))
ORDER = ["pp_l", "pp_lr", "pp_lr_a", "pp_lr_a_vel", "pp_lr_a_vel_temp"]
# keys (dotted prefixes) each step of the family may change, beyond ``name``
STEP_KEYS = {
    "pp_lr": {"modality.radar", "model.args.modality.radar", "model.args.radar_pillar", "model.args.doppler_mask"},
    "pp_lr_a": {"model.args.attention"},
    # Vel and Temp switch the same keys as in the Where2comm ladder (docs/reproduce.md, "Ablation ladder")
    "pp_lr_a_vel": {"model.args.radar_pillar.pillar_vfe.use_velocity", "model.args.radar_pillar.pillar_vfe.use_velocity_mlp"},
    "pp_lr_a_vel_temp": {"radar.history_frames", "model.args.radar_pillar.pillar_vfe.use_time_lag"},
}


def _hypes(folder, name):
    return load_hypes(os.path.join(ROOT, "hypes_yaml", folder, f"{name}.yaml"))


def _flatten(d, prefix=""):
    out = {}
    if isinstance(d, dict):
        for k, v in d.items():
            if k == "__file__":
                continue
            out.update(_flatten(v, f"{prefix}{k}."))
        if not d:
            out[prefix[:-1]] = {}
    else:
        out[prefix[:-1]] = d
    return out


def _changed(a, b):
    fa, fb = _flatten(a), _flatten(b)
    return {k for k in set(fa) | set(fb) if fa.get(k, "<absent>") != fb.get(k, "<absent>")}


@pytest.mark.parametrize("folder", ["truckscenes", "tiny"])
def test_family_files_differ_only_in_variant_keys(folder):
    files = sorted(os.path.basename(p)[:-5] for p in glob.glob(os.path.join(ROOT, "hypes_yaml", folder, "pp_*.yaml")))
    assert files == sorted(ORDER)
    hy = [_hypes(folder, n) for n in ORDER]
    for prev, cur, name in zip(hy[:-1], hy[1:], ORDER[1:]):
        changed = _changed(prev, cur) - {"name"}
        allowed = STEP_KEYS[name]
        stray = {k for k in changed if not any(k == a or k.startswith(a + ".") for a in allowed)}
        assert not stray, f"{folder}/{name}: unexpected changes {sorted(stray)}"
        for a in allowed:  # every declared change really happens
            assert any(k == a or k.startswith(a + ".") for k in changed), f"{folder}/{name}: {a} unchanged"


def test_truckscenes_geometry_is_nuscenes_aligned():
    h = _hypes("truckscenes", "pp_l")
    assert h["preprocess"]["cav_lidar_range"] == [-51.2, -51.2, -5.0, 51.2, 51.2, 3.0]
    assert h["preprocess"]["args"]["voxel_size"] == [0.2, 0.2, 8.0]
    assert h["model"]["args"]["lidar_pillar"]["point_pillar_scatter"]["grid_size"] == [512, 512, 1]
    m = create_model(h)
    assert m.backbone.stride == h["postprocess"]["anchor_args"]["feature_stride"]


def make_batch(hypes, B=2, M=40, Mr=25, P=6, seed=0):
    """A hand-made ``batch['ego']`` with the docs/design.md keys for a single-vehicle model."""
    g = torch.Generator().manual_seed(seed)
    rng = hypes["preprocess"]["cav_lidar_range"]
    vs = hypes["preprocess"]["args"]["voxel_size"]
    nx, ny, nz = hypes["model"]["args"]["lidar_pillar"]["point_pillar_scatter"]["grid_size"]
    stride = hypes["postprocess"]["anchor_args"]["feature_stride"]
    A = hypes["postprocess"]["anchor_args"]["num"]
    H, W = ny // stride, nx // stride

    def voxels(M, C):
        cells = torch.randperm(B * ny * nx, generator=g)[:M]
        b, y, x = cells // (ny * nx), (cells % (ny * nx)) // nx, cells % nx
        coords = torch.stack([b, torch.zeros_like(b), y, x], 1).long()
        num = torch.randint(1, P + 1, (M,), generator=g)
        f = torch.randn(M, P, C, generator=g)
        lo = torch.tensor([rng[0], rng[1]]) + torch.stack([x, y], 1).float() * torch.tensor(vs[:2])
        f[..., :2] = lo.unsqueeze(1) + torch.rand(M, P, 2, generator=g) * torch.tensor(vs[:2])
        f[..., 2] = rng[2] + torch.rand(M, P, generator=g) * vs[2]
        for m in range(M):
            f[m, num[m]:] = 0
        return {"voxel_features": f, "voxel_coords": coords, "voxel_num_points": num}

    lidar = voxels(M, 4)
    radar = voxels(Mr, 8)
    radar["voxel_features"][..., 3:7] *= 8.0  # m/s
    radar["voxel_features"][..., 7] = 0.0
    pos = torch.zeros(B, H, W, A)
    pos[0, 3, 4, 0] = 1
    pos[B - 1, 7, 2, 1] = 1
    batch = {
        "processed_lidar": lidar,
        "processed_radar": radar,
        "record_len": torch.ones(B, dtype=torch.long),
        "object_bbx_center": torch.zeros(B, 100, 7),
        "object_bbx_mask": torch.zeros(B, 100),
        "object_ids": [[] for _ in range(B)],
        "pairwise_t_matrix": torch.eye(4).expand(B, 1, 1, 4, 4).clone(),
        "lidar_pose": torch.zeros(B, 6),
        "anchor_box": torch.zeros(H, W, A, 7),
        "label_dict": {"pos_equal_one": pos, "neg_equal_one": 1 - pos,
                       "targets": torch.randn(B, H, W, 7 * A, generator=g) * 0.3},
        "transformation_matrix": torch.eye(4),
    }
    return batch


@pytest.mark.parametrize("variant", ORDER)
def test_variant_forward_backward(variant):
    torch.manual_seed(0)
    h = _hypes("tiny", variant)
    model = create_model(h)
    loss_fn = create_loss(h)
    batch = make_batch(h)
    if variant == "pp_l":  # LiDAR-only must not need radar
        del batch["processed_radar"]
    out = model(batch)
    B = 2
    A = h["postprocess"]["anchor_args"]["num"]
    H = h["postprocess"]["anchor_args"]["H"]
    W = h["postprocess"]["anchor_args"]["W"]
    assert out["psm"].shape == (B, A, H, W) and out["rm"].shape == (B, 7 * A, H, W)
    assert out["comm_rate"].dim() == 0 and out["comm_rate"] == 0
    if variant == "pp_l":
        assert "doppler_mask" not in out
    else:
        dm = out["doppler_mask"]
        assert dm.shape == (B, 1, 64, 64) and dm.min() >= 0 and dm.max() <= 1 and dm.max() > 0.5
    loss = loss_fn(out, batch["label_dict"])
    loss.backward()
    assert torch.isfinite(loss)
    for name, p in model.named_parameters():
        assert p.grad is not None, f"{variant}: no gradient for {name}"
    if variant.startswith("pp_lr_a"):
        for gate in (model.pre_fusion_gate, model.channel_gate, model.spatial_attention):
            assert gate.gamma_raw.grad.abs() > 0
    if variant in ("pp_lr_a_vel", "pp_lr_a_vel_temp"):
        assert model.radar_vfe.velocity_mlp is not None
    assert model.radar_vfe is None or model.radar_vfe.use_time_lag == (variant == "pp_lr_a_vel_temp")


def test_attention_at_zero_gain_equals_plain_model():
    """With all gains 0 the +A model computes exactly what the LR model with the same weights does."""
    torch.manual_seed(0)
    a = create_model(_hypes("tiny", "pp_lr_a")).eval()
    lr = create_model(_hypes("tiny", "pp_lr")).eval()
    missing = lr.load_state_dict(a.state_dict(), strict=False)
    assert missing.unexpected_keys and all(k.startswith("attention.") for k in missing.unexpected_keys)
    batch = make_batch(_hypes("tiny", "pp_lr"))
    with torch.no_grad():
        assert torch.equal(a(batch)["psm"], lr(batch)["psm"])


def _shrunk(h, half=6.4):
    """The tiny hypes on a smaller square range (faster training test): grid and anchor map follow."""
    rng = [-half, -half, -5.0, half, half, 3.0]
    vs = h["preprocess"]["args"]["voxel_size"]
    n = int(round(2 * half / vs[0]))
    h["preprocess"]["cav_lidar_range"] = list(rng)
    h["model"]["args"]["lidar_range"] = list(rng)
    for b in ("lidar_pillar", "radar_pillar"):
        sec = h["model"]["args"][b]
        sec["point_pillar_scatter"] = dict(sec["point_pillar_scatter"], grid_size=[n, n, 1])
    return h


def test_loss_decreases_on_fixed_batch():
    torch.manual_seed(0)
    h = _shrunk(_hypes("tiny", "pp_lr_a_vel_temp"))
    model = create_model(h)
    loss_fn = PointPillarLoss(h["loss"]["args"])
    batch = make_batch(h, B=1, M=30, Mr=20)
    opt = torch.optim.Adam(model.parameters(), lr=0.01)
    losses = []
    for _ in range(5):
        loss = loss_fn(model(batch), batch["label_dict"])
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < losses[0]


def _args(**over):
    a = dict(_hypes("tiny", "pp_lr_a")["model"]["args"])
    a.update(over)
    return a


def test_config_errors_name_the_key():
    with pytest.raises(ModelConfigError, match="backbone"):
        PointPillarRadar(_args(backbone={}))
    with pytest.raises(ModelConfigError, match="attention: needs"):
        PointPillarRadar(_args(doppler_mask=None))
    lp = _args()["lidar_pillar"]
    with pytest.raises(ModelConfigError, match="grid_size"):
        PointPillarRadar(_args(lidar_pillar=dict(lp, point_pillar_scatter={"num_features": 16, "grid_size": [32, 32, 1]})))
    with pytest.raises(ModelConfigError, match="num_features"):
        PointPillarRadar(_args(lidar_pillar=dict(lp, point_pillar_scatter={"num_features": 8})))
    with pytest.raises(ModelConfigError, match="radar_pillar: given"):
        PointPillarRadar(_args(modality={"lidar": True, "radar": False}, doppler_mask=None, attention=None))
    with pytest.raises(ModelConfigError, match="camera"):
        PointPillarRadar(_args(modality={"lidar": True, "radar": True, "camera": True}))


def test_runtime_errors():
    h = _hypes("tiny", "pp_lr")
    model = create_model(h)
    batch = make_batch(h)
    del batch["processed_radar"]
    with pytest.raises(KeyError, match="processed_radar"):
        model(batch)
    batch = make_batch(h)
    batch["record_len"] = torch.tensor([2])
    with pytest.raises(ValueError, match="single-vehicle"):
        model(batch)


def test_radar_only_model():
    a = _args(modality={"lidar": False, "radar": True}, lidar_pillar=None)
    model = PointPillarRadar(a)
    batch = make_batch(_hypes("tiny", "pp_lr_a"))
    del batch["processed_lidar"]
    assert model(batch)["psm"].shape[0] == 2


def test_print_params_and_latency(capsys):
    """Figures for the report (printed, not asserted): parameter counts and forward latency, tiny grid.

    The two models are timed interleaved, one thread, median of 15 forwards each (shared CPU: noisy).
    """
    models, batches, times = {}, {}, {}
    for v in ("pp_l", "pp_lr_a_vel_temp"):
        h = _hypes("tiny", v)
        torch.manual_seed(0)
        models[v] = create_model(h).eval()
        batches[v] = make_batch(h, B=1, M=300, Mr=60, P=8)
        times[v] = []
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with torch.no_grad():
            for v in models:
                models[v](batches[v])  # warm-up
            for _ in range(15):
                for v in models:
                    t0 = time.perf_counter()
                    models[v](batches[v])
                    times[v].append(time.perf_counter() - t0)
    finally:
        torch.set_num_threads(threads)
    rows = [(v, sum(p.numel() for p in models[v].parameters()), sorted(times[v])[len(times[v]) // 2] * 1e3)
            for v in models]
    with capsys.disabled():
        print("\n[pp-family, tiny grid 64x64 (anchor map 32x32), CPU 1 thread, batch 1, median of 15 forwards]")
        for v, n, ms in rows:
            print(f"  {v:18s} params {n:8d}  forward {ms:7.2f} ms")
        print(f"  latency ratio pp_lr_a_vel_temp / pp_l = {rows[1][2] / rows[0][2]:.2f}")
    assert rows[0][1] < rows[1][1]  # the radar branch and the gates add parameters


def test_former_schema_is_read_with_a_warning_naming_the_new_keys():
    """The flat keys (pillar_vfe, radar_pillar_vfe, point_pillar_scatter) and the short attention names of the
    former PointPillarRadar build the same model, warning with the new key for each."""
    new = _args()
    old = {k: v for k, v in new.items() if k not in ("lidar_pillar", "radar_pillar", "attention")}
    old["pillar_vfe"] = new["lidar_pillar"]["pillar_vfe"]
    old["point_pillar_scatter"] = new["lidar_pillar"]["point_pillar_scatter"]
    old["radar_pillar_vfe"] = new["radar_pillar"]["pillar_vfe"]
    old["attention"] = {"pre_fusion": new["attention"]["pre_fusion_gate"], "channel": new["attention"]["channel_gate"],
                        "spatial": new["attention"]["spatial_attention"]}
    with pytest.warns(FutureWarning) as rec:
        m_old = PointPillarRadar(old)
    msgs = " ".join(str(w.message) for w in rec)
    for o, n in (("model.args.pillar_vfe", "model.args.lidar_pillar.pillar_vfe"),
                 ("model.args.radar_pillar_vfe", "model.args.radar_pillar.pillar_vfe"),
                 ("model.args.point_pillar_scatter", "model.args.lidar_pillar.point_pillar_scatter"),
                 ("model.args.attention.pre_fusion", "model.args.attention.pre_fusion_gate"),
                 ("model.args.attention.channel", "model.args.attention.channel_gate"),
                 ("model.args.attention.spatial", "model.args.attention.spatial_attention")):
        assert f"{o} is deprecated; rename it to {n}" in msgs, o
    m_new = PointPillarRadar(new)
    assert {k: v.shape for k, v in m_old.state_dict().items()} == {k: v.shape for k, v in m_new.state_dict().items()}
    with pytest.warns(FutureWarning), pytest.raises(ModelConfigError, match="either"):
        PointPillarRadar(dict(new, pillar_vfe=new["lidar_pillar"]["pillar_vfe"]))


def test_single_vehicle_and_cooperative_models_share_their_parts():
    from opencood_radar.models.fusion.collaborative_pipeline import AttentionStages, PillarBranch

    m = create_model(_hypes("tiny", "pp_lr_a"))
    assert all(isinstance(b, PillarBranch) for b in m.branches.values()) and isinstance(m.attention, AttentionStages)
