"""RadarIntermediateFusionDataset on a hand-written frame folder (tests/test_data/synth.py)."""
import itertools
import os

import numpy as np
import pytest
import torch

from data_synth import build_ds
from data_synth import tiny_hypes, write_synthetic_split

from opencood_radar.registry import DATASETS, RegistryError, build_dataset

COMBOS = [c for c in itertools.product([False, True], repeat=3) if any(c)]


@pytest.mark.parametrize("mod", COMBOS, ids=lambda m: "L%dR%dC%d" % m)
def test_every_modality_combination_and_batch2(synth_root, mod):
    ds = build_ds(tiny_hypes(synth_root["split_dir"], modality=mod))
    assert len(ds) == 4 and ds.lidar_feature_dim == 4 and ds.radar_feature_dim == 8
    b = ds.collate_batch_train([ds[1], ds[3]])["ego"]
    n = int(b["record_len"].sum())
    assert b["record_len"].tolist() == [3, 3]
    assert b["object_bbx_center"].shape == (2, 20, 7) and b["object_bbx_mask"].shape == (2, 20)
    assert b["pairwise_t_matrix"].shape == (2, 5, 5, 4, 4) and b["lidar_pose"].shape == (n, 6)
    H, W, A, _ = b["anchor_box"].shape
    assert b["label_dict"]["pos_equal_one"].shape == (2, H, W, A)
    assert b["label_dict"]["targets"].shape == (2, H, W, 7 * A)
    assert b["label_dict"]["pos_equal_one"].sum() > 0  # the target and the CAV boxes get positive anchors
    assert ("processed_lidar" in b) == mod[0] and ("processed_radar" in b) == mod[1] and ("image_inputs" in b) == mod[2]
    for key, c in (("processed_lidar", 4), ("processed_radar", 8)):
        if key in b:
            v = b[key]
            assert v["voxel_features"].shape[2] == c and v["voxel_coords"].shape[1] == 4
            assert set(v["voxel_coords"][:, 0].unique().tolist()) == set(range(n))  # cav index over the batch
            assert v["voxel_features"].shape[0] == v["voxel_num_points"].shape[0] > 0
    if mod[2]:
        im = b["image_inputs"]
        assert im["imgs"].shape == (n, 4, 3, 16, 24) and im["depth_map"].shape == (n, 4, 1, 16, 24)
        assert im["intrins"].shape == (n, 4, 3, 3) and im["extrinsics"].shape == (n, 4, 4, 4)
        assert (im["depth_map"] > 0).any()
    with pytest.raises(ValueError, match="batch of 1"):
        ds.collate_batch_test([ds[0], ds[1]])
    assert ds.collate_batch_test([ds[0]])["ego"]["record_len"].tolist() == [3]


def test_gt_boxes_in_ego_frame_and_dedup(synth_root):
    ds = build_ds(tiny_hypes(synth_root["split_dir"]))
    e = ds[2]["ego"]
    ids = e["object_ids"]
    assert sorted(ids) == sorted(set(ids)) and 7 in ids  # deduplicated; target seen by every CAV
    box = e["object_bbx_center"][ids.index(7)]
    # target starts 25 m ahead, 3 m left in the heading frame, drives 15 m/s vs CAV 10 m/s -> +0.5 m/frame
    np.testing.assert_allclose(box[:2], [25.0 + 2 * 0.5, 3.0], atol=1e-3)
    np.testing.assert_allclose(box[3:6], [1.5, 1.8, 4.4], atol=1e-4)  # hwl
    np.testing.assert_allclose(box[6], 0.0, atol=1e-6)  # same heading as the ego
    assert e["object_bbx_mask"].sum() == len(ids)


def test_pairwise_matrix_and_proj_first(synth_root):
    ds = build_ds(tiny_hypes(synth_root["split_dir"]))
    e = ds[0]["ego"]
    T = e["pairwise_t_matrix"]
    # CAV 1 is 15 m behind and 4 m right of the ego: its origin maps to (-15, -4) in the ego frame
    np.testing.assert_allclose(T[1, 0][:3, 3], [-15.0, -4.0, 0.0], atol=1e-4)
    np.testing.assert_allclose(T[1, 0] @ T[0, 1], np.eye(4), atol=1e-6)
    np.testing.assert_allclose(T[3, 4], np.eye(4))  # padding
    dsp = build_ds(tiny_hypes(synth_root["split_dir"], proj_first=True))
    ep = dsp[0]["ego"]
    np.testing.assert_allclose(ep["pairwise_t_matrix"], np.tile(np.eye(4), (5, 5, 1, 1)))


def _points(vox):
    f, n = vox["voxel_features"], vox["voxel_num_points"]
    keep = np.arange(f.shape[1])[None, :] < n[:, None]
    return f[keep]


def test_proj_first_moves_points_into_ego_frame(synth_root):
    big = [-140.0, -40.0, -4.0, 140.0, 40.0, 4.0]
    kw = dict(history=1)
    h0, h1 = tiny_hypes(synth_root["split_dir"], **kw), tiny_hypes(synth_root["split_dir"], proj_first=True, **kw)
    for h in (h0, h1):
        h["preprocess"]["cav_lidar_range"] = big
        h["postprocess"]["anchor_args"]["cav_lidar_range"] = big
        h["preprocess"]["args"].update(voxel_size=[0.4, 0.4, 8.0], max_voxel_train=100000, max_points_per_voxel=64)
    e0, e1 = build_ds(h0)[1]["ego"], build_ds(h1)[1]["ego"]
    T = e0["pairwise_t_matrix"][1, 0]  # CAV 1 -> ego
    for key in ("processed_radar", "processed_lidar"):
        a, b = _points(e0[key][1]), _points(e1[key][1])
        a_xyz = a[:, :3] @ T[:3, :3].T + T[:3, 3]
        ka = np.lexsort(np.round(a_xyz, 2).T)
        kb = np.lexsort(np.round(b[:, :3], 2).T)
        assert a.shape == b.shape
        np.testing.assert_allclose(a_xyz[ka], b[kb, :3], atol=2e-3)
        if key == "processed_radar":  # v_rel, v_r, dt unchanged; (v_rx, v_ry) rotated by T
            np.testing.assert_allclose(a[ka][:, [3, 4, 7]], b[kb][:, [3, 4, 7]], atol=1e-5)
            np.testing.assert_allclose(a[ka][:, 5:7] @ T[:2, :2].T, b[kb][:, 5:7], atol=1e-4)


def test_visualize_and_post_process(synth_root):
    ds = build_ds(tiny_hypes(synth_root["split_dir"]), visualize=True)
    s = ds[1]
    assert s["ego"]["origin_lidar"].shape[1] == 4 and s["ego"]["origin_lidar"].shape[0] > 100
    batch = ds.collate_batch_test([s])
    H, W, A, _ = batch["ego"]["anchor_box"].shape
    out = {"ego": {"psm": torch.full((1, A, H, W), -20.0), "rm": torch.zeros((1, 7 * A, H, W))}}
    pred, score, gt = ds.post_process(batch, out)
    assert pred.shape[0] == 0 and score.shape[0] == 0
    assert gt.shape == (int(batch["ego"]["object_bbx_mask"].sum()), 8, 3)


def test_proj_first_rotates_velocity_components(tmp_path):
    # CAV 1 with a different heading is not possible in synth; rotate the ego instead: compare two frames of
    # reference by building the features directly
    from opencood_radar.data import doppler
    info = write_synthetic_split(tmp_path, "train", frames=2, n_cavs=2, camera=False)
    ds = build_ds(tiny_hypes(info["split_dir"], history=0))
    f = ds.radar_features(ds.scenarios[0], ds.scenarios[0].cavs[0], 1)
    T = np.eye(4)
    c, s = np.cos(0.7), np.sin(0.7)
    T[:2, :2] = [[c, -s], [s, c]]
    g = doppler.rotate_radar_features(f, T)
    np.testing.assert_allclose(np.hypot(g[:, 5], g[:, 6]), np.hypot(f[:, 5], f[:, 6]), atol=1e-4)
    np.testing.assert_allclose(g[:, 5:7], f[:, 5:7] @ T[:2, :2].T, atol=1e-4)
    np.testing.assert_allclose(g[:, 3:5], f[:, 3:5])


def test_comm_range_and_max_cav(synth_root):
    h = tiny_hypes(synth_root["split_dir"])
    h["fusion"]["args"]["comm_range"] = 20.0  # CAV 2 is 40 m ahead
    assert build_ds(h)[0]["ego"]["cav_num"] == 2
    h = tiny_hypes(synth_root["split_dir"])
    h["train_params"]["max_cav"] = 2
    ds = build_ds(h)
    e = ds[0]["ego"]
    assert e["cav_num"] == 2 and e["pairwise_t_matrix"].shape == (2, 2, 4, 4)


def test_registry_and_split_dirs(synth_root, tmp_path):
    assert "RadarIntermediateFusionDataset" in DATASETS
    h = tiny_hypes(synth_root["split_dir"], validate_dir=str(tmp_path / "nowhere"))
    with pytest.raises(FileNotFoundError, match="nowhere"):
        build_ds(h, train=False)
    assert len(build_ds(h, train=False, split_dir=synth_root["split_dir"])) == 4
    h["test_dir"] = synth_root["split_dir"]
    assert build_ds(h, train=False, split_dir="test_dir").split_dir == synth_root["split_dir"]
    with pytest.raises(RegistryError, match="RadarIntermediateFusionDataset"):
        build_dataset(dict(h, fusion={"core_method": "RadarIntermediateFusion"}))


@pytest.mark.parametrize("section,key", [("radar", "histroy_frames"), ("modality", "lidr"), ("camera", "depth"),
                                         ("fusion.args", "comm_rang")])
def test_stray_keys_fail_naming_key(synth_root, section, key):
    h = tiny_hypes(synth_root["split_dir"])
    node = h
    for part in section.split("."):
        node = node[part]
    node[key] = 1
    with pytest.raises(ValueError, match=key):
        build_ds(h)


def test_missing_radar_for_one_cav_and_empty_files(tmp_path):
    info = write_synthetic_split(tmp_path, "train", frames=3, n_cavs=2, camera=False)
    d1 = os.path.join(info["split_dir"], "scene_0000", info["cavs"][1])
    for f in os.listdir(d1):
        if f.startswith("000004_radar"):
            os.remove(os.path.join(d1, f))
    d0 = os.path.join(info["split_dir"], "scene_0000", info["cavs"][0])
    for i in range(6):
        np.save(os.path.join(d0, f"000004_radar{i}.npy"), np.zeros((0, 4), np.float32))
    h = tiny_hypes(info["split_dir"], history=0)
    ds = build_ds(h)
    with pytest.warns(UserWarning, match="no radar"):
        e = ds[2]["ego"]
    assert ds.issues.get("missing_radar") == 1
    assert e["cav_num"] == 2
    assert [v["voxel_features"].shape[0] for v in e["processed_radar"]] == [0, 0]
    ds[2]  # cached: counted once per (cav, ts)
    assert ds.issues.get("missing_radar") == 1


def test_first_frame_uses_existing_history(synth_root):
    ds = build_ds(tiny_hypes(synth_root["split_dir"], history=3))
    scen = ds.scenarios[0]
    f0 = ds.radar_features(scen, scen.cavs[0], 0)
    f3 = ds.radar_features(scen, scen.cavs[0], 3)
    np.testing.assert_allclose(np.unique(f0[:, 7]), [0.0])
    np.testing.assert_allclose(np.unique(f3[:, 7]), [0.0, 0.1, 0.2, 0.3], atol=1e-6)


def test_corrupt_radar_raises_naming_path(tmp_path):
    info = write_synthetic_split(tmp_path, "train", frames=1, n_cavs=1, camera=False)
    p = os.path.join(info["split_dir"], "scene_0000", info["cavs"][0], "000000_radar2.npy")
    with open(p, "wb") as fh:
        fh.write(b"\x93NUMPY broken")
    ds = build_ds(tiny_hypes(info["split_dir"], history=0))
    with pytest.raises(ValueError, match="000000_radar2.npy"):
        ds[0]


def test_sensor_frame_equals_lidar_frame(tmp_path):
    a = write_synthetic_split(tmp_path / "a", "train", frames=2, n_cavs=1, camera=False)
    b = write_synthetic_split(tmp_path / "b", "train", frames=2, n_cavs=1, camera=False, points_frame="sensor")
    fa = build_ds(tiny_hypes(a["split_dir"], history=1)).radar_features
    hb = tiny_hypes(b["split_dir"], history=1)
    hb["radar"]["points_frame"] = "sensor"
    dsa, dsb = build_ds(tiny_hypes(a["split_dir"], history=1)), build_ds(hb)
    xa = dsa.radar_features(dsa.scenarios[0], "100", 1)
    xb = dsb.radar_features(dsb.scenarios[0], "100", 1)
    np.testing.assert_allclose(xa, xb, atol=2e-4)


def test_ego_velocity_sources_agree(synth_root):
    from opencood_radar.config.radar_schema import col

    out = {}
    for src in ("backward", "central", "ego_speed", "estimate"):
        h = tiny_hypes(synth_root["split_dir"], history=0)
        h["radar"]["ego_velocity"] = src
        ds = build_ds(h)
        out[src] = ds.radar_features(ds.scenarios[0], "100", 1)[:, col("v_r")]
    np.testing.assert_allclose(out["backward"], out["ego_speed"], atol=1e-3)
    np.testing.assert_allclose(out["central"], out["ego_speed"], atol=1e-3)
    np.testing.assert_allclose(out["estimate"], out["ego_speed"], atol=0.05)


def test_pcd_radar_format_in_dataset(tmp_path):
    from pypcd4 import PointCloud
    info = write_synthetic_split(tmp_path, "train", frames=2, n_cavs=2, camera=False)
    n_points = {}
    for cav in info["cavs"]:
        d = os.path.join(info["split_dir"], "scene_0000", cav)
        for ts in info["timestamps"]:
            arr = np.concatenate([np.load(os.path.join(d, f"{ts}_radar{i}.npy")) for i in range(6)], 0)
            cols = [arr[:, j].astype(np.float32) for j in range(4)]
            PointCloud.from_points(cols, ("x", "y", "z", "doppler"), (np.float32,) * 4).save(
                os.path.join(d, f"{ts}_radar.pcd"))
            for i in range(6):
                os.remove(os.path.join(d, f"{ts}_radar{i}.npy"))
            n_points[(cav, ts)] = arr.shape[0]
    h = tiny_hypes(info["split_dir"], history=1)
    h["radar"].update(format="pcd", velocity_field="doppler")
    ds = build_ds(h)
    f = ds.radar_features(ds.scenarios[0], info["cavs"][0], 1)
    assert f.shape == (n_points[(info["cavs"][0], "000000")] + n_points[(info["cavs"][0], "000002")], 8)
    assert ds[1]["ego"]["processed_radar"][1]["voxel_features"].shape[0] > 0


def test_missing_lidar_file_names_path(tmp_path):
    info = write_synthetic_split(tmp_path, "train", frames=1, n_cavs=2, camera=False)
    p = os.path.join(info["split_dir"], "scene_0000", info["cavs"][1], "000000.pcd")
    os.remove(p)
    ds = build_ds(tiny_hypes(info["split_dir"], history=0))
    with pytest.raises(FileNotFoundError, match="000000.pcd"):
        ds[0]
    # radar-only does not need the LiDAR file
    assert build_ds(tiny_hypes(info["split_dir"], modality=(False, True, False), history=0))[0]["ego"]["cav_num"] == 2


def test_radar_format_that_finds_no_file_is_refused(synth_root):
    """``radar.format: pcd`` on ``.npy`` radar (a converted V2X-R YAML on OPV2V-R data) used to train on zero radar
    points with one warning; the dataset now refuses it at construction, naming the format and the files there."""
    from opencood_radar.errors import DataError

    h = tiny_hypes(synth_root["split_dir"])
    h["radar"]["format"] = "pcd"
    with pytest.raises(DataError, match=r"radar.format: 'pcd' finds no radar file.*_radar0\.npy"):
        build_ds(h)
    h["modality"]["radar"] = False  # a LiDAR-only dataset does not look for radar
    assert len(build_ds(h)) > 0
