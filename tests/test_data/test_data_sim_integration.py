"""The dataset on the simulator's tiny OPV2V-R set (fixture ``tiny_opv2v`` from tests/conftest.py)."""
import numpy as np
import pytest

from data_synth import build_ds
from data_synth import tiny_hypes

from opencood_radar.data import doppler
from opencood_radar.utils.transforms import x_to_world


def test_estimate_ego_velocity_recovers_simulator_ego(tiny_opv2v):
    ds = build_ds(tiny_hypes(str(tiny_opv2v / "train"), history=0))
    n = 0
    for scen in ds.scenarios:
        for cav in scen.cavs:
            for ts in scen.timestamps:
                meta = ds._yaml(scen, cav, ts)
                scan = ds._radar_scan(scen, cav, ts)
                if scan is None or len(scan) < 20 or "true_ego_velocity" not in meta:
                    continue
                truth = x_to_world(meta["lidar_pose"])[:3, :3].T @ np.asarray(meta["true_ego_velocity"], float)
                v, ratio, rms = doppler.estimate_ego_velocity_robust(scan.points[:, :3], scan.points[:, 3], scan.origins)
                assert np.linalg.norm(v[:2] - truth[:2]) < 0.2, (cav, ts, v, truth)
                assert ratio > 0.5
                n += 1
    assert n >= 4


@pytest.mark.parametrize("ego_velocity", ["backward", "central"])
def test_static_returns_compensate_near_zero_on_simulator(tiny_opv2v, ego_velocity):
    from opencood_radar.config.radar_schema import col

    h = tiny_hypes(str(tiny_opv2v / "train"), history=0)
    h["radar"]["ego_velocity"] = ego_velocity
    ds = build_ds(h)
    scen = ds.scenarios[0]
    f = ds.radar_features(scen, scen.cavs[0], 2)
    v_rel, v_r = f[:, col("v_rel")], f[:, col("v_r")]
    static = np.abs(v_r) < 0.5
    assert static.mean() > 0.5
    # raw Doppler of the static majority is spread by the ego motion; compensated it is noise-level
    assert np.median(np.abs(v_rel[static])) > 1.0
    assert np.median(np.abs(v_r[static])) < 0.15


@pytest.mark.parametrize("mod", [(True, True, False), (False, True, True), (True, False, True)],
                         ids=["LR", "RC", "LC"])
def test_dataset_runs_on_simulator(tiny_opv2v, mod):
    h = tiny_hypes(str(tiny_opv2v / "train"), modality=mod, history=2)
    h["camera"]["final_dim"] = [32, 48]
    h["camera"]["depth_source"] = "radar" if not mod[0] else "lidar"
    ds = build_ds(h)
    b = ds.collate_batch_train([ds[0], ds[len(ds) - 1]])["ego"]
    assert b["record_len"].tolist() == [2, 2]
    assert b["object_bbx_mask"].sum() > 0
    if mod[2]:
        assert (b["image_inputs"]["depth_map"] > 0).any()
    assert sum(ds.issues.counts.values()) == 0


def test_sparse_depth_matches_simulator_depth_maps(tiny_opv2v):
    """LiDAR points projected with our optical-camera extrinsics land where the simulator's depth agrees."""
    h = tiny_hypes(str(tiny_opv2v / "train"), modality=(True, False, True))
    h["camera"]["final_dim"] = [64, 96]  # the fixture's native size (width 96, height 64)
    ds = build_ds(h)
    e = ds[1]["ego"]
    scen = ds.scenarios[0]
    for k, cav in enumerate(e["cav_ids"]):
        d = e["image_inputs"][k]["depth_map"]
        for c in range(4):
            ref = np.load(f"{scen.path}/{cav}/{e['timestamp']}_camera{c}_depth.npy").astype(np.float32)
            m = (d[c, 0] > 0) & (ref > 0)
            assert m.sum() > 100
            rel = np.abs(d[c, 0][m] - ref[m]) / ref[m]
            assert np.median(rel) < 0.03 and (rel < 0.05).mean() > 0.8


@pytest.mark.parametrize("name", ["where2comm_lra", "bm2cp_rc", "bm2cp_lc", "pp_lr_a_vel_temp"])
def test_repository_tiny_hypes_build_and_collate(tiny_opv2v, name):
    """The project's hypes_yaml/tiny files load (config.load_hypes) and drive the dataset via the registry."""
    import os
    from opencood_radar.config import load_hypes
    from opencood_radar.registry import build_dataset

    path = os.path.join(os.path.dirname(__file__), "..", "..", "hypes_yaml", "tiny", f"{name}.yaml")
    assert os.path.isfile(path), path
    h = load_hypes(path)
    h["root_dir"] = h["validate_dir"] = str(tiny_opv2v / "train")
    ds = build_dataset(h, train=True)
    b = ds.collate_batch_train([ds[0], ds[1]])["ego"]
    mod = h["modality"]
    assert ("processed_lidar" in b) == bool(mod["lidar"]) and ("processed_radar" in b) == bool(mod["radar"])
    assert ("image_inputs" in b) == bool(mod.get("camera", False))
    H, W, A, _ = b["anchor_box"].shape
    assert b["label_dict"]["pos_equal_one"].shape == (2, H, W, A)
    assert b["label_dict"]["pos_equal_one"].sum() > 0
