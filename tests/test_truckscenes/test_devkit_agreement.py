"""The tiny TruckScenes-format set opens in the devkit, and our loader's points / boxes agree with the
devkit's own readings (LidarPointCloud / RadarPointCloud.from_file, get_boxes + boxes_to_sensor)."""
from __future__ import annotations

import numpy as np
import pytest

DEVKIT_REASON = ("needs the optional package truckscenes-devkit (module truckscenes.truckscenes): "
                 "pip install 'opencood-radar[truckscenes]'")

pytest.importorskip("truckscenes.truckscenes", reason=DEVKIT_REASON)
pytest.importorskip("pyquaternion", reason=DEVKIT_REASON)

from functools import reduce  # noqa: E402

from pyquaternion import Quaternion  # noqa: E402
from truckscenes.utils.data_classes import LidarPointCloud, RadarPointCloud  # noqa: E402
from truckscenes.utils.geometry_utils import transform_matrix  # noqa: E402

from opencood_radar.registry import build_dataset  # noqa: E402
from opencood_radar.sim.truckscenes_writer import TABLES, TruckScenesWriterError, write_tiny_truckscenes  # noqa: E402



def test_devkit_opens_every_table_and_sample_data(ts_db, ts_meta):
    _, n_scenes, n_samples = ts_meta
    for t in TABLES:
        assert len(getattr(ts_db, t)) > 0, t
    assert len(ts_db.scene) == n_scenes and len(ts_db.sample) == n_scenes * n_samples
    s = ts_db.sample[0]
    mods = [ts_db.get("sample_data", tok)["sensor_modality"] for tok in s["data"].values()]
    assert mods.count("lidar") == 6 and mods.count("radar") == 6
    for ch, tok in s["data"].items():
        path, boxes, intr = ts_db.get_sample_data(tok)
        cls = LidarPointCloud if "LIDAR" in ch else RadarPointCloud
        pc = cls.from_file(path)
        assert pc.points.shape[0] == cls.nbr_dims() and pc.points.shape[1] > 0, ch
        assert len(boxes) == len(s["anns"]) and intr is None
    # radar history exists through the prev pointers for the first sample
    sd = ts_db.get("sample_data", s["data"]["RADAR_LEFT_FRONT"])
    assert sd["prev"] and not ts_db.get("sample_data", sd["prev"])["is_key_frame"]


def _devkit_points(ts, sample, ch, ref_from_global, frame_height):
    sd = ts.get("sample_data", sample["data"][ch])
    cs = ts.get("calibrated_sensor", sd["calibrated_sensor_token"])
    pose = ts.get("ego_pose", sd["ego_pose_token"])
    cls = LidarPointCloud if sd["sensor_modality"] == "lidar" else RadarPointCloud
    pc = cls.from_file(ts.get_sample_data_path(sd["token"]))
    T = reduce(np.dot, [ref_from_global, transform_matrix(pose["translation"], Quaternion(pose["rotation"])),
                        transform_matrix(cs["translation"], Quaternion(cs["rotation"]))])
    pc.transform(T)
    pts = pc.points.T.copy()
    pts[:, 2] -= frame_height
    return pts


@pytest.mark.parametrize("sample_index", [1, 4])  # a straight-driving and a turning (yaw-rate) scene
def test_points_agree_with_devkit(ts_hypes, ts_db, sample_index):
    ds = build_dataset(ts_hypes("pp_lr", split_by="sample"), train=True)
    s = ts_db.sample[sample_index]
    T_ref = ds.reference_pose(s)
    ref_pose = ts_db.getclosest("ego_pose", s["timestamp"])
    ref_from_global = transform_matrix(ref_pose["translation"], Quaternion(ref_pose["rotation"]), inverse=True)
    fh = ds.cfg.frame_height
    lid = ds.lidar_points(s, T_ref)
    dev_l = np.concatenate([_devkit_points(ts_db, s, ch, ref_from_global, fh)
                            for ch in sorted(s["data"]) if ch.startswith("LIDAR")])
    assert lid.shape == dev_l.shape
    np.testing.assert_allclose(lid, dev_l, atol=2e-3)
    rad = ds.radar_features(s, T_ref)  # history_frames 0 in pp_lr: key-frame sweeps only
    dev_r = np.concatenate([_devkit_points(ts_db, s, ch, ref_from_global, fh)
                            for ch in sorted(s["data"]) if ch.startswith("RADAR")])
    assert rad.shape[0] == dev_r.shape[0] and np.all(rad[:, 7] == 0)
    np.testing.assert_allclose(rad[:, :3], dev_r[:, :3], atol=2e-3)
    # v_rel = devkit's vrel vector (now in the reference frame) projected on the line of sight
    S_origins = []
    for ch in sorted(s["data"]):
        if ch.startswith("RADAR"):
            sd = ts_db.get("sample_data", s["data"][ch])
            n = len(RadarPointCloud.from_file(ts_db.get_sample_data_path(sd["token"])).points.T)
            cs = ts_db.get("calibrated_sensor", sd["calibrated_sensor_token"])
            pose = ts_db.get("ego_pose", sd["ego_pose_token"])
            o = ref_from_global @ transform_matrix(pose["translation"], Quaternion(pose["rotation"])) @ \
                np.r_[cs["translation"], 1.0]
            S_origins.append(np.tile(o[:3] - [0, 0, fh], (n, 1)))
    u = dev_r[:, :3] - np.concatenate(S_origins)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    np.testing.assert_allclose(rad[:, 3], (dev_r[:, 3:6] * u).sum(1), atol=1e-3)


def test_boxes_agree_with_devkit(ts_hypes, ts_db):
    ds = build_dataset(ts_hypes("pp_l", split_by="sample"), train=True)
    n_checked = 0
    for s in ts_db.sample[:6]:
        T_ref = ds.reference_pose(s)
        ours, ids = ds.gt_boxes(s, T_ref)
        sd_tok = s["data"]["LIDAR_TOP_FRONT"]
        ref_pose = ts_db.getclosest("ego_pose", s["timestamp"])
        ident = {"translation": [0.0, 0.0, 0.0], "rotation": [1.0, 0.0, 0.0, 0.0]}
        dev = ts_db.boxes_to_sensor(ts_db.get_boxes(sd_tok), ref_pose, ident)
        by_inst = {ts_db.get("sample_annotation", b.token)["instance_token"]: b for b in dev}
        for box, inst in zip(ours, ids):
            b = by_inst[inst]
            assert b.name == "vehicle.car"
            np.testing.assert_allclose(box[:3] + [0, 0, ds.cfg.frame_height], b.center, atol=1e-6)
            np.testing.assert_allclose(box[3:6], [b.wlh[2], b.wlh[0], b.wlh[1]], atol=1e-6)  # h, w, l
            yaw = b.orientation.yaw_pitch_roll[0]
            assert abs((box[6] - yaw + np.pi) % (2 * np.pi) - np.pi) < 1e-6
            n_checked += 1
    assert n_checked >= 6


def test_gt_filters_class_hits_and_range(ts_hypes, ts_db):
    """Only cars, only boxes hit by >= 1 point (annotation counts and our own counts agree), inside range."""
    h = ts_hypes("pp_l", split_by="sample")
    wide = [-100.0, -100.0, -10.0, 100.0, 100.0, 10.0]
    h["postprocess"]["gt_range"] = wide
    ds = build_dataset(h, train=True)
    ds_pts = build_dataset(ts_hypes("pp_l", split_by="sample", hit_source="points"), train=True)
    ds_pts.gt_range = wide
    for s in ts_db.sample[:6]:
        T_ref = ds.reference_pose(s)
        boxes, ids = ds.gt_boxes(s, T_ref)
        anns = [ts_db.get("sample_annotation", t) for t in s["anns"]]
        cars = [a for a in anns if a["category_name"] == "vehicle.car"]
        hit = {a["instance_token"] for a in cars if a["num_lidar_pts"] + a["num_radar_pts"] > 0}
        assert set(ids) == hit and len(hit) < len(cars)  # the far car (never hit) is dropped
        assert all(a["category_name"] == "vehicle.car" for a in anns if a["instance_token"] in ids)
        pts = np.concatenate([ds_pts.lidar_points(s, T_ref)[:, :3], ds_pts.radar_features(s, T_ref)[:, :3]])
        _, ids_pts = ds_pts.gt_boxes(s, T_ref, pts)
        assert set(ids_pts) == hit
    # the tiny range keeps fewer boxes, all fully inside it
    ds_small = build_dataset(ts_hypes("pp_l", split_by="sample"), train=True)
    b_small, _ = ds_small.gt_boxes(ts_db.sample[0], ds_small.reference_pose(ts_db.sample[0]))
    r = np.asarray(ds_small.gt_range)
    assert np.all(np.abs(b_small[:, :2]) < r[3:5])


def test_writer_refuses_existing_version_folder(ts_root, ts_meta):
    with pytest.raises(TruckScenesWriterError, match="already exists"):
        write_tiny_truckscenes(str(ts_root), version=ts_meta[0], scenes=1, samples_per_scene=2)
    with pytest.raises(TruckScenesWriterError, match="samples_per_scene"):
        write_tiny_truckscenes(str(ts_root / "other"), samples_per_scene=1)
