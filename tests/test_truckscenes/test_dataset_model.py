"""TruckScenesDataset batches through the registry, the PP family trains on them, and errors are clear."""
from __future__ import annotations

import sys

import numpy as np
import pytest

DEVKIT_REASON = ("needs the optional package truckscenes-devkit (module truckscenes.truckscenes): "
                 "pip install 'opencood-radar[truckscenes]'")
import torch

pytest.importorskip("truckscenes.truckscenes", reason=DEVKIT_REASON)

import opencood_radar.data.sources.truckscenes as tsd  # noqa: E402
import opencood_radar.data.sources.truckscenes_split as tss  # noqa: E402
from opencood_radar.data.doppler import RADAR_FEATURE_DIM  # noqa: E402
from opencood_radar.config.radar_schema import radar_columns  # noqa: E402
from opencood_radar.registry import build_dataset, create_loss, create_model  # noqa: E402


def test_batch_dict_mirrors_the_fusion_dataset(ts_hypes):
    ds = build_dataset(ts_hypes("pp_lr_a_vel_temp", split_by="sample"), train=True)
    assert len(ds) > 2
    batch = ds.collate_batch_train([ds[0], ds[1]])["ego"]
    for key in ("object_bbx_center", "object_bbx_mask", "object_ids", "record_len", "pairwise_t_matrix",
                "lidar_pose", "anchor_box", "label_dict", "transformation_matrix", "processed_lidar",
                "processed_radar"):
        assert key in batch, key
    assert batch["record_len"].tolist() == [1, 1]
    assert batch["object_bbx_center"].shape == (2, ds.max_num, 7)
    assert batch["processed_radar"]["voxel_features"].shape[-1] == RADAR_FEATURE_DIM
    assert batch["processed_lidar"]["voxel_features"].shape[-1] == 4
    assert set(batch["processed_radar"]["voxel_coords"][:, 0].tolist()) == {0, 1}
    m = batch["object_bbx_mask"][0].bool()
    assert m.sum() > 0 and len(batch["object_ids"][0]) == int(m.sum())
    assert batch["label_dict"]["pos_equal_one"].sum() > 0
    # order hwl: cars are longer than wide, h about 1.6 m
    b = batch["object_bbx_center"][0][m]
    assert torch.all(b[:, 5] > b[:, 4]) and torch.allclose(b[:, 3], torch.full_like(b[:, 3], 1.6))
    lidar_only = build_dataset(ts_hypes("pp_l", split_by="sample"), train=True)[0]["ego"]
    assert "processed_radar" not in lidar_only and "processed_lidar" in lidar_only


@pytest.mark.parametrize("variant", ["pp_l", "pp_lr_a_vel_temp"])
def test_forward_backward_and_post_process(ts_hypes, variant):
    h = ts_hypes(variant, split_by="sample")
    ds = build_dataset(h, train=True)
    batch = ds.collate_batch_train([ds[0], ds[1]])["ego"]
    torch.manual_seed(0)
    model = create_model(h).train()
    out = model(batch)
    assert out["psm"].shape[-2:] == batch["label_dict"]["pos_equal_one"].shape[1:3]
    loss = create_loss(h)(out, batch["label_dict"])
    assert torch.isfinite(loss)
    loss.backward()
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)
    # test-time path (batch of one) through post_process, as the inference tool calls it
    test = build_dataset(h, train=False)
    tb = test.collate_batch_test([test[0]])
    model.eval()
    with torch.no_grad():
        o = model(tb["ego"])
    pred, score, gt = test.post_process(tb, {"ego": o})
    assert gt.shape[1:] == (8, 3) and gt.shape[0] == int(tb["ego"]["object_bbx_mask"].sum())
    assert (pred is None and score is None) or pred.shape[0] == score.shape[0]


def test_missing_devkit_is_a_clear_error(ts_hypes, monkeypatch):
    monkeypatch.setitem(sys.modules, "truckscenes", None)  # import truckscenes -> ImportError
    monkeypatch.setattr(tss, "_DB_CACHE", {})
    with pytest.raises(ImportError, match="pip install truckscenes-devkit"):
        build_dataset(ts_hypes("pp_l"), train=True)


def test_wrong_dataroot_or_version(ts_hypes, tmp_path):
    with pytest.raises(FileNotFoundError, match="truckscenes.dataroot"):
        build_dataset(ts_hypes("pp_l", dataroot=str(tmp_path / "nowhere")), train=True)
    with pytest.raises(FileNotFoundError, match=r"truckscenes.version: .*v9.9-mini.*found.*v1.2-mini"):
        build_dataset(ts_hypes("pp_l", version="v9.9-mini"), train=True)


def test_bad_config_keys_fail_loudly(ts_hypes):
    with pytest.raises(ValueError, match="split_fractons"):
        build_dataset(ts_hypes("pp_l", split_fractons=[0.8, 0.1, 0.1]), train=True)
    with pytest.raises(ValueError, match="split_by"):
        build_dataset(ts_hypes("pp_l", split_by="frame"), train=True)
    h = ts_hypes("pp_l")
    h["modality"]["camera"] = True
    with pytest.raises(ValueError, match="modality.camera"):
        build_dataset(h, train=True)
    h = ts_hypes("pp_l")
    h["root_dir"] = h["root_dir"].replace("train", "rainy_days")
    with pytest.raises(ValueError, match="split folder name"):
        build_dataset(h, train=True)


def test_empty_split_is_an_error(ts_hypes):
    h = ts_hypes("pp_l")  # split by scene: the two foggy scenes all go to fog/train
    h["validate_dir"] = h["validate_dir"].replace("validate", "test_fog")
    with pytest.raises(ValueError, match="holds no samples"):
        build_dataset(h, train=False)
    h = ts_hypes("pp_l", fog_eval="all")  # zero-shot on the whole foggy subset
    h["validate_dir"] = h["validate_dir"].replace("validate", "test_fog")
    assert len(build_dataset(h, train=False)) == 6


def test_closest_matches_the_devkit_and_version_autodetect(ts_hypes, ts_db):
    h = ts_hypes("pp_l", split_by="sample")
    del h["truckscenes"]["version"]  # the tiny root holds one version folder
    ds = build_dataset(h, train=True)
    assert ds.version == ts_db.version
    stamps = sorted(r["timestamp"] for r in ts_db.ego_pose)
    probes = [stamps[0] - 5, stamps[-1] + 5] + [t + d for t in stamps[::37] for d in (-1000, 0, 999, 1000, 1001)]
    for t in probes:
        assert ds.closest("ego_pose", t)["token"] == ts_db.getclosest("ego_pose", t)["token"]


def test_doppler_sanity_reports_key_frame_returns(ts_hypes):
    ds = build_dataset(ts_hypes("pp_lr", split_by="sample"), train=True)
    rep = tsd.doppler_sanity(ds, samples=2)
    c = radar_columns()
    feats = [ds.radar_features(s, ds.reference_pose(s)) for s in (ds.ts.get("sample", t) for t in ds.sample_tokens[:2])]
    key = np.concatenate([f[f[:, c["dt"]] == 0] for f in feats])  # key-frame returns only, not history sweeps
    assert rep["points"] == len(key) > 0
    assert rep["median_abs_v_rel"] == pytest.approx(float(np.median(np.abs(key[:, c["v_rel"]]))))
    assert rep["median_abs_v_r"] == pytest.approx(float(np.median(np.abs(key[:, c["v_r"]]))))
    # the truck moves: Eq. (1) changed the radial speeds (the tiny world's radar sees mostly moving actors, so
    # the compensated median is not near 0 here; on real data most returns are static and it is)
    assert abs(rep["median_abs_v_r"] - rep["median_abs_v_rel"]) > 0.5
