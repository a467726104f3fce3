"""Tests of the files written by the synthetic OPV2V-R generator (uses the shared ``tiny_opv2v`` fixture)."""
from __future__ import annotations

import os
import re

import numpy as np
import pytest
import yaml

from opencood_radar.sim import build_scene, decode_pcd_intensity, encode_pcd, generate
from opencood_radar.utils.transforms import x1_to_x2, x_to_world

POSE_KEYS = ("lidar_pose", "true_ego_pos", "predicted_ego_pos")


def _scenario_dirs(root, split):
    d = os.path.join(root, split)
    return [os.path.join(d, s) for s in sorted(os.listdir(d))]


def _cav_dirs(sdir):
    return [os.path.join(sdir, c) for c in sorted(os.listdir(sdir)) if os.path.isdir(os.path.join(sdir, c))]


def _frames(cdir):
    return sorted(f[:-5] for f in os.listdir(cdir) if f.endswith(".yaml"))


def _read_pcd(path):
    from pypcd4 import PointCloud

    pc = PointCloud.from_path(path)
    return pc


def _all_frames(root, split="train"):
    for sdir in _scenario_dirs(root, split):
        for cdir in _cav_dirs(sdir):
            for ts in _frames(cdir):
                with open(os.path.join(cdir, ts + ".yaml")) as fh:
                    meta = yaml.safe_load(fh)
                yield sdir, cdir, ts, meta


def _lidar_world(cdir, ts, meta):
    arr = _read_pcd(os.path.join(cdir, ts + ".pcd")).numpy()
    T = x_to_world(meta["lidar_pose"])
    return arr[:, :3].astype(np.float64) @ T[:3, :3].T + T[:3, 3]


def _radar_world(cdir, ts, meta):
    T = x_to_world(meta["lidar_pose"])
    out = []
    for r in range(6):
        a = np.load(os.path.join(cdir, f"{ts}_radar{r}.npy"))
        out.append(a[:, :3].astype(np.float64) @ T[:3, :3].T + T[:3, 3])
    return np.concatenate(out)


def _in_box(points_w, veh, margin):
    """Mask of world points inside the OPV2V box ``veh`` grown by ``margin`` (m; negative shrinks)."""
    loc = np.asarray(veh["location"]) + np.asarray(veh["center"])
    yaw = np.radians(veh["angle"][1])
    rel = points_w - loc
    c, s = np.cos(yaw), np.sin(yaw)
    lx = c * rel[:, 0] + s * rel[:, 1]
    ly = -s * rel[:, 0] + c * rel[:, 1]
    ext = np.asarray(veh["extent"]) + margin
    return (np.abs(lx) <= ext[0]) & (np.abs(ly) <= ext[1]) & (np.abs(rel[:, 2]) <= ext[2])


# ------------------------------------------------------------------------------------------------ layout
def test_layout(tiny_opv2v, tiny_opv2v_spec):
    for split, kw in tiny_opv2v_spec.items():
        sdirs = _scenario_dirs(tiny_opv2v, split)
        assert len(sdirs) == kw["scenarios"]
        for sdir in sdirs:
            assert os.path.isfile(os.path.join(sdir, "data_protocol.yaml"))
            cdirs = _cav_dirs(sdir)
            assert len(cdirs) == kw["cavs"]
            for cdir in cdirs:
                assert int(os.path.basename(cdir)) > 0
                frames = _frames(cdir)
                assert frames == [f"{2 * f:06d}" for f in range(kw["frames"])]
                expected = {".pcd", ".yaml"} | {f"_radar{r}.npy" for r in range(6)}
                expected |= {f"_camera{c}.png" for c in range(4)} | {f"_camera{c}_depth.npy" for c in range(4)}
                names = set(os.listdir(cdir))
                assert {ts + e for ts in frames for e in expected} == names, "unexpected or missing files"
            with open(os.path.join(sdir, "data_protocol.yaml")) as fh:
                proto = yaml.safe_load(fh)
            for key in ("seed", "frames", "cavs", "density", "lidar", "radar", "camera", "cav_ids",
                        "true_ego_velocity", "road"):
                assert key in proto, key
            assert sorted(str(c) for c in proto["cav_ids"]) == [os.path.basename(c) for c in cdirs]
            assert proto["frames"] == kw["frames"] and proto["seed"] == kw["seed"]


def test_yaml_fields(tiny_opv2v):
    n_frames = 0
    cav_seen_by_other = 0
    for sdir, cdir, ts, meta in _all_frames(tiny_opv2v):
        n_frames += 1
        # OpenCOOD reads with yaml.Loader (its own loader subclasses it): must give the same content
        with open(os.path.join(cdir, ts + ".yaml")) as fh:
            assert yaml.load(fh, Loader=yaml.Loader) == meta
        for key in POSE_KEYS:
            assert len(meta[key]) == 6 and all(isinstance(v, float) for v in meta[key])
        assert isinstance(meta["ego_speed"], float)
        v = np.asarray(meta["true_ego_velocity"])
        assert meta["ego_speed"] == pytest.approx(np.linalg.norm(v[:2]) * 3.6, abs=1e-4)
        for c in range(4):
            cam = meta[f"camera{c}"]
            assert np.asarray(cam["extrinsic"]).shape == (4, 4)
            assert np.asarray(cam["intrinsic"]).shape == (3, 3)
            np.testing.assert_allclose(cam["extrinsic"], x1_to_x2(cam["cords"], meta["lidar_pose"]), atol=1e-5)
        for r in range(6):
            rad = meta[f"radar{r}"]
            np.testing.assert_allclose(rad["extrinsic"], x1_to_x2(rad["cords"], meta["lidar_pose"]), atol=1e-5)
        # radar yaw order: 0 front, 1 front-right, 2 front-left, 3 back, 4 back-left, 5 back-right
        rel_yaw = [((meta[f"radar{r}"]["cords"][4] - meta["true_ego_pos"][4] + 180) % 360) - 180 for r in range(6)]
        assert rel_yaw[0] == pytest.approx(0, abs=1e-4) and abs(rel_yaw[3]) == pytest.approx(180, abs=1e-4)
        assert rel_yaw[1] < 0 < rel_yaw[2] and rel_yaw[5] < 0 < rel_yaw[4]
        own = int(os.path.basename(cdir))
        assert own not in meta["vehicles"]
        for vid, veh in meta["vehicles"].items():
            assert isinstance(vid, int)
            assert set(veh) == {"angle", "center", "extent", "location", "speed"}
            assert len(veh["angle"]) == 3 and len(veh["center"]) == 3 and len(veh["extent"]) == 3
            assert len(veh["location"]) == 3 and veh["speed"] >= 0
            assert veh["center"][2] == pytest.approx(veh["extent"][2])
        others = {int(os.path.basename(c)) for c in _cav_dirs(sdir)} - {own}
        cav_seen_by_other += bool(others & set(meta["vehicles"]))
    assert n_frames == 8
    assert cav_seen_by_other >= 1, "CAVs must appear in each other's vehicle lists"


def test_true_ego_velocity_matches_scene_and_poses(tiny_opv2v, tiny_opv2v_spec):
    kw = tiny_opv2v_spec["train"]
    sc = build_scene(kw["seed"], "train", 0, kw["frames"], kw["cavs"], kw["density"])
    sdir = _scenario_dirs(tiny_opv2v, "train")[0]
    for cdir in _cav_dirs(sdir):
        cid = int(os.path.basename(cdir))
        poses = []
        for f, ts in enumerate(_frames(cdir)):
            with open(os.path.join(cdir, ts + ".yaml")) as fh:
                meta = yaml.safe_load(fh)
            st = sc.state(f)
            np.testing.assert_allclose(meta["true_ego_velocity"], st.vel[st.index_of(cid)], atol=1e-5)
            poses.append((meta["true_ego_pos"], meta["true_ego_velocity"]))
        for (p0, v0), (p1, v1) in zip(poses[:-1], poses[1:]):
            fd = (np.asarray(p1[:2]) - np.asarray(p0[:2])) / 0.1
            np.testing.assert_allclose(fd, (np.asarray(v0[:2]) + np.asarray(v1[:2])) / 2, atol=0.05)


# ------------------------------------------------------------------------------------------------ LiDAR
def test_pcd_roundtrip_and_intensity():
    from pypcd4 import PointCloud
    import io

    pts = np.array([[1.0, 2.0, 3.0, 0.0], [-4.5, 0.25, -1.0, 188 / 255], [10.0, -3.0, 0.5, 1.0]], np.float32)
    raw = encode_pcd(pts)
    header = raw.split(b"DATA binary\n")[0].decode()
    assert "FIELDS x y z rgb" in header and "TYPE F F F F" in header and "SIZE 4 4 4 4" in header
    arr = PointCloud.from_fileobj(io.BytesIO(raw)).numpy()
    np.testing.assert_array_equal(arr[:, :3], pts[:, :3])
    u = arr[:, 3].astype(np.float32).view(np.uint32)
    assert u.tolist() == [0, 0xBC0000, 0xFF0000]  # R = round(255 i), G = B = 0 (OPV2V's packed rgb, docs/host.md)
    np.testing.assert_allclose(decode_pcd_intensity(arr[:, 3]), pts[:, 3], atol=0.5 / 255)


def test_lidar_files(tiny_opv2v):
    for sdir, cdir, ts, meta in _all_frames(tiny_opv2v):
        pc = _read_pcd(os.path.join(cdir, ts + ".pcd"))
        assert list(pc.fields) == ["x", "y", "z", "rgb"]
        arr = pc.numpy()
        assert 25_000 <= arr.shape[0] <= 70_000, arr.shape
        inten = decode_pcd_intensity(arr[:, 3])
        assert 0.0 <= inten.min() and inten.max() <= 1.0 and inten.std() > 0.02
        assert (arr[:, 3].astype(np.float32).view(np.uint32) & np.uint32(0xFF00FFFF)).max() == 0
        r = np.linalg.norm(arr[:, :3], axis=1)
        assert r.max() <= 120.5
        # LiDAR frame: the ground (z_world = 0) lies LIDAR_HEIGHT below the sensor
        z_ground = -meta["lidar_pose"][2]
        assert np.mean(np.abs(arr[:, 2] - z_ground) < 0.1) > 0.3


def test_listed_vehicles_are_hit_and_hit_vehicles_are_listed(tiny_opv2v, tiny_opv2v_spec):
    kw = tiny_opv2v_spec["train"]
    sc = build_scene(kw["seed"], "train", 0, kw["frames"], kw["cavs"], kw["density"])
    for sdir, cdir, ts, meta in _all_frames(tiny_opv2v):
        lw = _lidar_world(cdir, ts, meta)
        rw = _radar_world(cdir, ts, meta)
        for vid, veh in meta["vehicles"].items():
            # radar points scatter by the angular noise (el 2 deg 1 sigma): allow 3 sigma at the box's range
            rng_m = np.linalg.norm(np.asarray(veh["location"][:2]) - np.asarray(meta["lidar_pose"][:2]))
            margin = 1.0 + rng_m * np.tan(np.radians(3 * 2.0))
            n = int(_in_box(lw, veh, 0.15).sum()) + int(_in_box(rw, veh, margin).sum())
            assert n >= 1, f"vehicle {vid} listed in {cdir}/{ts}.yaml without any point near its box"
        # converse: a vehicle with LiDAR points well inside its box must be listed
        st = sc.state(int(ts) // 2)
        own = int(os.path.basename(cdir))
        for k in np.nonzero((st.ids >= 0) & (st.ids != own))[0]:
            b = st.boxes[k]
            veh = {"location": [b[0], b[1], 0.0], "center": [0, 0, b[5]], "extent": b[3:6].tolist(),
                   "angle": [0, np.degrees(b[6]), 0]}
            if _in_box(lw, veh, -0.1).sum() >= 3:
                assert int(st.ids[k]) in meta["vehicles"], f"vehicle {st.ids[k]} hit but not listed"


# ------------------------------------------------------------------------------------------------ radar
def test_radar_files(tiny_opv2v):
    """The tiny set uses the default profile, ``carla``: exact geometry inside the CARLA field of view (the ray
    end plane at ``range`` along the boresight), CARLA-like density (about 1,100-1,300 per front radar)."""
    import yaml

    counts = []
    for sdir, cdir, ts, meta in _all_frames(tiny_opv2v):
        with open(os.path.join(sdir, "data_protocol.yaml")) as fh:
            proto = yaml.safe_load(fh)
        assert proto["radar_profile"] == "carla"
        rad = proto["radar"]
        for r in range(6):
            a = np.load(os.path.join(cdir, f"{ts}_radar{r}.npy"))
            assert a.dtype == np.float32 and a.ndim == 2 and a.shape[1] == 4
            assert np.isfinite(a).all()
            counts.append(a.shape[0])
            ext = np.asarray(meta[f"radar{r}"]["extrinsic"])
            ps = (a[:, :3] - ext[:3, 3]) @ ext[:3, :3]
            az = np.degrees(np.arctan2(ps[:, 1], ps[:, 0]))
            el = np.degrees(np.arctan2(ps[:, 2], ps[:, 0]))
            assert np.abs(az).max() <= rad["horizontal_fov"] / 2 + 0.01
            assert np.abs(el).max() <= np.degrees(np.arctan(np.tan(np.radians(rad["vertical_fov"] / 2)))) + 0.01
            assert ps[:, 0].max() <= rad["range"] + 0.01 and ps[:, 0].min() > 0
    counts = np.asarray(counts).reshape(-1, 6)
    assert 900 <= counts[:, 0].mean() <= 1500, counts[:, 0]
    assert counts.max() <= rad["points_per_second"] / rad["frame_rate"], counts.max()


def test_radar_doppler_of_static_returns_in_files(tiny_opv2v):
    """Static clutter dominates: for most points v_rel + v_ego . u (u measured) is ~0; a wrong sign or
    frame would make it ~2 v_ego . u instead."""
    frac = []
    for sdir, cdir, ts, meta in _all_frames(tiny_opv2v):
        T = x_to_world(meta["lidar_pose"])
        v = np.asarray(meta["true_ego_velocity"])
        assert np.linalg.norm(v) > 3.0
        for r in range(6):
            a = np.load(os.path.join(cdir, f"{ts}_radar{r}.npy")).astype(np.float64)
            ext = np.asarray(meta[f"radar{r}"]["extrinsic"])
            d = a[:, :3] - ext[:3, 3]
            u = d / np.linalg.norm(d, axis=1, keepdims=True) @ T[:3, :3].T
            res = a[:, 3] + u @ v
            frac.append(np.mean(np.abs(res) < 0.5))
    assert np.mean(frac) > 0.5, np.mean(frac)


# ------------------------------------------------------------------------------------------------ cameras
def test_camera_depth_agrees_with_lidar(tiny_opv2v, tiny_opv2v_spec):
    """Project LiDAR points into each camera with the YAML calibration (docs/design.md conventions) and
    compare with the rendered depth map: checks intrinsic, extrinsic and the body/optical convention."""
    from PIL import Image

    w, h = tiny_opv2v_spec["train"]["image_size"]
    errs, sky = [], []
    for sdir, cdir, ts, meta in _all_frames(tiny_opv2v):
        pts = _read_pcd(os.path.join(cdir, ts + ".pcd")).numpy()[:, :3].astype(np.float64)
        for c in range(4):
            img = np.asarray(Image.open(os.path.join(cdir, f"{ts}_camera{c}.png")))
            depth = np.load(os.path.join(cdir, f"{ts}_camera{c}_depth.npy"))
            assert img.shape == (h, w, 3) and img.dtype == np.uint8
            assert depth.shape == (h, w) and depth.dtype == np.float16
            assert np.isfinite(depth).all() and depth.min() >= 0 and (depth > 0).mean() > 0.3
            sky.append((depth == 0).mean())
            # sky pixels (depth 0) are drawn bluish, surfaces are not white-blank
            if (depth == 0).any():
                px = img[depth == 0].astype(int)
                assert np.mean(px[:, 2] > px[:, 0]) > 0.9
            cam = meta[f"camera{c}"]
            E = np.asarray(cam["extrinsic"])  # camera body (FLU) -> LiDAR
            K = np.asarray(cam["intrinsic"])
            body = (pts - E[:3, 3]) @ E[:3, :3]
            opt = np.stack([-body[:, 1], -body[:, 2], body[:, 0]], axis=1)
            front = opt[:, 2] > 2.0
            uvw = opt[front] @ K.T
            u = (uvw[:, 0] / uvw[:, 2]).astype(int)
            v = (uvw[:, 1] / uvw[:, 2]).astype(int)
            ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
            z = opt[front][ok, 2]
            dm = depth[v[ok], u[ok]].astype(np.float64)
            sel = dm > 0
            errs.append(np.abs(dm[sel] - z[sel]) / z[sel])
    errs = np.concatenate(errs)
    assert np.mean(sky) > 0.05
    assert errs.size > 1000
    assert np.median(errs) < 0.05, np.median(errs)


# ------------------------------------------------------------------------------------------------ determinism
def test_byte_identical_rerun(tiny_opv2v, tiny_opv2v_spec, tmp_path):
    generate(tmp_path, **tiny_opv2v_spec["train"])
    new_root = tmp_path / "train"
    old_root = os.path.join(tiny_opv2v, "train")
    n = 0
    for dirpath, _, files in os.walk(new_root):
        rel = os.path.relpath(dirpath, new_root)
        for f in files:
            with open(os.path.join(dirpath, f), "rb") as a, open(os.path.join(old_root, rel, f), "rb") as b:
                assert a.read() == b.read(), f"{rel}/{f} differs between runs"
            n += 1
    assert n == 2 * 4 * 16 + 1  # per frame: pcd, yaml, 6 radar, 4 png, 4 depth; + data_protocol
    for f in os.listdir(new_root / "scene_0000"):
        assert not re.search(r"\.tmp$", f)


def test_shorter_run_is_a_prefix(tiny_opv2v, tiny_opv2v_spec, tmp_path):
    """Scenes do not depend on the number of frames (up to 100): frame 0 of a 1-frame run without cameras
    equals frame 0 of the fixture, byte for byte."""
    kw = dict(tiny_opv2v_spec["train"], frames=1, cameras=False)
    generate(tmp_path, **kw)
    sdir = os.path.join(tmp_path, "train", "scene_0000")
    old = os.path.join(tiny_opv2v, "train", "scene_0000")
    cavs = [os.path.basename(c) for c in _cav_dirs(sdir)]
    assert cavs == [os.path.basename(c) for c in _cav_dirs(old)]
    for cav in cavs:
        for name in os.listdir(os.path.join(sdir, cav)):
            with open(os.path.join(sdir, cav, name), "rb") as a, open(os.path.join(old, cav, name), "rb") as b:
                assert a.read() == b.read(), f"{cav}/{name}"
