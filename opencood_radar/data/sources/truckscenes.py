"""``TruckScenesDataset``: MAN TruckScenes key frames -> the single-vehicle batch dict (paper §4.9, Table 6).

Reads through the optional ``truckscenes-devkit`` (``truckscenes.TruckScenes(version, dataroot)``; imported
lazily, a clear ImportError names the package when it is missing). Per key frame (``sample``):

* **frame**: the ego frame at the sample time (``getclosest('ego_pose', sample.timestamp)``, the pose the
  devkit's ``get_sample_data`` uses for boxes), shifted *down* by ``truckscenes.frame_height`` (default
  1.84 m, the nuScenes LiDAR height): ``z_ours = z_ego - frame_height``. x/y and all rotations are the ego
  frame's. The shift makes the nuScenes-aligned range, OpenCOOD's anchor z (-1 m) and its abnormal-z box
  filter ([-3, 1] m) apply unchanged; boxes and points are shifted alike.
* **LiDAR**: the key-frame sweep of every LiDAR channel (``modality == 'lidar'``, or ``lidar_channels``),
  ``[x, y, z, intensity * intensity_scale]``, sensor -> ego at the sweep's own ego pose -> world -> reference
  frame (per-sweep motion compensation).
* **Radar**: per radar channel the key-frame sweep plus ``radar.history_frames`` earlier sweeps through the
  ``sample_data.prev`` pointers (within the scene). Per sweep: ``v_rel = vrel . u`` with u the unit line of
  sight from the radar origin (:func:`radial_velocity`); the sweep is moved into the ego frame of its own
  time, where the radar's velocity is ``v_ego + omega x r_mount`` (:func:`sensor_velocity`; ego velocity
  and angular velocity by default causal, the SE(3) twist from the previous sweep's ego pose,
  ``ego_velocity: backward``; ``central`` differences the previous and next sweeps (offline); ``chassis``
  reads ``ego_motion_chassis``); then :func:`opencood_radar.data.doppler.radar_frame_features` applies Eq. (1),
  Eq. (2) (history sweeps, time gap = sample time - sweep time from the timestamps), the transform into the
  reference frame and Eq. (3)-(4); the last channel is the time lag (0 for the key-frame sweep).
* **GT**: annotations whose category is a key of ``categories`` (default ``{vehicle.car: car}``), hit by at
  least ``min_points`` LiDAR or radar points (``hit_source: annotation`` uses the devkit's
  ``num_lidar_pts + num_radar_pts``; ``points`` counts the loaded key-frame points inside the box, 5 cm
  margin), inside the GT range; boxes ``[x, y, z, h, w, l, yaw]`` (``hwl``).
* **Scenes / subsets / split**: scenes whose description tags (``'weather.clear;area.highway;...'``) contain
  one of ``area_tags`` (default highway, city, residential, rural) and, optionally, meet numeric
  ``weather_conditions`` on their ``weather_annotation`` record; subsets by weather tag (default ``clear``:
  weather.clear / weather.overcast, ``fog``: weather.fog); each subset is split 80/10/10 (``split_fractions``)
  with a fixed seed (``split_seed``), by *scene* (default ``split_by: scene``: no near-duplicate neighbouring
  frames across parts) or by sample (:func:`split_units`).

Which split a dataset holds comes from its split folder (``root_dir`` / ``validate_dir`` / ``test_dir``):
a file ``<split_dir>/truckscenes_split.json`` written by :func:`prepare_split_folders` (sample tokens,
dataroot, version), or else the folder's name (``train``, ``validate``/``val``, ``test``/``test_clear``,
``test_fog``, or ``<subset>_<train|val|test|all>``) with ``truckscenes.dataroot`` (default: the folder's
parent). See docs/truckscenes.md.
"""
from __future__ import annotations

from __future__ import annotations

import json
import os
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from opencood_radar.data.doppler import line_of_sight, radar_frame_features, sensor_velocity as _sensor_velocity
from opencood_radar.data.doppler import twist_between_transforms
from opencood_radar.config.validate import check_keys as _check_keys
from opencood_radar.data.fusion.base import RadarDatasetBase
from opencood_radar.ops.point_masks import mask_points_by_range
from opencood_radar.config.radar_schema import radar_columns, radar_feature_dim
from opencood_radar.data.sources.truckscenes_split import (HIT_MARGIN, SPLIT_FILE, SPLIT_FORMAT, TruckScenesConfig,
                                                           open_truckscenes, parse_split_name, split_samples)
from opencood_radar.errors import TruckScenesError
from opencood_radar.ops.boxes import boxes_to_corners_3d
from opencood_radar.registry import DATASETS

_RADAR_KEYS = {"history_frames", "frame_dt", "dynamic_eps", "history_compensation"}
_MODALITY_KEYS = {"lidar", "radar", "camera"}
_FUSION_ARGS = {"proj_first", "cur_ego_pose_flag", "comm_range", "clip_pc"}


# ---------------------------------------------------------------------------------------------- geometry
def quat_to_matrix(q: Sequence[float]) -> np.ndarray:
    """3x3 rotation matrix of a quaternion [w, x, y, z] (the devkit's order), normalised first."""
    q = np.asarray(q, np.float64)
    n = np.linalg.norm(q)
    if q.shape != (4,) or n < 1e-12:
        raise TruckScenesError(f"rotation: expected a quaternion [w, x, y, z], got {q.tolist()}")
    w, x, y, z = q / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def pose_matrix(record: dict) -> np.ndarray:
    """4x4 of a record with ``translation`` (3,) and ``rotation`` [w, x, y, z] (child -> parent frame)."""
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(record["rotation"])
    T[:3, 3] = np.asarray(record["translation"], np.float64)
    return T


def _yaw_of(R: np.ndarray) -> float:
    return float(np.arctan2(R[1, 0], R[0, 0]))


def radial_velocity(xyz_sensor: np.ndarray, vrel_sensor: np.ndarray) -> np.ndarray:
    """Relative radial velocity (m/s, positive receding) of radar points: the ``vrel_x, vrel_y, vrel_z`` vector
    projected on the unit line of sight u = p / |p| from the radar origin (sensor frame); 0 at the origin."""
    return (np.asarray(vrel_sensor, np.float64) * line_of_sight(np.asarray(xyz_sensor, np.float64))).sum(1)


def sensor_velocity(v_ego: np.ndarray, yaw_rate, mount: np.ndarray) -> np.ndarray:
    """Velocity (m/s) of a sensor mounted at ``mount`` (ego frame, m): ``v_ego + omega x r`` with omega a
    yaw rate (rad/s, about z) or a 3-vector; all in the ego frame of that time. This is the ``v_ego`` of
    Eq. (1) for that radar (the lever-arm term matters on a truck: radars sit metres from the ego origin).
    Same as :func:`opencood_radar.data.doppler.sensor_velocity`."""
    return _sensor_velocity(v_ego, yaw_rate, mount)


def read_pcd_fields(path: str, fields: Sequence[str]) -> np.ndarray:
    """(N, len(fields)) float64 columns of a PCD file: :func:`opencood_radar.data.io.pcd.read_pcd_fields` (the one
    PCD module: header checks, truncation detected); a missing file is a FileNotFoundError naming it."""
    from opencood_radar.data.io.pcd import read_pcd_fields as _read

    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: point cloud file not found")
    return _read(path, fields)


def points_in_box_count(points: np.ndarray, box_hwl: np.ndarray, margin: float = HIT_MARGIN) -> int:
    """Number of points (N, >=3) inside an ``hwl`` box [x, y, z, h, w, l, yaw] grown by ``margin`` (m)."""
    if len(points) == 0:
        return 0
    c, s = np.cos(box_hwl[6]), np.sin(box_hwl[6])
    d = points[:, :3] - box_hwl[:3]
    lx = c * d[:, 0] + s * d[:, 1]
    ly = -s * d[:, 0] + c * d[:, 1]
    h, w, l = box_hwl[3:6]
    return int(((np.abs(lx) <= l / 2 + margin) & (np.abs(ly) <= w / 2 + margin) &
                (np.abs(d[:, 2]) <= h / 2 + margin)).sum())


# ---------------------------------------------------------------------------------------------- dataset
@DATASETS.register()
class TruckScenesDataset(RadarDatasetBase):
    """MAN TruckScenes single-vehicle dataset (module docstring); batch dict as
    :class:`RadarIntermediateFusionDataset` with one CAV per sample (``record_len`` ones).

    Args:
        params: hypes (OpenCOOD schema + ``modality``, ``radar``, ``truckscenes`` sections).
        visualize: also return ``origin_lidar`` (LiDAR points in the reference frame).
        train: ``root_dir`` and ``max_voxel_train`` (True) or ``validate_dir`` and ``max_voxel_test``.
        split_dir: explicit split folder (overrides the train flag's choice).
        post_processor: an object with the VoxelPostprocessor interface (default: from ``postprocess``).
    """

    # the batch layout, collate, anchors, post-processing and feature sizes come from RadarDatasetBase

    def __init__(self, params: dict, visualize: bool = False, train: bool = True, split_dir: Optional[str] = None,
                 post_processor=None):
        self.params = params
        self.visualize = bool(visualize)
        self.train = bool(train)
        src = params.get("__file__", "hypes")
        if split_dir is None:
            key = "root_dir" if train else "validate_dir"
            if not params.get(key):
                raise TruckScenesError(f"{src}: {key}: missing; expected a split folder (e.g. <data_dir>/"
                                       f"{'train' if train else 'validate'})")
            split_dir = params[key]
        self.split_dir = os.fspath(split_dir)

        mod = _check_keys(params.get("modality"), _MODALITY_KEYS, "modality")
        self.use_lidar = bool(mod.get("lidar", True))
        self.use_radar = bool(mod.get("radar", True))
        self.use_camera = False
        if mod.get("camera", False):
            raise TruckScenesError(f"{src}: modality.camera: TruckScenesDataset has no camera branch; set it false")
        if not (self.use_lidar or self.use_radar):
            raise TruckScenesError(f"{src}: modality: at least one of lidar / radar must be true")
        rad = _check_keys(params.get("radar"), _RADAR_KEYS, "radar")
        self.history_frames = int(rad.get("history_frames", 0))
        if self.history_frames < 0:
            raise TruckScenesError(f"{src}: radar.history_frames: expected >= 0, got {self.history_frames}")
        self.dynamic_eps = float(rad.get("dynamic_eps", 0.5))
        self.history_compensation = bool(rad.get("history_compensation", True))
        # radar.frame_dt is accepted for YAML compatibility; time gaps come from the sweep timestamps
        fus = params.get("fusion") or {}
        _check_keys(fus.get("args"), _FUSION_ARGS, "fusion.args")
        self.cfg = TruckScenesConfig(params.get("truckscenes"))

        pre = params.get("preprocess")
        if not isinstance(pre, dict):
            raise TruckScenesError(f"{src}: preprocess: missing; expected the voxel pre-processor section")
        if "cav_lidar_range" not in pre:
            raise TruckScenesError(f"{src}: preprocess.cav_lidar_range: missing; expected [x0, y0, z0, x1, y1, z1]")
        self._setup_processors(pre, params.get("radar_preprocess"), params.get("postprocess"), train,
                               post_processor, TruckScenesError)

        self.dataroot, self.version, self.split_name, self.sample_tokens = self._resolve_split()
        self.ts = open_truckscenes(self.dataroot, self.version)
        self.version = self.ts.version
        missing = []
        for t in self.sample_tokens:
            try:
                self.ts.getind("sample", t)
            except KeyError:
                missing.append(t)
        if missing:
            raise TruckScenesError(f"{self.split_dir}: {len(missing)} sample token(s) of the split are not in "
                                   f"{self.dataroot}/{self.version} (first: {missing[0]})")
        if not self.sample_tokens:
            raise TruckScenesError(f"{self.split_dir}: split {self.split_name!r} holds no samples "
                                   f"(check truckscenes.area_tags / subsets / split_by)")
        self._closest: Dict[str, Tuple[np.ndarray, List[str]]] = {}

    # ------------------------------------------------------------------ split resolution
    def _resolve_split(self) -> Tuple[str, str, str, List[str]]:
        f = os.path.join(self.split_dir, SPLIT_FILE)
        if os.path.isfile(f):
            try:
                with open(f) as fh:
                    rec = json.load(fh)
            except (OSError, ValueError) as exc:
                raise TruckScenesError(f"{f}: cannot read split file ({exc})") from exc
            if not isinstance(rec, dict) or rec.get("format") != SPLIT_FORMAT:
                raise TruckScenesError(f"{f}: format: expected {SPLIT_FORMAT!r}, got {rec.get('format') if isinstance(rec, dict) else rec!r}")
            dataroot = self.cfg.dataroot or rec["dataroot"]
            return dataroot, str(rec["version"]), str(rec["split"]), list(rec["sample_tokens"])
        name = os.path.basename(os.path.normpath(self.split_dir))
        dataroot = self.cfg.dataroot or os.path.dirname(os.path.abspath(self.split_dir))
        sub, part = parse_split_name(name, list(self.cfg.subsets), self.cfg.fog_eval)
        ts = open_truckscenes(dataroot, self.cfg.version)
        return dataroot, ts.version, name, split_samples(ts, self.cfg)[sub][part]

    def __len__(self) -> int:
        return len(self.sample_tokens)

    # ------------------------------------------------------------------ reading helpers
    def _channels(self, sample: dict, modality: str) -> List[str]:
        want = self.cfg.lidar_channels if modality == "lidar" else self.cfg.radar_channels
        have = sorted(ch for ch, tok in sample["data"].items()
                      if self.ts.get("sample_data", tok)["sensor_modality"] == modality)
        if want is None:
            return have
        miss = [c for c in want if c not in have]
        if miss:
            raise TruckScenesError(f"truckscenes.{modality}_channels: {miss} not in sample {sample['token']} "
                                   f"(its {modality} channels: {have})")
        return list(want)

    def closest(self, table: str, timestamp: int) -> dict:
        """Record of ``table`` closest in time, the devkit's ``getclosest`` rule (ties -> the earlier one), with
        the sorted timestamps kept once instead of rebuilt per call."""
        if table not in self._closest:
            recs = sorted(getattr(self.ts, table), key=lambda r: r["timestamp"])
            self._closest[table] = (np.array([r["timestamp"] for r in recs], np.int64), [r["token"] for r in recs])
        ts_arr, toks = self._closest[table]
        if len(ts_arr) == 0:
            raise TruckScenesError(f"{self.dataroot}/{self.version}: table {table} is empty")
        pos = int(np.searchsorted(ts_arr, timestamp, side="left"))
        if pos == 0:
            i = 0
        elif pos == len(ts_arr):
            i = pos - 1
        else:
            i = pos if ts_arr[pos] - timestamp < timestamp - ts_arr[pos - 1] else pos - 1
        return self.ts.get(table, toks[i])

    def reference_pose(self, sample: dict) -> np.ndarray:
        """4x4 world -> reference frame (ego at the sample time, shifted down by ``frame_height``)."""
        ego = self.closest("ego_pose", sample["timestamp"])
        T = np.linalg.inv(pose_matrix(ego))
        T[2, 3] -= self.cfg.frame_height
        return T

    def _ego_state(self, sd: dict) -> Tuple[np.ndarray, np.ndarray]:
        """(ego velocity (3,) m/s, angular velocity (3,) rad/s), both in the ego frame at ``sd``'s time.

        ``backward`` (default, causal): the SE(3) twist from the previous sweep's ego pose to this one
        (:func:`doppler.twist_between_transforms`); ``central`` (offline: reads the next sweep): position
        difference of the neighbouring sweeps and their yaw difference; ``chassis`` (and the first sweep of a
        scene under ``backward``): the ``ego_motion_chassis`` record closest in time."""
        if self.cfg.ego_velocity == "backward" and sd["prev"]:
            a = self.ts.get("sample_data", sd["prev"])
            dt = (sd["timestamp"] - a["timestamp"]) * 1e-6
            if dt > 0:
                Ta = pose_matrix(self.ts.get("ego_pose", a["ego_pose_token"]))
                Tb = pose_matrix(self.ts.get("ego_pose", sd["ego_pose_token"]))
                return twist_between_transforms(Ta, Tb, dt)
        if self.cfg.ego_velocity == "central":
            nb = [self.ts.get("sample_data", t) for t in (sd["prev"], sd["next"]) if t]
            if nb:
                a = nb[0] if sd["prev"] else sd
                b = nb[-1] if sd["next"] else sd
                pa = self.ts.get("ego_pose", a["ego_pose_token"])
                pb = self.ts.get("ego_pose", b["ego_pose_token"])
                dt = (b["timestamp"] - a["timestamp"]) * 1e-6
                if dt > 0:
                    Ra, Rb = quat_to_matrix(pa["rotation"]), quat_to_matrix(pb["rotation"])
                    R = quat_to_matrix(self.ts.get("ego_pose", sd["ego_pose_token"])["rotation"])
                    v_world = (np.asarray(pb["translation"]) - np.asarray(pa["translation"])) / dt
                    dyaw = (_yaw_of(Rb) - _yaw_of(Ra) + np.pi) % (2 * np.pi) - np.pi
                    return R.T @ v_world, np.array([0.0, 0.0, float(dyaw / dt)])
        rec = self.closest("ego_motion_chassis", sd["timestamp"])
        return (np.array([rec["vx"], rec["vy"], rec["vz"]], np.float64),
                np.array([0.0, 0.0, float(rec.get("yaw_rate", 0.0))]))

    def _sweep_to_ref(self, sd: dict, T_ref: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """(sensor -> ego(t_sweep) 4x4, ego(t_sweep) -> reference 4x4)."""
        cs = self.ts.get("calibrated_sensor", sd["calibrated_sensor_token"])
        ego = self.ts.get("ego_pose", sd["ego_pose_token"])
        return pose_matrix(cs), T_ref @ pose_matrix(ego)

    def lidar_points(self, sample: dict, T_ref: np.ndarray) -> np.ndarray:
        """(N, 4) [x, y, z, intensity] of all LiDAR key-frame sweeps in the reference frame."""
        out = []
        for ch in self._channels(sample, "lidar"):
            sd = self.ts.get("sample_data", sample["data"][ch])
            pts = read_pcd_fields(os.path.join(self.dataroot, sd["filename"]), ("x", "y", "z", "intensity"))
            S, E = self._sweep_to_ref(sd, T_ref)
            T = E @ S
            xyz = pts[:, :3] @ T[:3, :3].T + T[:3, 3]
            out.append(np.concatenate([xyz, pts[:, 3:4] * self.cfg.intensity_scale], 1))
        pts = np.concatenate(out, 0) if out else np.zeros((0, 4))
        if self.cfg.ego_mask is not None and len(pts):
            x0, y0, x1, y1 = self.cfg.ego_mask
            m = (pts[:, 0] >= x0) & (pts[:, 0] <= x1) & (pts[:, 1] >= y0) & (pts[:, 1] <= y1)
            pts = pts[~m]
        return pts.astype(np.float32)

    def radar_sweep_features(self, sd: dict, T_ref: np.ndarray, dt: float) -> np.ndarray:
        """(N, 8) :data:`RADAR_FEATURES` of one radar sweep in the reference frame (Eq. 1-4 via
        :func:`doppler.radar_frame_features`), ``dt`` (s) = time lag to the sample (0 for the key frame)."""
        raw = read_pcd_fields(os.path.join(self.dataroot, sd["filename"]),
                              ("x", "y", "z", "vrel_x", "vrel_y", "vrel_z", "rcs"))
        if len(raw) == 0:
            return np.zeros((0, radar_feature_dim()), np.float32)
        S, E = self._sweep_to_ref(sd, T_ref)
        v_rel = radial_velocity(raw[:, :3], raw[:, 3:6])
        xyz_e = raw[:, :3] @ S[:3, :3].T + S[:3, 3]  # ego frame at the sweep time
        mount = S[:3, 3]
        v_ego, omega = self._ego_state(sd)
        v_s = _sensor_velocity(v_ego, omega if self.cfg.lever_arm else 0.0, mount)
        pts4 = np.concatenate([xyz_e, v_rel[:, None]], 1)
        return radar_frame_features(pts4, np.broadcast_to(mount, xyz_e.shape), v_s, dt, E,
                                            self.dynamic_eps, self.history_compensation)

    def radar_features(self, sample: dict, T_ref: np.ndarray) -> np.ndarray:
        """(N, 8) features of every radar: key-frame sweep + ``history_frames`` earlier sweeps (prev pointers)."""
        feats = []
        for ch in self._channels(sample, "radar"):
            sd = self.ts.get("sample_data", sample["data"][ch])
            t_key = sd["timestamp"]
            for k in range(self.history_frames + 1):
                dt = 0.0 if k == 0 else max((t_key - sd["timestamp"]) * 1e-6, 0.0)
                feats.append(self.radar_sweep_features(sd, T_ref, dt))
                if not sd["prev"]:
                    break
                sd = self.ts.get("sample_data", sd["prev"])
        return np.concatenate(feats, 0).astype(np.float32) if feats else np.zeros((0, radar_feature_dim()), np.float32)

    def gt_boxes(self, sample: dict, T_ref: np.ndarray, points: Optional[np.ndarray] = None
                 ) -> Tuple[np.ndarray, List[str]]:
        """((G, 7) hwl boxes in the reference frame, instance tokens) after the class / hit / range filters.
        ``points`` (N, >=3, reference frame) is needed for ``hit_source: points``."""
        boxes, ids = [], []
        R_ref = T_ref[:3, :3]
        for tok in sample["anns"]:
            ann = self.ts.get("sample_annotation", tok)
            if ann["category_name"] not in self.cfg.categories:
                continue
            c = R_ref @ np.asarray(ann["translation"], np.float64) + T_ref[:3, 3]
            yaw = _yaw_of(R_ref @ quat_to_matrix(ann["rotation"]))
            w, l, h = [float(v) for v in ann["size"]]
            box = np.array([c[0], c[1], c[2], h, w, l, yaw])
            if self.cfg.hit_source == "annotation":
                hits = int(ann.get("num_lidar_pts", 0)) + int(ann.get("num_radar_pts", 0))
            else:
                if points is None:
                    raise TruckScenesError("gt_boxes: hit_source 'points' needs the frame's points")
                hits = points_in_box_count(points, box)
            if hits < self.cfg.min_points:
                continue
            corners = boxes_to_corners_3d(box[None], "hwl")[0]
            r = np.asarray(self.gt_range)
            if not np.all((corners >= r[:3]) & (corners <= r[3:6])):
                continue
            boxes.append(box)
            ids.append(ann["instance_token"])
        return (np.stack(boxes) if boxes else np.zeros((0, 7))), ids

    # ------------------------------------------------------------------ one sample
    def __getitem__(self, idx: int) -> dict:
        tok = self.sample_tokens[idx]
        sample = self.ts.get("sample", tok)
        T_ref = self.reference_pose(sample)
        need_lidar = self.use_lidar or self.visualize or self.cfg.hit_source == "points"
        lidar = self.lidar_points(sample, T_ref) if need_lidar else None
        radar = self.radar_features(sample, T_ref) if (self.use_radar or self.cfg.hit_source == "points") else None
        hit_pts = None
        if self.cfg.hit_source == "points":
            c = radar_columns()
            cur = radar[radar[:, c["dt"]] == 0.0][:, c.xyz] if radar is not None else np.zeros((0, 3))
            hit_pts = np.concatenate([lidar[:, :3], cur], 0)
        boxes, ids = self.gt_boxes(sample, T_ref, hit_pts)
        boxes, ids = boxes[: self.max_num], ids[: self.max_num]
        bbx, mask = self.pad_boxes(boxes)
        anchors = self.anchor_box()
        label = self.post_processor.generate_label(gt_box_center=bbx, anchors=anchors, mask=mask)
        scene = self.ts.get("scene", sample["scene_token"])
        ego = {"object_bbx_center": bbx, "object_bbx_mask": mask, "object_ids": ids, "cav_num": 1,
               "anchor_box": anchors, "label_dict": label, "pairwise_t_matrix": np.eye(4, dtype=np.float32)[None, None],
               "lidar_pose": np.zeros((1, 6), np.float32), "cav_ids": ["ego"], "sample_idx": idx,
               "scenario": scene["name"], "timestamp": str(sample["timestamp"]), "sample_token": tok}
        if self.use_lidar:
            ego["processed_lidar"] = [self.pre_processor.prepare(mask_points_by_range(lidar, self.lidar_range))]
        if self.use_radar:
            ego["processed_radar"] = [self.radar_pre_processor.prepare(mask_points_by_range(radar, self.lidar_range))]
        if self.visualize:
            ego["origin_lidar"] = mask_points_by_range(lidar, self.lidar_range)
        return {"ego": ego}


# ---------------------------------------------------------------------------------------------- checks
def doppler_sanity(dataset: "TruckScenesDataset", samples: int = 20) -> Dict[str, float]:
    """Median |v_rel| and median |v_r| (m/s) over the key-frame radar returns of the first ``samples`` samples.

    Most radar returns are static, so on correctly read data the compensated median |v_r| is near 0 while
    |v_rel| is about the ego speed when driving. A median |v_r| near the ego speed means the raw ``vrel_*``
    fields are already ego-motion compensated (Eq. (1) applied twice) or the frames are wrong."""
    v_rel, v_r = [], []
    for tok in dataset.sample_tokens[:samples]:
        s = dataset.ts.get("sample", tok)
        f = dataset.radar_features(s, dataset.reference_pose(s))
        c = radar_columns()
        f = f[f[:, c["dt"]] == 0.0]
        v_rel.append(np.abs(f[:, c["v_rel"]]))
        v_r.append(np.abs(f[:, c["v_r"]]))
    a, b = np.concatenate(v_rel) if v_rel else np.zeros(0), np.concatenate(v_r) if v_r else np.zeros(0)
    return {"points": int(len(a)), "median_abs_v_rel": float(np.median(a)) if len(a) else float("nan"),
            "median_abs_v_r": float(np.median(b)) if len(b) else float("nan")}
