"""Write a synthetic OPV2V-R dataset (layout of docs/design.md).

``generate(out, split, ...)`` writes ``<out>/<split>/<scenario>/<cav_id>/<ts>.{pcd,yaml}``, six radar
files, four camera images and depth maps per CAV and frame, and ``data_protocol.yaml`` per scenario.
Everything is a deterministic function of the arguments (seeded numpy generators, no timestamps), so
two runs with the same arguments write byte-identical files.
"""
from __future__ import annotations

import io
import os
import warnings
from dataclasses import asdict
from typing import Dict, List

import numpy as np
import yaml

from opencood_radar.errors import SimulationError
from opencood_radar.sim.radar import (
    DEFAULT_RADAR_PROFILE, RADAR_PROFILES, AnyRadarParams, profile_of, radar_mounts, radar_params, radar_pose,
    simulate_radar_profile,
)
from opencood_radar.sim.sensors import (
    CAMERA_MOUNTS, LIDAR_HEIGHT, CameraParams, LidarParams, camera_intrinsic, mount_pose,
    render_camera, simulate_lidar,
)
from opencood_radar.sim.scene import DENSITIES, FRAME_DT, KIND_VEHICLE, ROAD_TYPES, Scene
from opencood_radar.sim.town import make_scene
from opencood_radar.utils.atomic import atomic_write_bytes, atomic_write_text
from opencood_radar.utils.transforms import x1_to_x2
from opencood_radar.utils.safe_yaml import dump_yaml

SPLITS = ("train", "validate", "test")
SPLIT_CODE = {"train": 1, "validate": 2, "test": 3}
GENERATOR_VERSION = "opencood_radar.sim 2"  # 2: radar_profile (carla | realistic)
POSE_NOISE = (0.05, 0.2)  # predicted_ego_pos noise: xy sigma (m), yaw sigma (deg)


# ------------------------------------------------------------------------------------------------ helpers
def _plain(x):
    """numpy -> plain Python (floats, ints, lists) for yaml.safe_dump."""
    if isinstance(x, dict):
        return {(_plain(k) if not isinstance(k, str) else k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, (np.floating, float)):
        return float(round(float(x), 6))
    if isinstance(x, (np.integer,)):
        return int(x)
    return x


def _dump_yaml(data) -> str:
    return dump_yaml(_plain(data), default_flow_style=None, sort_keys=True, width=200)


def encode_pcd(points: np.ndarray) -> bytes:
    """LiDAR points (N, 4) [x, y, z, intensity] -> binary PCD bytes with FIELDS x y z rgb (float32), where
    rgb = (uint32(round(255 * intensity)) << 16) viewed as float32 (PCL packed colour). Alias of
    :func:`opencood_radar.data.io.pcd.lidar_pcd_bytes`."""
    from opencood_radar.data.io.pcd import lidar_pcd_bytes

    return lidar_pcd_bytes(points, "binary")


def decode_pcd_intensity(rgb_float: np.ndarray) -> np.ndarray:
    """Inverse of the packing in :func:`encode_pcd`: float32 rgb -> intensity in [0, 1] (R channel / 255).
    Alias of :func:`opencood_radar.data.io.pcd.decode_rgb_intensity`."""
    from opencood_radar.data.io.pcd import decode_rgb_intensity

    return decode_rgb_intensity(np.asarray(rgb_float, dtype=np.float32))


def _npy_bytes(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=False)
    return buf.getvalue()


def _png_bytes(img: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(img, mode="RGB").save(buf, format="PNG", optimize=False, compress_level=6)
    return buf.getvalue()


def _check_args(split, scenarios, frames, cavs, density, image_size):
    if split not in SPLITS:
        raise SimulationError(f"split: expected one of {SPLITS}, got {split!r}")
    for name, val, lo, hi in (("scenarios", scenarios, 1, 10000), ("frames", frames, 1, 100000),
                              ("cavs", cavs, 2, 5)):
        if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or not lo <= int(val) <= hi:
            raise SimulationError(f"{name}: expected an integer in {lo}..{hi}, got {val!r}")
    if density not in DENSITIES:
        raise SimulationError(f"density: expected one of {sorted(DENSITIES)}, got {density!r}")
    try:
        w, h = (int(v) for v in image_size)
    except (TypeError, ValueError):
        raise SimulationError(f"image_size: expected (width, height) integers, got {image_size!r}") from None
    if not (8 <= w <= 4096 and 8 <= h <= 4096):
        raise SimulationError(f"image_size: expected width and height in 8..4096, got {image_size!r}")
    return w, h


def timestamp(frame: int) -> str:
    """OPV2V timestamp string of frame index ``frame`` (step 2, six digits)."""
    return f"{2 * frame:06d}"


def scenario_rng(seed: int, split: str, scenario: int, stream: int = 0) -> np.random.Generator:
    """Independent seeded generator per (seed, split, scenario, stream)."""
    return np.random.default_rng([int(seed), SPLIT_CODE[split], int(scenario), int(stream)])


def build_scene(seed: int, split: str, scenario: int, frames: int, cavs: int, density: str,
                road: str = None) -> Scene:
    """The scene of scenario ``scenario`` of a split, exactly as :func:`generate` draws it."""
    rng = scenario_rng(seed, split, scenario, 0)
    road_pick = ROAD_TYPES[int(rng.integers(len(ROAD_TYPES)))]
    return make_scene(rng, road=road or road_pick, density=density, cavs=cavs, frames=frames)


def vehicle_pose(state, i: int) -> List[float]:
    """OPV2V pose [x, y, z, roll, yaw_deg, pitch] of the vehicle origin (on the ground) of box ``i``."""
    b = state.boxes[i]
    return [float(b[0]), float(b[1]), 0.0, 0.0, float(np.degrees(b[6])), 0.0]


def sensor_velocity_world(state, i: int, sensor_pose) -> np.ndarray:
    """World velocity (m/s) of a sensor rigidly mounted on vehicle ``i``: ``v + w x r`` with the vehicle's
    centre velocity ``v``, its yaw rate ``w`` about +z and ``r`` the sensor position minus the vehicle centre
    (the lever arm; a turning vehicle's corner radars move faster or slower than its centre)."""
    b = state.boxes[i]
    r = np.asarray(sensor_pose[:2], np.float64) - np.asarray(b[:2], np.float64)
    w = float(state.yaw_rate[i])
    v = np.array(state.vel[i], dtype=np.float64, copy=True)
    v[0] += -w * r[1]
    v[1] += w * r[0]
    return v


def _matrix(pose_from, pose_to) -> List[List[float]]:
    return x1_to_x2(pose_from, pose_to).tolist()


# ------------------------------------------------------------------------------------------------ frames
def simulate_cav_frame(scene: Scene, state, cav_id: int, rng: np.random.Generator, lidar: LidarParams,
                       radar: AnyRadarParams, camera: CameraParams, cameras: bool = True) -> Dict:
    """Simulate all sensors of one CAV at one frame. Returns a dict with ``yaml`` (the per-frame metadata),
    ``lidar`` (N, 4), ``radar`` (six dicts from :func:`~opencood_radar.sim.radar.simulate_radar_profile`; the
    profile is the type of ``radar``), ``camera`` (list of (img, depth)) and ``visible`` (vehicle ids listed
    in the YAML)."""
    i = state.index_of(cav_id)
    skip = np.zeros(state.boxes.shape[0], dtype=bool)
    skip[i] = True
    ego = vehicle_pose(state, i)
    lidar_pose = mount_pose(ego, (0.0, 0.0, LIDAR_HEIGHT, 0.0))
    pts, lidx = simulate_lidar(state, lidar_pose, scene.ground_material, rng, lidar, skip=skip)
    v_ego = state.vel[i]
    radars = []
    seen = set(int(k) for k in np.unique(lidx) if k >= 0)
    meta: Dict = {}
    for r, mount in enumerate(radar_mounts(radar)):
        rp = radar_pose(ego, mount, radar)
        out = simulate_radar_profile(state, rp, sensor_velocity_world(state, i, rp), lidar_pose, rng, radar,
                                     skip=skip)
        radars.append(out)
        seen.update(int(k) for k in np.unique(out["label"]) if k >= 0)
        meta[f"radar{r}"] = {"cords": rp, "extrinsic": _matrix(rp, lidar_pose)}
    cams = []
    K = camera_intrinsic(camera).tolist()
    for c, mount in enumerate(CAMERA_MOUNTS):
        cp = mount_pose(ego, mount)
        meta[f"camera{c}"] = {"cords": cp, "extrinsic": _matrix(cp, lidar_pose), "intrinsic": K}
        if cameras:
            cams.append(render_camera(state, cp, camera, scene.ground_material, skip=skip))
    vehicles = {}
    for k in sorted(seen):
        if state.kind[k] != KIND_VEHICLE:
            continue
        b = state.boxes[k]
        vid = int(state.ids[k])
        vehicles[vid] = {
            "angle": [0.0, float(np.degrees(b[6])), 0.0],
            "center": [0.0, 0.0, float(b[5])],
            "extent": [float(b[3]), float(b[4]), float(b[5])],
            "location": [float(b[0]), float(b[1]), 0.0],
            "speed": float(np.linalg.norm(state.vel[k][:2]) * 3.6),
        }
    pred = list(ego)
    pred[0] += float(rng.normal(0.0, POSE_NOISE[0]))
    pred[1] += float(rng.normal(0.0, POSE_NOISE[0]))
    pred[4] += float(rng.normal(0.0, POSE_NOISE[1]))
    meta.update({
        "lidar_pose": lidar_pose,
        "true_ego_pos": ego,
        "predicted_ego_pos": pred,
        "ego_speed": float(np.linalg.norm(v_ego[:2]) * 3.6),
        "true_ego_velocity": [float(v) for v in v_ego],
        "true_ego_yaw_rate": float(state.yaw_rate[i]),
        "vehicles": vehicles,
    })
    return {"yaml": meta, "lidar": pts, "radar": radars, "camera": cams, "visible": sorted(vehicles)}


DOPPLER_NOTE = {
    "realistic": "v_rel = (v_target - v_sensor) . u + noise, u radar->true point, v_target rigid-body velocity of "
                 "the point, v_sensor = radar velocity (CAV velocity + yaw-rate lever arm)",
    "carla": "v_rel = (v_actor - v_sensor) . u (CARLA: the hit actor's linear velocity, 0 for static objects and "
             "the ground), u radar->hit point, v_sensor = radar velocity (CAV velocity + yaw-rate lever arm)",
}


def _radar_params(profile, overrides):
    if profile not in RADAR_PROFILES:
        raise SimulationError(f"radar_profile: expected one of {sorted(RADAR_PROFILES)}, got {profile!r}")
    try:
        return radar_params(profile, **dict(overrides or {}))
    except (TypeError, ValueError) as exc:
        raise SimulationError(str(exc)) from None


def _check_out(split_dir: str, overwrite: bool):
    root = os.path.dirname(split_dir)
    if os.path.exists(root) and not os.path.isdir(root):
        raise SimulationError(f"output root {root} exists and is not a folder")
    if os.path.isdir(split_dir) and os.listdir(split_dir) and not overwrite:
        raise SimulationError(
            f"output folder {split_dir} is not empty; pass overwrite=True (--overwrite) to replace the files "
            "the simulator writes (other files are left alone)")
    if os.path.exists(split_dir) and not os.path.isdir(split_dir):
        raise SimulationError(f"output path {split_dir} exists and is not a folder")


def _warn_foreign(sdir: str, cav_ids, frames: int, cameras: bool) -> None:
    """Warn when a scenario folder written with overwrite still holds entries this run did not write
    (left from an earlier run with other arguments): a reader would mix them with the new data."""
    expected = {str(c) for c in cav_ids} | {"data_protocol.yaml"}
    foreign = sorted(set(os.listdir(sdir)) - expected)
    suffixes = [".pcd", ".yaml"] + [f"_radar{r}.npy" for r in range(6)]
    if cameras:
        suffixes += [f"_camera{c}.png" for c in range(4)] + [f"_camera{c}_depth.npy" for c in range(4)]
    for cid in cav_ids:
        names = {timestamp(f) + suf for f in range(frames) for suf in suffixes}
        foreign += [f"{cid}/{n}" for n in sorted(set(os.listdir(os.path.join(sdir, str(cid)))) - names)]
    if foreign:
        shown = ", ".join(foreign[:5]) + (f" ... ({len(foreign)} in all)" if len(foreign) > 5 else "")
        warnings.warn(f"{sdir}: entries not written by this run were left in place ({shown}); readers will "
                      "see them too: delete them or write to a fresh output folder", stacklevel=3)


def generate(out, split: str = "train", scenarios: int = 1, frames: int = 10, cavs: int = 3,
             density: str = "sparse", seed: int = 0, overwrite: bool = False, image_size=(160, 96),
             cameras: bool = True, progress: bool = True, road: str = None,
             radar_profile: str = DEFAULT_RADAR_PROFILE, radar: Dict = None) -> List[str]:
    """Write ``scenarios`` scenarios of ``frames`` frames with ``cavs`` CAVs into ``<out>/<split>/``.

    ``image_size`` is (width, height); ``cameras=False`` skips images and depth maps (the YAML still has
    the camera calibration); ``road`` forces 'straight' or 'intersection' (default: drawn per scenario).
    ``radar_profile`` is 'carla' (CARLA's radar sensor, the default) or 'realistic' (a real 4D radar's
    detection model and noise); ``radar`` overrides fields of that profile's parameters
    (:func:`~opencood_radar.sim.radar.radar_params`, e.g. ``{"points_per_second": 30000}``).
    Refuses a non-empty ``<out>/<split>`` unless ``overwrite``; then only the files it writes are replaced.
    Returns the scenario folders.
    """
    w, h = _check_args(split, scenarios, frames, cavs, density, image_size)
    if road is not None and road not in ROAD_TYPES:
        raise SimulationError(f"road: expected one of {ROAD_TYPES} or None, got {road!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise SimulationError(f"seed: expected a non-negative integer, got {seed!r}")
    split_dir = os.path.join(os.fspath(out), split)
    _check_out(split_dir, overwrite)
    radar = _radar_params(radar_profile, radar)
    lidar, camera = LidarParams(), CameraParams(width=w, height=h)
    from tqdm import tqdm

    bar = tqdm(total=scenarios * frames * cavs, desc=f"simulate {split}", unit="cav-frame",
               disable=not progress)
    folders = []
    try:
        for s in range(scenarios):
            sc = build_scene(seed, split, s, frames, cavs, density, road)
            name = f"scene_{s:04d}"
            sdir = os.path.join(split_dir, name)
            ego_vel: Dict[int, List] = {cid: [] for cid in sc.cav_ids}
            for f in range(frames):
                state = sc.state(f)
                ts = timestamp(f)
                for k, cid in enumerate(sc.cav_ids):
                    rng = scenario_rng(seed, split, s, 1 + f * 8 + k)
                    res = simulate_cav_frame(sc, state, cid, rng, lidar, radar, camera, cameras)
                    cdir = os.path.join(sdir, str(cid))
                    os.makedirs(cdir, exist_ok=True)
                    base = os.path.join(cdir, ts)
                    atomic_write_bytes(base + ".pcd", encode_pcd(res["lidar"]))
                    for r, rd in enumerate(res["radar"]):
                        atomic_write_bytes(f"{base}_radar{r}.npy", _npy_bytes(rd["points"]))
                    for c, (img, depth) in enumerate(res["camera"]):
                        atomic_write_bytes(f"{base}_camera{c}.png", _png_bytes(img))
                        atomic_write_bytes(f"{base}_camera{c}_depth.npy", _npy_bytes(depth))
                    atomic_write_text(base + ".yaml", _dump_yaml(res["yaml"]))
                    ego_vel[cid].append(res["yaml"]["true_ego_velocity"])
                    bar.update(1)
            protocol = {
                "generator": GENERATOR_VERSION,
                "split": split, "scenario": name, "scenario_index": s, "seed": int(seed),
                "frames": int(frames), "cavs": int(cavs), "density": density, "frame_dt": FRAME_DT,
                "timestamp_step": 2, "road": sc.road, "scene": sc.params,
                "cav_ids": [int(c) for c in sc.cav_ids],
                "cameras_rendered": bool(cameras), "image_size": [w, h],
                "lidar": asdict(lidar), "radar_profile": profile_of(radar), "radar": asdict(radar),
                "camera": asdict(camera),
                "lidar_mount": [0.0, 0.0, LIDAR_HEIGHT, 0.0],
                "radar_mounts": [list(m) for m in radar_mounts(radar)],
                "camera_mounts": [list(m) for m in CAMERA_MOUNTS],
                "doppler": DOPPLER_NOTE[profile_of(radar)],
                "true_ego_velocity": {int(c): v for c, v in ego_vel.items()},
            }
            atomic_write_text(os.path.join(sdir, "data_protocol.yaml"), _dump_yaml(protocol))
            _warn_foreign(sdir, sc.cav_ids, frames, cameras)
            folders.append(sdir)
    finally:
        bar.close()
    return folders
