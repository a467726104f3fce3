"""A tiny MAN TruckScenes-format dataset writer (for tests and demos without the real data).

``write_tiny_truckscenes(dataroot, version='v1.2-mini', ...)`` writes, in the devkit's own format
(``truckscenes.TruckScenes(version, dataroot)`` opens it):

* ``<dataroot>/<version>/{attribute, calibrated_sensor, category, ego_motion_cabin, ego_motion_chassis,
  ego_pose, instance, sample, sample_annotation, sample_data, scene, sensor, visibility,
  weather_annotation}.json``;
* ``<dataroot>/samples/<CHANNEL>/<CHANNEL>_<timestamp>.pcd`` (key frames) and ``<dataroot>/sweeps/...``
  (intermediate radar sweeps), written with pypcd4: LiDAR fields ``x y z intensity timestamp``, radar
  fields ``x y z vrel_x vrel_y vrel_z rcs`` (what the devkit's ``LidarPointCloud`` / ``RadarPointCloud``
  ``from_file`` read), points in the sensor frame.

The world is deliberately simple: a truck (the ego) drives a straight line or a constant-radius arc on a
flat ground plane (z = 0), cars drive straight lines at constant speed or are parked, a row of static posts
lines the road (static radar / LiDAR targets), a pedestrian and a truck give non-car classes, and one car is
placed far outside every sensor's range (annotated, never hit). Six LiDARs ray-cast boxes and the ground;
six radars ray-cast boxes on a coarse grid, keep a seeded random subset of the hits, and measure
``vrel`` = ((v_target - v_sensor) . u) u in the sensor frame, with v_sensor = v_ego + omega x r (the yaw-rate
lever arm of the mount). Key frames (samples) are 2 Hz, radar sweeps 10 Hz, LiDAR only at key frames.
Everything is a deterministic function of the arguments.

Facts about the table fields come from the devkit's source (truckscenes-devkit 1.2.0) and its schema
document; the code is ours. Unknown for the real data and only assumed here: the exact set of numeric fields
of ``weather_annotation`` records, the LiDAR intensity scale, the sensor mounting positions.
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from opencood_radar.utils.atomic import atomic_write_text

TABLES = ("attribute", "calibrated_sensor", "category", "ego_motion_cabin", "ego_motion_chassis", "ego_pose",
          "instance", "sample", "sample_annotation", "sample_data", "scene", "sensor", "visibility",
          "weather_annotation")
LIDAR_FIELDS = ("x", "y", "z", "intensity", "timestamp")
RADAR_FIELDS = ("x", "y", "z", "vrel_x", "vrel_y", "vrel_z", "rcs")

# (channel, translation in the ego frame (m), yaw (deg)); x forward, y left, z up (ego frame on the ground)
LIDAR_MOUNTS = (("LIDAR_TOP_FRONT", (2.0, 0.0, 3.6), 0.0), ("LIDAR_TOP_LEFT", (1.6, 1.2, 3.6), 90.0),
                ("LIDAR_TOP_RIGHT", (1.6, -1.2, 3.6), -90.0), ("LIDAR_LEFT", (1.2, 1.3, 2.0), 60.0),
                ("LIDAR_RIGHT", (1.2, -1.3, 2.0), -60.0), ("LIDAR_REAR", (-5.0, 0.0, 2.2), 180.0))
RADAR_MOUNTS = (("RADAR_LEFT_FRONT", (2.4, 1.1, 0.8), 30.0), ("RADAR_RIGHT_FRONT", (2.4, -1.1, 0.8), -30.0),
                ("RADAR_LEFT_SIDE", (0.0, 1.3, 0.8), 90.0), ("RADAR_RIGHT_SIDE", (0.0, -1.3, 0.8), -90.0),
                ("RADAR_LEFT_BACK", (-5.5, 1.2, 0.8), 150.0), ("RADAR_RIGHT_BACK", (-5.5, -1.2, 0.8), -150.0))

# scene tag strings as in the real descriptions (seven categories separated by ';', e.g. 'weather.clear')
SCENE_PATTERN = (
    ("weather.clear", "area.highway", 18.0, 0.0),
    ("weather.overcast", "area.city", 8.0, 0.12),
    ("weather.fog", "area.highway", 16.0, 0.0),
    ("weather.clear", "area.rural", 12.0, -0.08),
    ("weather.fog", "area.residential", 6.0, 0.05),
    ("weather.clear", "area.terminal", 3.0, 0.0),  # removed by the paper's area filter
)
KEYFRAME_US = 500_000  # 2 Hz samples
RADAR_US = 100_000  # 10 Hz radar sweeps
LIDAR_MAX_RANGE = 60.0
RADAR_MAX_RANGE = 80.0
RADAR_KEEP = 0.6  # fraction of radar ray hits kept (sparsity)
T0_US = 1_695_000_000_000_000


from opencood_radar.errors import TruckScenesWriterError  # noqa: F401  (re-exported: old import path)


# ------------------------------------------------------------------------------------------------ geometry
def quat_from_yaw(yaw: float) -> List[float]:
    """Quaternion [w, x, y, z] of a rotation by ``yaw`` (rad) about +z."""
    return [float(np.cos(yaw / 2.0)), 0.0, 0.0, float(np.sin(yaw / 2.0))]


def _rotz(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def cast_rays(origin: np.ndarray, dirs: np.ndarray, boxes: np.ndarray, max_range: float,
              ground: bool = True) -> Tuple[np.ndarray, np.ndarray]:
    """Nearest hit of rays ``origin + t dirs`` (dirs (R, 3) unit, world frame) with boxes (M, 7)
    [x, y, z_centre, l, w, h, yaw] (slab test in each box frame) and the plane z = 0.

    Returns (t (R,) m, inf = no hit within ``max_range``; index (R,) box index, -2 ground, -1 none).
    """
    R = dirs.shape[0]
    best = np.full(R, np.inf)
    idx = np.full(R, -1, np.int64)
    for m, b in enumerate(np.asarray(boxes, np.float64).reshape(-1, 7)):
        Rt = _rotz(-b[6])
        o = Rt @ (origin - b[:3])
        d = dirs @ Rt.T
        half = b[3:6] / 2.0
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(np.abs(d) > 1e-12, 1.0 / d, 1e12)
            t1 = (-half - o) * inv
            t2 = (half - o) * inv
        tmin = np.minimum(t1, t2).max(1)
        tmax = np.maximum(t1, t2).min(1)
        hit = (tmax >= tmin) & (tmin > 0.05) & (tmin < best)
        best[hit] = tmin[hit]
        idx[hit] = m
    if ground:
        with np.errstate(divide="ignore", invalid="ignore"):
            tg = np.where(dirs[:, 2] < -1e-9, -origin[2] / dirs[:, 2], np.inf)
        g = tg < best
        best[g] = tg[g]
        idx[g] = -2
    far = best > max_range
    best[far] = np.inf
    idx[far] = -1
    return best, idx


def points_in_boxes(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(M,) number of points (N, >=3) inside each box (M, 7) [x, y, z, l, w, h, yaw]."""
    out = np.zeros(len(boxes), np.int64)
    for m, b in enumerate(np.asarray(boxes, np.float64).reshape(-1, 7)):
        p = (points[:, :3] - b[:3]) @ _rotz(-b[6]).T
        out[m] = int(np.all(np.abs(p) <= b[3:6] / 2.0 + 1e-6, axis=1).sum())
    return out


# ------------------------------------------------------------------------------------------------ world
@dataclass
class Actor:
    """A box moving on a straight line: centre(t) = p0 + v t, constant yaw; ``category`` None = unannotated."""

    category: Optional[str]
    p0: np.ndarray  # (3,) world, box centre at t = 0 (m)
    size_lwh: Tuple[float, float, float]
    yaw: float
    speed: float  # m/s along the heading
    rcs: float = 10.0

    def velocity(self) -> np.ndarray:
        return self.speed * np.array([np.cos(self.yaw), np.sin(self.yaw), 0.0])

    def box(self, t: float) -> np.ndarray:
        c = self.p0 + self.velocity() * t
        return np.array([c[0], c[1], c[2], *self.size_lwh, self.yaw])


@dataclass
class EgoMotion:
    """Truck on a straight line (omega = 0) or an arc: yaw(t) = omega t, speed constant, starts at the origin."""

    speed: float
    omega: float  # yaw rate rad/s

    def pose(self, t: float) -> Tuple[np.ndarray, float]:
        yaw = self.omega * t
        if abs(self.omega) < 1e-9:
            return np.array([self.speed * t, 0.0, 0.0]), 0.0
        r = self.speed / self.omega
        return np.array([r * np.sin(yaw), r * (1.0 - np.cos(yaw)), 0.0]), yaw

    def velocity_world(self, t: float) -> np.ndarray:
        yaw = self.omega * t
        return self.speed * np.array([np.cos(yaw), np.sin(yaw), 0.0])


@dataclass
class SceneSpec:
    name: str
    description: str
    ego: EgoMotion
    actors: List[Actor] = field(default_factory=list)
    weather: Dict[str, float] = field(default_factory=dict)


def make_scene_spec(index: int, seed: int) -> SceneSpec:
    """Scene ``index`` of the pattern :data:`SCENE_PATTERN` (cycled), actors drawn with ``seed``."""
    weather, area, speed, omega = SCENE_PATTERN[index % len(SCENE_PATTERN)]
    rng = np.random.default_rng([seed, index])
    desc = ";".join([weather, area, "daytime.noon", "season.summer", "lighting.illuminated",
                     "structure.regular", "construction.unchanged"])
    ego = EgoMotion(speed, omega)
    actors: List[Actor] = []
    car = (4.5, 1.9, 1.6)
    # moving cars around the truck: (ahead x, lateral y, speed offset, same direction?)
    for k, (dx, dy) in enumerate(((18.0, 0.0), (10.0, 3.6), (-16.0, -3.6), (28.0, -3.6), (-12.0, 3.6))):
        dx += rng.uniform(-2.0, 2.0)
        v = speed + rng.uniform(-4.0, 4.0)
        actors.append(Actor("vehicle.car", np.array([dx, dy, car[2] / 2]), car, 0.0, max(v, 0.0)))
    # oncoming car, two parked cars
    actors.append(Actor("vehicle.car", np.array([40.0 + rng.uniform(0, 5), 7.2, car[2] / 2]), car, np.pi, 10.0))
    actors.append(Actor("vehicle.car", np.array([8.0 + rng.uniform(0, 3), -9.0, car[2] / 2]), car, 0.1, 0.0))
    actors.append(Actor("vehicle.car", np.array([-6.0, 9.5, car[2] / 2]), car, np.pi / 2, 0.0))
    # a truck, a pedestrian (other classes), and a car far beyond every sensor (annotated, never hit)
    actors.append(Actor("vehicle.truck", np.array([-30.0, 0.0, 1.8]), (9.0, 2.5, 3.6), 0.0, speed, 20.0))
    actors.append(Actor("human.pedestrian.adult", np.array([14.0, 11.0, 0.9]), (0.6, 0.6, 1.8), -np.pi / 2, 1.2, 0.0))
    actors.append(Actor("vehicle.car", np.array([400.0, 300.0, car[2] / 2]), car, 0.0, 0.0))
    # static posts along the road (unannotated): static LiDAR / radar targets
    for x in np.arange(-40.0, 100.0, 10.0):
        for y in (-12.0, 12.0):
            actors.append(Actor(None, np.array([x, y, 0.6]), (0.3, 0.3, 1.2), 0.0, 0.0, 5.0))
    wa = {"temperature": float(288.0 + rng.uniform(-5, 5)), "wind": float(rng.uniform(0, 6)),
          "precipitation": 0.0, "visibility": 300.0 if "fog" in weather else 10000.0}
    return SceneSpec(f"scene-tiny-{index:04d}", desc, ego, actors, wa)


def _sensor_rays(kind: str, yaw_mount: float) -> np.ndarray:
    """Ray directions (R, 3) in the sensor frame (x boresight)."""
    if kind == "lidar":
        az = np.radians(np.arange(-90.0, 90.0, 1.5))
        el = np.radians(np.array([-20.0, -14.0, -9.0, -5.0, -2.0, 0.0, 2.0]))
    else:
        az = np.radians(np.arange(-60.0, 60.0, 1.0))
        el = np.radians(np.array([-2.0, 0.0, 2.0]))
    A, E = np.meshgrid(az, el)
    return np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)


# ------------------------------------------------------------------------------------------------ writer
def _tok(*parts) -> str:
    return hashlib.md5("/".join(str(p) for p in parts).encode()).hexdigest()


def _write_pcd(path: str, columns: Sequence[np.ndarray], fields: Sequence[str], types: Sequence) -> None:
    """Binary PCD, atomically (alias of :func:`opencood_radar.data.io.pcd.write_pcd`)."""
    from opencood_radar.data.io.pcd import write_pcd

    write_pcd(path, columns, fields, types, "binary")


def _fixed_tables(T: Dict[str, list], sensors) -> None:
    """Tables that do not depend on the scenes: visibility, category, attribute, sensor, calibrated_sensor."""
    T["visibility"] = [{"token": str(i + 1), "level": lvl, "description": d} for i, (lvl, d) in enumerate(
        (("v0-40", "visibility of whole object is between 0 and 40%"), ("v40-60", "between 40 and 60%"),
         ("v60-80", "between 60 and 80%"), ("v80-100", "between 80 and 100%")))]
    cats = ("vehicle.car", "vehicle.truck", "human.pedestrian.adult")
    T["category"] = [{"token": _tok("cat", c), "name": c, "description": c, "index": i} for i, c in enumerate(cats)]
    T["attribute"] = [{"token": _tok("attr", a), "name": a, "description": a}
                      for a in ("vehicle.moving", "vehicle.parked", "pedestrian.moving")]
    for ch, tr, yaw, mod in sensors:
        T["sensor"].append({"token": _tok("sensor", ch), "channel": ch, "modality": mod})
        T["calibrated_sensor"].append({"token": _tok("cs", ch), "sensor_token": _tok("sensor", ch),
                                       "translation": list(tr), "rotation": quat_from_yaw(np.radians(yaw)),
                                       "camera_intrinsic": []})


def _ego_records(T: Dict[str, list], spec: SceneSpec, si: int, t0: int, t_us: int, name: str) -> str:
    """ego_pose and the two ego_motion records of scene ``si`` at ``t_us``; returns the ego_pose token."""
    ts = (t_us - t0) * 1e-6
    p, yaw = spec.ego.pose(ts)
    tok = _tok("ego", si, name, t_us)
    T["ego_pose"].append({"token": tok, "timestamp": t_us, "translation": p.tolist(), "rotation": quat_from_yaw(yaw)})
    for tab in ("ego_motion_cabin", "ego_motion_chassis"):
        T[tab].append({"token": _tok(tab, si, name, t_us), "timestamp": t_us, "vx": spec.ego.speed, "vy": 0.0,
                       "vz": 0.0, "ax": 0.0, "ay": spec.ego.speed * spec.ego.omega, "az": 0.0, "yaw": yaw,
                       "pitch": 0.0, "roll": 0.0, "yaw_rate": spec.ego.omega, "pitch_rate": 0.0,
                       "roll_rate": 0.0})
    return tok


def _sweep_times(mod: str, t0: int, key_us: List[int], offset: int, samples: int):
    """(times, is_key) of one channel: LiDAR at the key frames only; radar at 10 Hz from three sweeps before
    the first key frame (history for the first sample)."""
    if mod == "lidar":
        return [t + offset for t in key_us], [True] * len(key_us)
    step = KEYFRAME_US // RADAR_US
    first = -3
    js = range(first, (samples - 1) * step + 1)
    return [t0 + j * RADAR_US + offset for j in js], [(j % step == 0) and j >= 0 for j in js]


def _write_sweep(dataroot: str, fname: str, mod: str, spec: SceneSpec, rng, ts: float, t_us: int, origin,
                 dirs, R_e, R_ws, tr) -> np.ndarray:
    """Ray-cast one sweep of one sensor and write its PCD; returns the world points written."""
    boxes = np.stack([a.box(ts) for a in spec.actors])
    t_hit, idx = cast_rays(origin, dirs, boxes, LIDAR_MAX_RANGE if mod == "lidar" else RADAR_MAX_RANGE,
                           ground=(mod == "lidar"))
    ok = idx != -1
    if mod == "radar":
        ok &= (idx >= 0) & (rng.random(len(idx)) < RADAR_KEEP)
    pw = origin + dirs[ok] * t_hit[ok, None]  # world points
    ps = (pw - origin) @ R_ws  # sensor frame
    if mod == "lidar":
        inten = np.where(idx[ok] == -2, 5.0, 40.0) + rng.uniform(0, 5, ok.sum())
        _write_pcd(os.path.join(dataroot, fname), [ps[:, 0], ps[:, 1], ps[:, 2], inten, np.full(len(ps), t_us)],
                   LIDAR_FIELDS, [np.float32] * 4 + [np.uint64])
        return pw
    hit_ids = idx[ok]
    v_tgt = np.stack([spec.actors[h].velocity() for h in hit_ids]) if len(hit_ids) else np.zeros((0, 3))
    omega = np.array([0.0, 0.0, spec.ego.omega])
    v_sensor = spec.ego.velocity_world(ts) + np.cross(omega, R_e @ tr)  # world frame
    u = dirs[ok]
    v_rel = ((v_tgt - v_sensor) * u).sum(1)
    vrel_s = (v_rel[:, None] * u) @ R_ws  # radial velocity vector in the sensor frame
    rcs = np.array([spec.actors[h].rcs for h in hit_ids]) + rng.normal(0, 1.0, len(hit_ids))
    _write_pcd(os.path.join(dataroot, fname), [ps[:, 0], ps[:, 1], ps[:, 2], vrel_s[:, 0], vrel_s[:, 1],
                                                vrel_s[:, 2], rcs], RADAR_FIELDS, [np.float32] * 7)
    return pw


def _write_channel(T, dataroot: str, spec: SceneSpec, si: int, rng, t0: int, key_us: List[int], s_tok: List[str],
                   sensors, i_ch: int, rays: np.ndarray, key_points) -> int:
    """All sweeps of sensor ``i_ch`` in scene ``si``: PCD files and sample_data records. Returns files written."""
    ch, tr, yaw_m, mod = sensors[i_ch]
    samples = len(key_us)
    offset = 2_000 * i_ch  # sensors are not synchronised
    times, is_key = _sweep_times(mod, t0, key_us, offset, samples)
    sd_toks = [_tok("sd", si, ch, t) for t in times]
    R_m = _rotz(np.radians(yaw_m))
    tr = np.asarray(tr, np.float64)
    for n, (t_us, key) in enumerate(zip(times, is_key)):
        ts = (t_us - t0) * 1e-6
        p_e, yaw_e = spec.ego.pose(ts)
        R_e = _rotz(yaw_e)
        origin = p_e + R_e @ tr
        R_ws = R_e @ R_m  # sensor -> world rotation
        # sample: the key frame this sweep belongs to (key frames: own; others: the next one)
        k_next = int(np.clip(np.searchsorted(key_us, t_us - offset), 0, samples - 1))
        fname = f"{'samples' if key else 'sweeps'}/{ch}/{ch}_{t_us}.pcd"
        pw = _write_sweep(dataroot, fname, mod, spec, rng, ts, t_us, origin, rays @ R_ws.T, R_e, R_ws, tr)
        if key:
            key_points[mod][k_next].append(pw)
        T["sample_data"].append({
            "token": sd_toks[n], "sample_token": s_tok[k_next], "ego_pose_token": _ego_records(T, spec, si, t0, t_us, ch),
            "calibrated_sensor_token": _tok("cs", ch), "filename": fname, "fileformat": "pcd",
            "width": 0, "height": 0, "timestamp": int(t_us), "is_key_frame": bool(key),
            "prev": sd_toks[n - 1] if n else "", "next": sd_toks[n + 1] if n + 1 < len(times) else ""})
    return len(times)


def _write_annotations(T, spec: SceneSpec, si: int, t0: int, key_us: List[int], s_tok: List[str], key_points) -> None:
    """instance and sample_annotation records of every annotated actor of scene ``si`` (point counts from the
    key-frame sweeps)."""
    samples = len(key_us)
    for ai, a in enumerate(spec.actors):
        if a.category is None:
            continue
        inst = _tok("inst", si, ai)
        ann = [_tok("ann", si, ai, k) for k in range(samples)]
        T["instance"].append({"token": inst, "category_token": _tok("cat", a.category),
                              "nbr_annotations": samples, "first_annotation_token": ann[0],
                              "last_annotation_token": ann[-1]})
        attr = "pedestrian.moving" if a.category.startswith("human") else (
            "vehicle.moving" if a.speed > 0 else "vehicle.parked")
        for k, t_us in enumerate(key_us):
            b = a.box((t_us - t0) * 1e-6)
            n_l = sum(int(points_in_boxes(p, b[None])[0]) for p in key_points["lidar"][k])
            n_r = sum(int(points_in_boxes(p, b[None])[0]) for p in key_points["radar"][k])
            T["sample_annotation"].append({
                "token": ann[k], "sample_token": s_tok[k], "instance_token": inst,
                "attribute_tokens": [_tok("attr", attr)], "visibility_token": "4",
                "translation": b[:3].tolist(), "size": [b[4], b[3], b[5]],  # width, length, height
                "rotation": quat_from_yaw(b[6]), "num_lidar_pts": n_l, "num_radar_pts": n_r,
                "prev": ann[k - 1] if k else "", "next": ann[k + 1] if k + 1 < samples else ""})


def write_tiny_truckscenes(dataroot: str, version: str = "v1.2-mini", scenes: int = 6, samples_per_scene: int = 3,
                           seed: int = 0, overwrite: bool = False, progress: bool = False) -> Dict[str, int]:
    """Write a tiny TruckScenes-format dataset (see the module docstring). Returns table sizes.

    Args:
        dataroot: output folder (``<dataroot>/<version>/*.json``, ``<dataroot>/samples``, ``/sweeps``).
        version: version folder name (the devkit's auto-detection expects ``vX.Y-{mini,trainval,test}``).
        scenes: number of scenes; scene i uses row ``i % 6`` of :data:`SCENE_PATTERN` (weather, area,
            speed, yaw rate): clear highway, overcast city, foggy highway, clear rural, foggy residential,
            clear terminal.
        samples_per_scene: key frames per scene (2 Hz), >= 2.
        seed: actor placement seed.
        overwrite: allow an existing ``<dataroot>/<version>`` (only files this writer names are replaced).
    """
    if scenes < 1:
        raise TruckScenesWriterError(f"scenes: expected >= 1, got {scenes}")
    if samples_per_scene < 2:
        raise TruckScenesWriterError(f"samples_per_scene: expected >= 2, got {samples_per_scene}")
    table_dir = os.path.join(dataroot, version)
    if os.path.exists(table_dir) and not overwrite:
        raise TruckScenesWriterError(f"{table_dir}: already exists; pass overwrite=True (--overwrite) to replace "
                                     f"this writer's files")
    from tqdm import tqdm

    T: Dict[str, list] = {t: [] for t in TABLES}
    sensors = [(ch, tr, yaw, "lidar") for ch, tr, yaw in LIDAR_MOUNTS] + \
              [(ch, tr, yaw, "radar") for ch, tr, yaw in RADAR_MOUNTS]
    _fixed_tables(T, sensors)
    rays = [_sensor_rays(mod, yaw) for _, _, yaw, mod in sensors]
    files = 0
    for si in tqdm(range(scenes), desc="truckscenes tiny", disable=not progress):
        spec = make_scene_spec(si, seed)
        rng = np.random.default_rng([seed, si, 7])
        t0 = T0_US + si * 100_000_000
        key_us = [t0 + k * KEYFRAME_US for k in range(samples_per_scene)]
        s_tok = [_tok("sample", si, k) for k in range(samples_per_scene)]
        scene_tok = _tok("scene", si)
        wa_tok = _tok("weather", si)
        T["weather_annotation"].append({"token": wa_tok, **spec.weather})
        T["scene"].append({"token": scene_tok, "name": spec.name, "description": spec.description, "log_token": "",
                           "nbr_samples": samples_per_scene, "first_sample_token": s_tok[0],
                           "last_sample_token": s_tok[-1], "weather_annotation_token": wa_tok})
        for k in range(samples_per_scene):
            T["sample"].append({"token": s_tok[k], "timestamp": key_us[k], "scene_token": scene_tok,
                                "prev": s_tok[k - 1] if k else "", "next": s_tok[k + 1] if k + 1 < samples_per_scene else ""})
        key_points: Dict[str, List[np.ndarray]] = {"lidar": [[] for _ in key_us], "radar": [[] for _ in key_us]}
        for i_ch in range(len(sensors)):
            files += _write_channel(T, dataroot, spec, si, rng, t0, key_us, s_tok, sensors, i_ch, rays[i_ch],
                                    key_points)
        _write_annotations(T, spec, si, t0, key_us, s_tok, key_points)
    for t in TABLES:
        atomic_write_text(os.path.join(table_dir, f"{t}.json"), json.dumps(T[t], indent=0))
    sizes = {t: len(v) for t, v in T.items()}
    sizes["pcd_files"] = files
    return sizes


# ------------------------------------------------------------------------------------------------ CLI hooks
def add_truckscenes_arguments(parser) -> None:
    """Options of ``opencood-radar simulate --format truckscenes`` (besides --out, --seed, --overwrite, --quiet,
    --scenarios (scenes) and --frames (key frames per scene) that simulate already has)."""
    parser.add_argument("--ts-version", default="v1.2-mini",
                        help="TruckScenes version folder to write (default: %(default)s)")


def run_truckscenes(args) -> int:
    """``simulate --format truckscenes``: write the tiny TruckScenes-format set to ``args.out``."""
    import sys
    import time

    t0 = time.perf_counter()
    version = getattr(args, "ts_version", "v1.2-mini")
    try:
        sizes = write_tiny_truckscenes(args.out, version=version, scenes=int(getattr(args, "scenarios", 6) or 6),
                                       samples_per_scene=int(getattr(args, "frames", 3) or 3),
                                       seed=int(getattr(args, "seed", 0) or 0),
                                       overwrite=bool(getattr(args, "overwrite", False)),
                                       progress=not getattr(args, "quiet", False))
    except TruckScenesWriterError as exc:
        print(f"opencood-radar simulate: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote TruckScenes-format {version} to {args.out}: {sizes['scene']} scenes, {sizes['sample']} samples, "
          f"{sizes['sample_annotation']} annotations, {sizes['pcd_files']} PCD files in {time.perf_counter() - t0:.1f} s")
    return 0
