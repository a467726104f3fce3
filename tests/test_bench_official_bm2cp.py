"""The bench's BM2CP comparison (opencood_radar.bench.official_bm2cp) without BM2CP's code: the input adapter
(camera geometry, depth levels, pass-through of the point cloud), the skip line when the official packages are
missing, the checkout check, our model at the bench configuration and the target row."""
from __future__ import annotations

import bisect
import json
import os
import sys

import pytest
import torch

from opencood_radar.bench import official_bm2cp as ob
from opencood_radar.bench.official import _InertModule
from opencood_radar.bench.report import evaluate_targets
from opencood_radar.models.camera import LiftSplat

D_MIN, D_MAX, BINS = 2.0, 50.0, 48
GRID_CONF = {"xbound": [-12.8, 12.8, 0.4], "ybound": [-6.4, 6.4, 0.4], "zbound": [-3.0, 1.0, 4.0],
             "ddiscr": [D_MIN, D_MAX, BINS], "mode": "LID"}


def rotation(g):
    q, r = torch.linalg.qr(torch.randn(3, 3, generator=g, dtype=torch.float64))
    q = q * torch.sign(torch.diagonal(r))
    return q if torch.det(q) > 0 else -q


def fake_batch(n_cav=2, n_cam=3, hw=(16, 24), seed=0):
    """A collated batch as our dataset writes it (cameras on), random camera poses."""
    g = torch.Generator().manual_seed(seed)
    H, W = hw
    E = torch.zeros(n_cav, n_cam, 4, 4, dtype=torch.float64)
    for i in range(n_cav):
        for j in range(n_cam):
            E[i, j, :3, :3] = rotation(g)
            E[i, j, :3, 3] = torch.randn(3, generator=g, dtype=torch.float64) * 2
            E[i, j, 3, 3] = 1.0
    K = torch.tensor([[20.0, 0.0, W / 2], [0.0, 21.0, H / 2], [0.0, 0.0, 1.0]]).expand(n_cav, n_cam, 3, 3)
    depth = torch.zeros(n_cav, n_cam, 1, H, W)
    depth[..., ::3, ::5] = torch.rand(depth[..., ::3, ::5].shape, generator=g) * 60.0
    M = 7
    lidar = {"voxel_features": torch.randn(M, 32, 4, generator=g), "voxel_num_points": torch.randint(1, 33, (M,)),
             "voxel_coords": torch.randint(0, 4, (M, 4))}
    return {"image_inputs": {"imgs": torch.randn(n_cav, n_cam, 3, H, W, generator=g), "intrins": K.clone(),
                             "extrinsics": E.float(), "depth_map": depth},
            "processed_lidar": lidar, "record_len": [n_cav], "pairwise_t_matrix": torch.eye(4).expand(1, 5, 5, 4, 4)}


def test_adapter_shapes_and_pass_through():
    b = fake_batch()
    o = ob.official_bm2cp_inputs(b, GRID_CONF)
    im = o["image_inputs"]
    assert im["imgs"] is b["image_inputs"]["imgs"] and im["intrins"] is b["image_inputs"]["intrins"]
    assert im["rots"].shape == (2, 3, 3, 3) and im["trans"].shape == (2, 3, 3)
    assert torch.equal(im["post_rots"], torch.eye(3).expand(2, 3, 3, 3)) and torch.equal(im["post_trans"], torch.zeros(2, 3, 3))
    assert im["depth_map"].shape == (2, 3, 16, 24) and im["depth_map"].dtype == torch.float32
    for k in ("voxel_features", "voxel_coords", "voxel_num_points"):
        assert o["processed_lidar"][k] is b["processed_lidar"][k]
    assert torch.equal(o["record_len"], torch.tensor([2])) and o["pairwise_t_matrix"] is b["pairwise_t_matrix"]
    fresh = ob.fresh_official_inputs(o)  # the official forward writes into depth_map: a copy per call
    assert fresh["image_inputs"]["depth_map"] is not im["depth_map"]
    assert torch.equal(fresh["image_inputs"]["depth_map"], im["depth_map"]) and fresh["image_inputs"]["imgs"] is im["imgs"]


def test_adapter_rots_trans_reproduce_our_camera_projection():
    """A LiDAR point projected by our camera model (pixel = K E^-1 X) comes back at X through the official
    lift ``rots K^-1 post_rots^-1 ([u, v, d] - post_trans) * (d, d, 1) + trans``, and the adapter's pose lifts our
    whole pixel frustum to the points of our LiftSplat."""
    b = fake_batch()
    o = ob.official_bm2cp_inputs(b, GRID_CONF)["image_inputs"]
    E, K = b["image_inputs"]["extrinsics"].double(), b["image_inputs"]["intrins"].double()
    X = torch.tensor([3.0, -1.5, 0.5, 1.0], dtype=torch.float64)
    for i in range(2):
        for j in range(3):
            cam = torch.linalg.solve(E[i, j], X)[:3]
            uvd = K[i, j] @ cam
            u, v, d = uvd[0] / uvd[2], uvd[1] / uvd[2], uvd[2]
            p = torch.linalg.solve(o["post_rots"][i, j].double(), torch.stack([u, v, d]) - o["post_trans"][i, j].double())
            p = torch.stack([p[0] * p[2], p[1] * p[2], p[2]])
            back = o["rots"][i, j].double() @ torch.linalg.solve(K[i, j], p) + o["trans"][i, j].double()
            assert torch.allclose(back, X[:3], atol=1e-4), (i, j, back)
    ls = LiftSplat(GRID_CONF, 8, img_downsample=8)
    pix = ls.pixel_frustum(2, 3, 16, 24, "cpu").double()  # (D, fH, fW, 3): (u d, v d, d)
    ours = ls.frustum_points(b["image_inputs"]["intrins"].reshape(6, 3, 3), b["image_inputs"]["extrinsics"].reshape(6, 4, 4),
                             2, 3, 16, 24).double()
    A = o["rots"].reshape(6, 3, 3).double() @ torch.linalg.inv(K.reshape(6, 3, 3))
    theirs = torch.einsum("mij,dhwj->mdhwi", A, pix) + o["trans"].reshape(6, 1, 1, 1, 3).double()
    assert torch.allclose(ours, theirs, atol=1e-3)


def test_depth_levels_follow_the_official_dataset():
    """Per pixel ``bisect_left(bin starts, d) - 1``; -1 for no depth or below d_min; beyond d_max the last bin."""
    delta = 2.0 * (D_MAX - D_MIN) / (BINS * (BINS + 1))
    starts = [float(torch.tensor(D_MIN + delta * i * (i + 1) / 2.0, dtype=torch.float32)) for i in range(BINS)]
    values = [0.0, 1.0, D_MIN, starts[5], float(torch.nextafter(torch.tensor(starts[5]), torch.tensor(99.0))), 30.0, D_MAX, 60.0, 120.0]
    got = ob.official_depth_bins(torch.tensor(values), D_MIN, D_MAX, BINS, "LID").tolist()
    want = [bisect.bisect_left(starts, v) - 1 if v >= D_MIN else -1 for v in values]
    assert got == want
    assert got[:4] == [-1, -1, -1, 4] and got[4] == 5 and got[-1] == BINS - 1
    b = fake_batch()
    dm = ob.official_bm2cp_inputs(b, GRID_CONF)["image_inputs"]["depth_map"]
    src = b["image_inputs"]["depth_map"][:, :, 0]
    assert torch.equal(dm < 0, src < D_MIN) and int(dm.max()) <= BINS - 1


def fake_checkout(root):
    for p in (os.path.join(*ob.OFFICIAL_BM2CP["module"].split(".")) + ".py", ob.OFFICIAL_BM2CP["hypes"]):
        os.makedirs(os.path.dirname(os.path.join(root, p)), exist_ok=True)
        open(os.path.join(root, p), "w").close()
    return str(root)


def test_missing_packages_skip_with_their_names(tmp_path, monkeypatch):
    repo = fake_checkout(tmp_path)
    assert ob.is_bm2cp_checkout(repo) and not ob.is_bm2cp_checkout(str(tmp_path / "nothing"))
    monkeypatch.setattr(ob, "missing_official_deps", lambda *a: ("efficientnet_pytorch",))
    r = ob.section_official_bm2cp(repo, repeats=1)
    assert r["rows"] == [] and "efficientnet_pytorch" in r["skipped"] and "pip install --target" in r["skipped"]
    for kw in ({"official_bm2cp_repo": repo}, {"official_repo": repo}):  # a BM2CP checkout given as --official_repo
        s = ob.section_official_with_bm2cp(quick=True, repeats=1, **kw)
        assert s["rows"] == [] and "efficientnet_pytorch" in s["bm2cp_skipped"] and "where2comm" in s
        rows = evaluate_targets({"official": s})
        assert [t["met"] for t in rows] == ["not measured", "not measured"] and "BM2CP-LC" in rows[1]["target"]
    with pytest.raises(ModuleNotFoundError, match="einops"):
        monkeypatch.setattr(ob, "missing_official_deps", lambda *a: ("einops",))
        ob.build_official_bm2cp(repo)


def test_missing_deps_look_past_stand_ins(monkeypatch):
    assert ob.missing_official_deps(("no_such_package_xyz", "torch")) == ("no_such_package_xyz",)
    monkeypatch.setitem(sys.modules, "no_such_package_abc", _InertModule("no_such_package_abc"))
    assert ob.missing_official_deps(("no_such_package_abc",)) == ("no_such_package_abc",)


def test_a_folder_without_bm2cp_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match=r"point_pillar_bm2cp\.py not found.*byzhaoAI/BM2CP"):
        ob.section_official_bm2cp(str(tmp_path), repeats=1)


def test_bench_configuration_builds_and_takes_the_official_keys():
    """Ours at the bench geometry: grid 256 x 128 x 1, the camera grid equal to it in x / y and the official YAML's
    one [-10, 10] m slab in z (as many slices: one; before, ours needed the point-cloud z), 96 x 160 images; the key list
    BM2CP's constructor gives (tests/test_models/fixtures/official_keys/bm2cp.json: shapes independent of the
    grid) loads strictly through the ``bm2cp`` layout."""
    from opencood_radar.models.official_checkpoints import load_official
    from opencood_radar.registry import create_model

    h = ob.bm2cp_official_hypes()
    a = h["model"]["args"]
    assert list(a["pc_params"]["point_pillar_scatter"]["grid_size"]) == [256, 128, 1]
    assert a["img_params"]["grid_conf"]["zbound"] == [-10.0, 10.0, 20.0] and h["camera"]["final_dim"] == [96, 160]
    assert "lift_splat" not in a["img_params"]  # the released rules are the defaults
    with open(os.path.join(os.path.dirname(__file__), "test_models", "fixtures", "official_keys", "bm2cp.json")) as f:
        doc = json.load(f)
    g = torch.Generator().manual_seed(0)
    sd = {k: (torch.zeros(s, dtype=torch.long) if k.endswith("num_batches_tracked") else torch.randn(s, generator=g))
          for k, s in doc["keys"]}
    model = create_model(h)
    layout, skipped = load_official(model, sd, "bm2cp")
    assert layout == "bm2cp" and all(k.startswith("camencode.trunk._") for k in skipped)
    assert torch.equal(model.state_dict()["pipeline.head.cls_head.weight"], sd["cls_head.weight"])


def test_the_section_without_checkouts_names_both_options():
    r = ob.section_official_with_bm2cp(quick=True, repeats=1)
    assert r["rows"] == [] and "--official_repo" in r["skipped"] and "--official_bm2cp_repo" in r["skipped"]
    assert evaluate_targets({"official": r})[0]["met"] == "not measured"


def test_bm2cp_target_row():
    ok = evaluate_targets({"official": {"bm2cp_step_ratio_wall": 0.65, "bm2cp_step_ratio_cpu": 0.66, "bm2cp_cavs": 3,
                                        "bm2cp_grid": "256x128x1"}})
    assert ok[0]["met"] is True and "BM2CP-LC" in ok[0]["target"] and "0.9x" in ok[0]["target"]
    bad = evaluate_targets({"official": {"bm2cp_step_ratio_wall": 0.95, "bm2cp_step_ratio_cpu": 0.9}})
    assert bad[0]["met"] is False and bad[0]["cpu time ratio"] == 0.9
