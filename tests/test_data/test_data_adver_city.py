"""Adver-City / Adver-City-R layout: a labelled tree written here (``<run>/<road>_<weather>_<density>`` scenario
folders, 3 CAVs + 2 RSUs with negative ids, frames from 000060, ``<ts>_lidar.ply`` LiDAR, ``class`` per object,
pedestrians under ``walkers``, ``<ts>_gnss_imu.yaml``, ``data_protocol.yaml`` / ``summary.yaml``) -> S/D and
weather from the labels, loads through the dataset; V2X-R-style RSU flag and flag-encoded radar."""
from __future__ import annotations

import os
import sys

import numpy as np
import pytest
import yaml

sys.path.insert(0, os.path.dirname(__file__))
from data_synth import build_ds, tiny_hypes  # noqa: E402

from opencood_radar.data import layout
from opencood_radar.data.io.pcd import write_lidar_pcd
from opencood_radar.config.radar_schema import col
from opencood_radar.errors import ConfigError, DataError
from opencood_radar.utils.transforms import x_to_world

RUN = "2024_07_12_14_13_22"
AGENTS = ["698", "712", "726", "-1", "-2"]  # CARLA ids of the 3 CAVs (first = ego), then 2 RSUs
FRAMES = ["000060", "000061", "000062"]


def write_ply(path: str, pts: np.ndarray, style: str = "open3d") -> None:
    """ASCII PLY. ``open3d``: ``double x y z`` + ``uchar red green blue`` (how Adver-City's dumper stores the
    intensity, in the red channel); ``intensity``: ``float x y z intensity``."""
    n = len(pts)
    if style == "open3d":
        head = ["property double x", "property double y", "property double z", "property uchar red",
                "property uchar green", "property uchar blue"]
        rows = [f"{float(p[0])!r} {float(p[1])!r} {float(p[2])!r} {int(round(p[3] * 255))} 0 0" for p in pts.astype(np.float64)]
    else:
        head = ["property float x", "property float y", "property float z", "property float intensity"]
        rows = [" ".join(repr(float(v)) for v in p) for p in pts.astype(np.float32)]
    with open(path, "w") as fh:
        fh.write("\n".join(["ply", "format ascii 1.0", "comment Created by Open3D", f"element vertex {n}", *head,
                            "end_header", *rows]) + "\n")


def _obj(x, y, yaw, cls, ext=(2.2, 0.9, 0.75)):
    return {"angle": [0.0, float(yaw), 0.0], "bp_id": f"vehicle.{cls}", "center": [0.0, 0.0, float(ext[2])],
            "class": cls, "extent": list(ext), "location": [float(x), float(y), 0.0], "speed": 0.0}


CAMERA_MOUNTS = [(0.95, 0.0, -0.45, 0.0), (0.0, -0.9, -0.45, -90.0), (0.0, 0.9, -0.45, 90.0),
                 (-1.9, 0.0, -0.45, 180.0)]  # front, right, left, back: x, y, z (LiDAR frame), yaw (deg)


def write_scenario(root: str, label: str, protocol=None, radar: bool = True, seed: int = 0,
                   lidar_style: str = "open3d", lidar_ext: str = "ply", cameras: bool = False) -> str:
    """One Adver-City-like scenario ``<root>/<RUN>/<label>``; the ego drives along +x at 5 m/s, RSUs stand."""
    rng = np.random.default_rng(seed)
    sdir = os.path.join(root, RUN, label)
    os.makedirs(sdir, exist_ok=True)
    with open(os.path.join(sdir, "data_protocol.yaml"), "w") as fh:
        yaml.safe_dump(protocol if protocol is not None else {"world": {"seed": 1}}, fh)
    with open(os.path.join(sdir, "summary.yaml"), "w") as fh:
        yaml.safe_dump({"frames": len(FRAMES)}, fh)
    static_w = np.stack([rng.uniform(-20, 30, 300), rng.uniform(-15, 15, 300), rng.uniform(0.2, 2.0, 300)], 1)
    objects = {1554: _obj(12.0, 3.0, 0.0, "car"), 1568: _obj(-8.0, -4.0, 90.0, "truck", (4.0, 1.3, 1.6)),
               1608: _obj(6.0, -6.0, 0.0, "van", (2.5, 1.0, 1.0))}
    walkers = {1300: dict(_obj(4.0, 5.0, 10.0, "walker", (0.19, 0.19, 0.93)), bp_id="walker.pedestrian.0024")}
    for a_i, agent in enumerate(AGENTS):
        d = os.path.join(sdir, agent)
        os.makedirs(d, exist_ok=True)
        rsu = agent.startswith("-")
        for f, ts in enumerate(FRAMES):
            if rsu:
                pose = [float(-5.0 * a_i), 10.0, 4.0, 0.0, -90.0, 0.0]
            else:
                pose = [5.0 * 0.1 * f + 3.0 * a_i, -2.0 * a_i, 1.9, 0.0, 0.0, 0.0]
            T_w2l = np.linalg.inv(x_to_world(pose))
            pts = static_w @ T_w2l[:3, :3].T + T_w2l[:3, 3]
            inten = rng.integers(0, 256, (len(pts), 1)) / 255.0
            cloud = np.concatenate([pts, inten], 1)
            if lidar_ext == "ply":
                write_ply(os.path.join(d, f"{ts}_lidar.ply"), cloud, lidar_style)
            else:
                write_lidar_pcd(os.path.join(d, f"{ts}.pcd"), cloud.astype(np.float32))
            meta = {"RSU": rsu, "lidar_pose": pose, "true_ego_pos": pose, "predicted_ego_pos": pose,
                    "ego_speed": 0.0 if rsu else 18.0,
                    # what an RSU's frame should never be used for: a made-up speed must not move its radar
                    "vehicles": {k: v for k, v in objects.items()}, "walkers": dict(walkers)}
            if rsu:
                meta["ego_speed"] = 36.0
            if cameras:  # OpenCDA's convention: extrinsic = LiDAR -> camera, cords = the camera's world pose
                from PIL import Image

                T_l = x_to_world(pose)
                for ci, (cx, cy, cz, cyaw) in enumerate(CAMERA_MOUNTS):
                    T_c = T_l @ x_to_world([cx, cy, cz, 0.0, cyaw, 0.0])
                    cords = [float(T_c[0, 3]), float(T_c[1, 3]), float(T_c[2, 3]), 0.0, float(pose[4] + cyaw), 0.0]
                    meta[f"camera{ci}"] = {"cords": cords, "intrinsic": [[12.0, 0, 12.0], [0, 12.0, 8.0], [0, 0, 1.0]],
                                           "extrinsic": (np.linalg.inv(x_to_world(cords)) @ T_l).tolist()}
                    Image.fromarray(rng.integers(0, 255, (16, 24, 3)).astype(np.uint8)).save(
                        os.path.join(d, f"{ts}_camera{ci}.png"))
                    Image.fromarray(np.zeros((16, 24, 3), np.uint8)).save(os.path.join(d, f"{ts}_semantic{ci}.png"))
            if radar:
                meta["radar0"] = {"extrinsic": np.eye(4).tolist()}
                v_ego = np.zeros(3) if rsu else np.array([5.0, 0.0, 0.0])
                u = pts / np.linalg.norm(pts, axis=1, keepdims=True)
                v_rel = -(u * v_ego).sum(1)  # static world
                np.save(os.path.join(d, f"{ts}_radar0.npy"), np.concatenate([pts, v_rel[:, None]], 1).astype(np.float32))
            with open(os.path.join(d, f"{ts}.yaml"), "w") as fh:
                yaml.safe_dump(meta, fh)
            if not rsu:
                with open(os.path.join(d, f"{ts}_gnss_imu.yaml"), "w") as fh:
                    yaml.safe_dump({"gnss": {"lat": 0.0, "lon": 0.0, "alt": 0.0, "timestamp": 1.0},
                                    "imu": {"compass": 0.0}}, fh)
    return sdir


@pytest.fixture(scope="module")
def adver_root(tmp_path_factory):
    """Four scenarios: two plain labels, one whose data_protocol.yaml has Adver-City's dataset_config (it wins),
    one folder without a label or protocol (density unknown)."""
    root = str(tmp_path_factory.mktemp("adver") / "test")
    write_scenario(root, "unj_cn_d", seed=1)
    write_scenario(root, "ri_fd_s", seed=2)
    write_scenario(root, "rcnj_fhrn_s", seed=3, protocol={
        "density": {"vehicle_multiplier": 2.67, "walker_multiplier": 2.33},  # Adver-City: multipliers, not a label
        "dataset_config": {"density": "dense", "density_abbreviation": "d", "weather": "glare_day",
                           "weather_abbreviation": "gd", "scenario_abbreviation": "rcnj"}})
    write_scenario(root, "my_recording", seed=4)
    return root


def _hypes(root, **extra):
    h = tiny_hypes(root, modality=(True, True, False), history=1, **extra)
    h["preprocess"]["cav_lidar_range"] = [-32.0, -32.0, -4.0, 32.0, 32.0, 4.0]
    h["postprocess"]["anchor_args"]["cav_lidar_range"] = [-32.0, -32.0, -4.0, 32.0, 32.0, 4.0]
    h["fusion"]["args"]["comm_range"] = 200.0
    return h


def test_labels_give_density_and_weather(adver_root):
    rows = {r["scenario"]: r for r in layout.describe_scenarios(adver_root)}
    assert set(rows) == {f"{RUN}/{n}" for n in ("unj_cn_d", "ri_fd_s", "rcnj_fhrn_s", "my_recording")}
    r = rows[f"{RUN}/unj_cn_d"]
    assert (r["density"], r["weather"], r["daytime"], r["road"]) == ("dense", "clear", "night", "unj")
    assert r["density_source"] == r["weather_source"] == "label"
    assert (r["cavs"], r["rsus"], r["frames"], r["lidar"]) == (3, 2, 3, [".ply"])
    r = rows[f"{RUN}/ri_fd_s"]
    assert (r["density"], r["weather"], r["daytime"]) == ("sparse", "fog", "day")
    r = rows[f"{RUN}/rcnj_fhrn_s"]  # data_protocol.yaml's dataset_config beats the label
    assert (r["density"], r["weather"], r["daytime"]) == ("dense", "glare", "day")
    assert r["density_source"] == "data_protocol"
    r = rows[f"{RUN}/my_recording"]  # listed, not dropped
    assert r["density"] is None and r["weather"] is None and r["density_source"] is None
    text = layout.format_scenarios(list(rows.values()))
    assert "no known density" in text and f"{RUN}/my_recording" in text


def test_split_map_overrides(adver_root, tmp_path):
    path = tmp_path / "split_map.yaml"
    path.write_text(yaml.safe_dump({"my_recording": {"density": "s", "weather": "heavy_rain_night"},
                                    f"{RUN}/unj_cn_d": {"density": "sparse"}}))
    rows = {r["scenario"]: r for r in layout.describe_scenarios(adver_root, split_map=str(path))}
    r = rows[f"{RUN}/my_recording"]
    assert (r["density"], r["weather"], r["daytime"], r["density_source"]) == ("sparse", "heavy_rain", "night", "split_map")
    r = rows[f"{RUN}/unj_cn_d"]
    assert (r["density"], r["density_source"], r["weather"], r["weather_source"]) == ("sparse", "split_map", "clear", "label")
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"unj_cn_d": {"density": "medium"}}))
    with pytest.raises(DataError, match=r"bad.yaml: unj_cn_d.density"):
        layout.read_split_map(str(bad))
    bad.write_text(yaml.safe_dump({"unj_cn_d": {"densty": "dense"}}))
    with pytest.raises(DataError, match="densty"):
        layout.read_split_map(str(bad))
    with pytest.raises(FileNotFoundError, match="split map"):
        layout.read_split_map(str(tmp_path / "missing.yaml"))


def test_label_parser():
    assert layout.parse_scenario_label("rsnj_srn_s") == {"road": "rsnj", "weather": "soft_rain", "daytime": "night",
                                                         "density": "sparse"}
    assert layout.parse_scenario_label("a/b/ui_hrd_d")["weather"] == "heavy_rain"
    for bad in ("unj_xx_d", "unj_cn", "scene_0000", "unj_cn_d_extra", "hw_cd_d"):
        assert layout.parse_scenario_label(bad) is None
    # every weather code of the release
    for code in ("cd", "cn", "srd", "srn", "hrd", "hrn", "fd", "fn", "fhrd", "fhrn", "gd"):
        assert layout.parse_scenario_label(f"ui_{code}_d") is not None


def test_loads_through_the_dataset(adver_root):
    ds = build_ds(_hypes(adver_root))
    scen = ds.scenarios[[s.name for s in ds.scenarios].index(f"{RUN}/unj_cn_d")]
    assert scen.cavs == AGENTS and scen.timestamps == FRAMES  # ego first, RSUs last; gnss_imu yaml not a frame
    assert scen.lidar_path("698", "000060").endswith("000060_lidar.ply")
    idx = ds.samples.index((ds.scenarios.index(scen), 1))
    s = ds[idx]["ego"]
    assert s["cav_ids"] == AGENTS and s["cav_num"] == 5
    assert s["object_ids"] == [1554]  # car only by default (the paper's class)
    assert all(v["voxel_features"].shape[0] > 0 for v in s["processed_lidar"])
    batch = ds.collate_batch_train([ds[idx]])["ego"]
    assert batch["record_len"].tolist() == [5]
    # RSUs: static, no ego-velocity compensation even with a (made-up) ego_speed in their yaml
    assert ds.is_rsu(scen, "-1", "000061") and not ds.is_rsu(scen, "712", "000061")
    for ti in (0, 1):  # frame 0 has no previous pose: a vehicle would fall back to its ego_speed, an RSU not
        v, w = ds.ego_motion(scen, "-1", ti)
        assert not v.any() and not w.any()
        for cav in AGENTS:  # static world: every agent's Eq. (1) output is ~0 (CAVs compensated, RSUs untouched)
            f = ds.radar_features(scen, cav, ti)
            assert f.shape[0] > 50 and np.abs(f[:, col("v_r")]).max() < 1e-3, (cav, ti)


def test_yaml_rsu_flag_marks_a_positive_id(adver_root, tmp_path):
    """V2X-R marks RSUs with ``RSU: true`` (ids may be positive)."""
    root = str(tmp_path / "v2xr")
    sdir = write_scenario(root, "ui_cd_d", seed=5)
    os.rename(os.path.join(sdir, "-2"), os.path.join(sdir, "900"))
    ds = build_ds(_hypes(root))
    scen = ds.scenarios[0]
    assert ds.is_rsu(scen, "900", "000060")
    assert not np.any(ds.ego_motion(scen, "900", 1)[0])


def test_classes_key_and_walkers(adver_root):
    ds = build_ds(_hypes(adver_root, classes=["car", "truck", "pedestrian"]))
    idx = ds.samples.index(([s.name for s in ds.scenarios].index(f"{RUN}/unj_cn_d"), 0))
    ids = ds[idx]["ego"]["object_ids"]
    assert sorted(ids) == [1300, 1554, 1568]  # van not asked for
    with pytest.raises(ConfigError, match="classes"):
        build_ds(_hypes(adver_root, classes=["car", "tram"]))
    with pytest.raises(ConfigError, match="classes"):
        build_ds(_hypes(adver_root, classes="car"))


def test_ply_frames_load_like_pcd_frames(tmp_path):
    """The same points as ``<ts>_lidar.ply`` (float x y z intensity) and as ``<ts>.pcd`` give identical samples."""
    a = write_scenario(str(tmp_path / "a"), "ui_cd_s", seed=7, radar=False, lidar_style="intensity")
    b = write_scenario(str(tmp_path / "b"), "ui_cd_s", seed=7, radar=False, lidar_ext="pcd")
    out = []
    for root in (str(tmp_path / "a"), str(tmp_path / "b")):
        h = _hypes(root)
        h["modality"]["radar"] = False
        ds = build_ds(h, visualize=True)
        out.append(ds[1]["ego"])
    assert os.path.isfile(os.path.join(a, "698", "000061_lidar.ply")) and os.path.isfile(os.path.join(b, "698", "000061.pcd"))
    np.testing.assert_array_equal(out[0]["origin_lidar"], out[1]["origin_lidar"])
    for va, vb in zip(out[0]["processed_lidar"], out[1]["processed_lidar"]):
        for k in va:
            np.testing.assert_array_equal(va[k], vb[k])


def test_nan_pose_is_a_data_error_naming_file_and_key(tmp_path):
    root = str(tmp_path / "nan")
    sdir = write_scenario(root, "ui_cd_d", seed=8)
    path = os.path.join(sdir, "712", "000061.yaml")
    with open(path) as fh:
        text = fh.read()
    meta = yaml.safe_load(text)
    meta["lidar_pose"][4] = float("nan")
    with open(path, "w") as fh:
        yaml.safe_dump(meta, fh)
    ds = build_ds(_hypes(root))
    with pytest.raises(DataError, match=r"712/000061.yaml: lidar_pose: .*entry 4 is nan"):
        ds[1]
    meta["lidar_pose"][4] = 0.0
    meta["radar0"]["extrinsic"][0][3] = float("inf")
    with open(path, "w") as fh:
        yaml.safe_dump(meta, fh)
    with pytest.raises(DataError, match=r"000061.yaml: radar0.extrinsic: .*\[0\]\[3\] is inf"):
        build_ds(_hypes(root))[1]


def test_flag_encoded_radar_skips_eq1(tmp_path):
    """V2X-R-like radar whose 4th value is a 0/1 dynamic flag: no Eq. (1)/(2), zero velocity features, the
    flag as the per-point dynamic mask, ``radar_velocity_available`` False for that CAV."""
    root = str(tmp_path / "flag")
    sdir = write_scenario(root, "ui_cd_d", seed=9)
    flags = {}
    for agent in AGENTS:
        for ts in FRAMES:
            p = os.path.join(sdir, agent, f"{ts}_radar0.npy")
            arr = np.load(p)
            fl = (np.arange(len(arr)) % 3 == 0).astype(np.float32)
            arr[:, 3] = fl
            np.save(p, arr)
            flags[(agent, ts)] = fl > 0.5
    h = _hypes(root)
    h["radar"]["velocity_encoding"] = "flag"
    h["radar"]["history_frames"] = 0
    h["modality"]["lidar"] = False
    ds = build_ds(h)
    scen = ds.scenarios[0]
    feats, dyn = ds.radar_features_and_flags(scen, "698", 1)
    np.testing.assert_array_equal(dyn, flags[("698", "000061")])
    assert not feats[:, [col("v_rel"), col("v_r"), col("v_rx"), col("v_ry")]].any()
    s = ds[1]["ego"]
    assert s["radar_velocity_available"].tolist() == [False] * 5
    vox = s["processed_radar"][0]
    assert vox["voxel_dynamic"].shape == vox["voxel_features"].shape[:2]
    n_dyn = int(vox["voxel_dynamic"].sum())
    assert 0 < n_dyn <= int(flags[("698", "000061")].sum())
    b = ds.collate_batch_train([ds[1], ds[2]])["ego"]
    assert b["processed_radar"]["voxel_dynamic"].shape[0] == b["processed_radar"]["voxel_features"].shape[0]
    assert b["radar_velocity_available"].tolist() == [False] * 10
    # speed data: no flag keys at all (outputs unchanged)
    ds2 = build_ds(dict(_hypes(str(tmp_path / "flag")), radar=dict(h["radar"], velocity_encoding="mps")))
    assert "radar_velocity_available" not in ds2[1]["ego"]


def test_opencda_camera_extrinsic_is_read_as_lidar_to_camera(tmp_path):
    """OPV2V / Adver-City store ``camera{i}.extrinsic`` as LiDAR -> camera (OpenCDA's dumper); checked against
    ``cords`` it is inverted, so the batch's ``extrinsics`` are optical camera -> LiDAR as for our own data."""
    from opencood_radar.data.io.camera import R_OPT_FROM_BODY as _R_OPT_FROM_BODY
    from opencood_radar.utils.transforms import x1_to_x2

    root = str(tmp_path / "cam")
    sdir = write_scenario(root, "ui_cd_d", seed=10, radar=False, cameras=True)
    h = _hypes(root, )
    h["modality"] = {"lidar": True, "radar": False, "camera": True}
    h["camera"] = {"depth_source": "lidar", "final_dim": [16, 24]}
    ds = build_ds(h)
    s = ds[1]["ego"]
    B = np.eye(4)
    B[:3, :3] = _R_OPT_FROM_BODY.T
    with open(os.path.join(sdir, "698", "000061.yaml")) as fh:
        meta = yaml.safe_load(fh)
    for ci in range(4):
        want = x1_to_x2(meta[f"camera{ci}"]["cords"], meta["lidar_pose"]) @ B
        np.testing.assert_allclose(s["image_inputs"][0]["extrinsics"][ci], want, atol=1e-5)
        assert not np.allclose(np.asarray(meta[f"camera{ci}"]["extrinsic"]) @ B, want, atol=1e-2)
    assert ds.issues.get("camera_extrinsic_inverted") > 0
    assert s["image_inputs"][0]["depth_map"].max() > 0  # LiDAR points project into the images


def test_flag_encoded_radar_voxelised_on_device_equals_the_dataset_route(tmp_path):
    """``preprocess.args.voxelize_on: device`` with flag-encoded radar: the flag column travels with the points
    and becomes ``voxel_dynamic`` after the voxelisation; a batch mixing a flagged and a speed sample gets the
    speed sample's ``|v_r| > dynamic_eps`` as its flag, as the dataset route does."""
    import copy

    from opencood_radar.ops.device_voxelize import is_deferred, voxelize_batch_inputs

    root = str(tmp_path / "flag")
    sdir = write_scenario(root, "ui_cd_d", seed=4)
    speed_root = str(tmp_path / "speed")
    write_scenario(speed_root, "ui_cd_d", seed=4)
    for agent in AGENTS:
        for ts in FRAMES:
            p = os.path.join(sdir, agent, f"{ts}_radar0.npy")
            arr = np.load(p)
            arr[:, 3] = (np.arange(len(arr)) % 3 == 0).astype(np.float32)
            np.save(p, arr)
    h = _hypes(root)
    h["radar"].update(velocity_encoding="flag", history_frames=0)
    hs = dict(_hypes(speed_root), radar=dict(h["radar"], velocity_encoding="mps"))
    dev = lambda x: dict(copy.deepcopy(x), preprocess=dict(x["preprocess"], args=dict(  # noqa: E731
        x["preprocess"]["args"], voxelize_on="device")))
    ref_f, ref_s = build_ds(h), build_ds(hs)
    dev_f, dev_s = build_ds(dev(h)), build_ds(dev(hs))
    ref = ref_f.collate_batch_train([ref_f[1], ref_s[2]])["ego"]
    got = dev_f.collate_batch_train([dev_f[1], dev_s[2]])["ego"]
    assert is_deferred(got["processed_radar"]) and got["processed_radar"]["dynamic_column"]
    voxelize_batch_inputs(got)
    for key in ("processed_lidar", "processed_radar"):
        assert set(got[key]) == set(ref[key])
        for k in ref[key]:
            np.testing.assert_array_equal(got[key][k].numpy(), ref[key][k].numpy(), err_msg=f"{key}.{k}")
    assert got["processed_radar"]["voxel_features"].shape[-1] == ref_f.radar_feature_dim  # flag column split off
    np.testing.assert_array_equal(got["radar_velocity_available"].numpy(), ref["radar_velocity_available"].numpy())
    assert ref["radar_velocity_available"].tolist() == [False] * 5 + [True] * 5
    assert 0 < int(got["processed_radar"]["voxel_dynamic"].sum())
