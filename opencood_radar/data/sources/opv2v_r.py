"""OPV2V-R source: how the cooperative dataset reads an OPV2V-style folder (also V2X-R's and Adver-City's,
which share it): frame yamls (cached), LiDAR files (``lidar.file_name``, ``reference_lidar``), GT labels in
the ego frame, radar scans -> Eq. (1) -> history aggregation (Eq. (2)-(4)) with the ego motion of
``radar.ego_velocity``, and camera tensors.

Radar per CAV = the current scan plus ``radar.history_frames`` earlier scans of the same CAV, each turned
into :data:`RADAR_FEATURES` by Eq. (1) -> Eq. (2) -> transform into the current frame (the CAV's own true
poses) -> Eq. (3)-(4) (see :func:`opencood_radar.data.doppler.radar_frame_features`). The sensor velocity of
Eq. (1) is each radar's own (``v + w x r_s``) from the causal ego motion (``radar.ego_velocity``); road-side
units are static; flag-encoded radar (V2X-R) skips Eq. (1)/(2) (docs/data.md).
"""
from __future__ import annotations

import os
import warnings
from collections import OrderedDict
from typing import Optional, Tuple

import numpy as np

from opencood_radar.data.doppler import (aggregate_scan_features, compensate_doppler, dynamic_mask, ego_motion_from_poses,
                                         ego_velocity_from_speed, estimate_ego_velocity_robust, line_of_sight,
                                         sensor_velocity)
from opencood_radar.config.validate import check_keys as _check_keys
import opencood_radar.data.frame_time as frame_time
from opencood_radar.data.io import frame_yaml
from opencood_radar.data.io.camera import (camera_to_lidar, check_image_intrinsics, optical_to_lidar, read_camera_image,
                                            sparse_depth)
from opencood_radar.data.io.frame_yaml import read_frame_yaml, read_frame_yaml_keys
from opencood_radar.data.io.radar import RadarScan
from opencood_radar.data.layout import LIDAR_NAMES
from opencood_radar.config.radar_schema import radar_columns, radar_feature_dim, scan_columns
from opencood_radar.errors import ConfigError, DataError, MissingRadar
from opencood_radar.ops.boxes import boxes_to_corners_3d, corners_to_boxes
from opencood_radar.utils.transforms import x1_to_x2, x_to_world, x_to_world_many

#: ``radar.ego_velocity`` values: causal ``backward`` (default), offline ``central``, ``ego_speed``, ``estimate``
EGO_VELOCITY_SOURCES = ("backward", "central", "ego_speed", "estimate")
_EGO_VELOCITY_ALIASES = {"poses": "backward", "speed": "ego_speed"}
_SLIM_KEYS = {"lidar_pose", "true_ego_pos", "ego_speed", "true_ego_velocity", "RSU"}
_REFERENCE_KEYS = {"root_dir", "validate_dir", "test_dir", "file_name"}


class _LRU:
    def __init__(self, size: int):
        self.size, self.d = size, OrderedDict()

    def get(self, key, fn):
        if key in self.d:
            self.d.move_to_end(key)
            return self.d[key]
        val = fn()
        self.d[key] = val
        if len(self.d) > self.size:
            self.d.popitem(last=False)
        return val


def project_world_objects(vehicles: dict, target_pose, gt_range, order: str = "hwl",
                          min_corners: int = 8, skip=None) -> "OrderedDict[int, np.ndarray]":
    """Objects of one frame yaml -> ``{id: (7,) box}`` in the frame at ``target_pose`` (OpenCOOD semantics).

    Box pose in the world = ``[location + center, angle]``; the 8 corners (extent = half sizes) are moved
    by ``x1_to_x2(object_pose, target_pose)`` and turned back into a centre box; a box is kept if at least
    ``min_corners`` corners lie inside ``gt_range`` (OpenCOOD ``mask_boxes_outside_range_numpy``).
    Ids in ``skip`` (a container of ints, e.g. boxes already accepted from another CAV) are not computed.
    All objects of the frame go through one array pass (objects checked by
    :func:`~opencood_radar.data.fusion.base.check_objects` first).
    """
    out = OrderedDict()
    if not vehicles:
        return out
    ids = [oid for oid in vehicles if skip is None or int(oid) not in skip]
    if not ids:
        return out
    arr = np.array([[vehicles[oid][k] for k in ("location", "center", "angle", "extent")] for oid in ids],
                   np.float64).reshape(len(ids), 4, 3)
    loc, cen, ang, ext = arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3]
    sizes = np.zeros((len(ids), 7))
    sizes[:, 3], sizes[:, 4], sizes[:, 5] = 2 * ext[:, 2], 2 * ext[:, 1], 2 * ext[:, 0]
    local = boxes_to_corners_3d(sizes, "hwl")  # (N, 8, 3) in each object's own frame
    T = np.linalg.inv(x_to_world(target_pose))[None] @ x_to_world_many(np.concatenate([loc + cen, ang], 1))
    corners = np.einsum("nkj,nij->nki", local, T[:, :3, :3]) + T[:, None, :3, 3]
    r = np.asarray(gt_range, np.float64)
    keep = np.all((corners >= r[:3]) & (corners <= r[3:6]), axis=2).sum(axis=1) >= min_corners
    if not keep.any():
        return out
    boxes = corners_to_boxes(corners[keep], order)
    for oid, box in zip((oid for oid, k in zip(ids, keep) if k), boxes):
        out[int(oid)] = box
    return out


class OPV2VRSource:
    """Mixin of :class:`~opencood_radar.data.fusion.intermediate.RadarIntermediateFusionDataset`: reading of one
    OPV2V-style split (module docstring). Uses the dataset's ``split_dir``, ``issues``, ``radar_reader``,
    ``frame_dt``, ``history_frames``, ``dynamic_eps``, ``history_compensation``, ``lever_arm``,
    ``ego_velocity_source`` and the camera settings; :meth:`_init_source_caches` sets up its caches."""

    def _init_source_caches(self) -> None:
        self._yaml_cache = _LRU(64)
        self._slim_cache = {}
        self._pose_cache = {}
        self._eq1_cache = _LRU(512)

    @staticmethod
    def _check_file_name(value, key: str, src: str) -> str:
        """A per-frame file-name pattern (``"{ts}_fog.pcd"``): must hold ``{ts}`` and a LiDAR extension."""
        name = str(value)
        if "{ts}" not in name or os.sep in name or not name.endswith((".pcd", ".ply", ".npy", ".bin")):
            raise ConfigError(f"{src}: {key}: expected a file name pattern with {{ts}} and a LiDAR extension "
                              f"(.pcd / .ply / .npy / .bin), e.g. '{{ts}}_fog.pcd' (V2X-R's fog LiDAR), got {value!r}")
        try:
            name.format(ts="000000")
        except (KeyError, IndexError, ValueError) as exc:
            raise ConfigError(f"{src}: {key}: {value!r}: only {{ts}} may be substituted ({exc})") from exc
        return name

    def lidar_path(self, scen, cav: str, ts: str) -> str:
        """The LiDAR file of ``cav`` at ``ts``: ``lidar.file_name`` (e.g. V2X-R's ``{ts}_fog.pcd``) when set,
        else the layout's file of that frame (``<ts>.pcd``, Adver-City's ``<ts>_lidar.ply``, ...)."""
        if self.lidar_file_name:
            path = os.path.join(scen.cav_dir(cav), self.lidar_file_name.format(ts=ts))
            if not os.path.isfile(path):
                raise DataError(f"{path}: not found (lidar.file_name {self.lidar_file_name!r}); every frame of the "
                                "split needs that file")
            return path
        return scen.lidar_path(cav, ts)

    def _reference_setup(self, params: dict, train: bool, split_dir: Optional[str], src: str) -> None:
        """``reference_lidar``: ``self.reference_dir`` (the split that pairs with this dataset's split:
        ``root_dir`` for training, ``validate_dir`` for validation, the named key for ``split_dir='test_dir'``;
        the split itself when only ``file_name`` is given) and ``self.reference_file_name``; reference_dir is
        None when there is no reference for this split (no ``processed_de_lidar`` in the batch)."""
        self.reference_dir, self.reference_file_name = None, None
        ref = params.get("reference_lidar")
        if ref is None:
            return
        ref = _check_keys(ref, _REFERENCE_KEYS, "reference_lidar")
        name = None if ref.get("file_name") is None else self._check_file_name(ref["file_name"],
                                                                              "reference_lidar.file_name", src)
        if split_dir is None:
            key = "root_dir" if train else "validate_dir"
        elif split_dir in _REFERENCE_KEYS:
            key = split_dir
        else:
            key = None
        if key is not None and ref.get(key):
            path = str(ref[key])
            if not os.path.isdir(path):
                raise ConfigError(f"{src}: reference_lidar.{key}: {path!r} is not a folder; expected the clean "
                                  f"LiDAR split that pairs with {key} (same scenario / agent / timestamp layout)")
        elif name is not None:
            path, key = self.split_dir, "file_name"  # the clean file next to the degraded one (V2X-R)
        else:
            return
        if os.path.realpath(path) == os.path.realpath(self.split_dir) and (name is None or name == self.lidar_file_name):
            raise ConfigError(f"{src}: reference_lidar.{key}: {path!r} with the same LiDAR files is the split "
                              "itself; expected the clean split the (weather-degraded) data was made from, or a "
                              "file_name of the clean LiDAR next to the degraded one")
        self.reference_dir, self.reference_file_name = path, name

    def reference_lidar_path(self, scen, cav: str, ts: str) -> str:
        """The clean LiDAR file of ``cav`` at ``ts`` under ``reference_lidar``: ``file_name`` in the agent's
        folder of the reference split when given, else the same path relative to the split, else any LiDAR
        file name of that frame in the same folder (a converter may write ``<ts>.pcd`` for a
        ``<ts>_lidar.ply`` source). A missing file is a DataError naming both paths."""
        own = self.lidar_path(scen, cav, ts)
        folder = os.path.join(self.reference_dir, os.path.relpath(scen.cav_dir(cav), self.split_dir))
        if self.reference_file_name:
            cand = os.path.join(folder, self.reference_file_name.format(ts=ts))
            if os.path.isfile(cand):
                return cand
            raise DataError(f"reference_lidar: no clean LiDAR for {own} (expected {cand}, "
                            f"reference_lidar.file_name); the reference must hold every frame of the split")
        cand = os.path.join(folder, os.path.basename(own))
        if os.path.isfile(cand):
            return cand
        for name in LIDAR_NAMES:
            p = os.path.join(folder, name.format(ts=ts))
            if os.path.isfile(p):
                return p
        raise DataError(f"reference_lidar: no clean LiDAR for {own} (looked for {cand} and the other LiDAR names "
                        f"of frame {ts} in {folder}); the reference split must hold every frame of the split")

    @staticmethod
    def _ego_velocity_key(value, src: str = "hypes") -> str:
        """``radar.ego_velocity`` -> one of :data:`EGO_VELOCITY_SOURCES` (old names accepted with a warning)."""
        v = str(value)
        if v in _EGO_VELOCITY_ALIASES:
            new = _EGO_VELOCITY_ALIASES[v]
            hint = (" ('poses' used to be the central difference, which reads the next frame; write 'central' "
                    "for that offline variant)") if v == "poses" else ""
            warnings.warn(f"{src}: radar.ego_velocity: {v!r} is deprecated, read as {new!r}{hint}",
                          DeprecationWarning, stacklevel=3)
            v = new
        if v not in EGO_VELOCITY_SOURCES:
            raise ConfigError(f"{src}: radar.ego_velocity: expected one of {list(EGO_VELOCITY_SOURCES)}, got {value!r}")
        return v

    def clear_caches(self) -> None:
        """Forget every cached frame (parsed yamls, poses, Eq. (1) scans, the yaml scalar memo): the next
        sample reads and parses all its files again (benchmarks of cold access)."""
        self._yaml_cache.d.clear()
        self._eq1_cache.d.clear()
        self._slim_cache.clear()
        self._pose_cache.clear()
        frame_yaml.clear_yaml_memo()

    def _yaml(self, scen, cav: str, ts: str) -> dict:
        """Full per-frame yaml (LRU cache)."""
        path = os.path.join(scen.cav_dir(cav), f"{ts}.yaml")

        def load():
            meta = read_frame_yaml(path)
            self._slim_cache.setdefault(path, {k: v for k, v in meta.items() if k in _SLIM_KEYS or k.startswith("radar")})
            return meta

        return self._yaml_cache.get(path, load)

    def _slim(self, scen, cav: str, ts: str) -> dict:
        """Poses, speed and radar extrinsics of a frame (kept for the whole run: history frames and ego
        velocity need them, and re-parsing the full yaml is the dominant cost)."""
        path = os.path.join(scen.cav_dir(cav), f"{ts}.yaml")
        hit = self._slim_cache.get(path)
        if hit is None:
            full = self._yaml_cache.d.get(path) if hasattr(self._yaml_cache, "d") else None
            if full is not None:
                hit = {k: v for k, v in full.items() if k in _SLIM_KEYS or k.startswith("radar")}
            else:  # parse only the slim keys (the vehicles section is most of the parse time)
                hit = read_frame_yaml_keys(path, _SLIM_KEYS, ("radar",))
            self._slim_cache[path] = hit
        return hit

    def _pose(self, scen, cav: str, ts: str) -> list:
        """``lidar_pose`` of a frame: from the frame's cached yaml when there is one, else its ``lidar_pose``
        entry alone (the frames only the ego-motion rule reads, up to three before the oldest history frame:
        :mod:`~opencood_radar.data.frame_time`'s repeat checks)."""
        path = os.path.join(scen.cav_dir(cav), f"{ts}.yaml")
        hit = self._slim_cache.get(path)
        if hit is not None:
            return hit["lidar_pose"]
        pose = self._pose_cache.get(path)
        if pose is None:
            full = self._yaml_cache.d.get(path)
            pose = (full if full is not None else read_frame_yaml_keys(path, ("lidar_pose",), ()))["lidar_pose"]
            self._pose_cache[path] = pose
        return pose

    def _radar_scan(self, scen, cav: str, ts: str) -> Optional[RadarScan]:
        cav_dir = scen.cav_dir(cav)

        def load():
            try:
                return self.radar_reader(cav_dir, ts, self._slim(scen, cav, ts), self.issues)
            except MissingRadar as exc:
                self.issues.add("missing_radar", 1, f"{exc}: no radar for CAV {cav} at {ts}")
                return None

        return load()

    def is_rsu(self, scen, cav: str, ts: str) -> bool:
        """A road-side unit: a negative folder id or ``RSU: true`` in its frame yaml (static: no ego motion)."""
        if cav.startswith("-"):
            return True
        return self._slim(scen, cav, ts).get("RSU") is True

    def _radar_eq1(self, scen, cav: str, ti: int):
        """Cached per scan: ``(xyz, v_rel, v_r (Eq. 1), u, dynamic)`` in the scan's LiDAR frame, or None if
        missing. ``dynamic`` is None for speed data (m/s); for flag-encoded data (``velocity_encoding ==
        'flag'``: the 4th value is a 0/1 dynamic flag, not a speed) Eq. (1) is skipped, ``v_rel = v_r = 0``
        and ``dynamic`` is the flag."""
        ts = scen.timestamps[ti]

        def load():
            scan = self._radar_scan(scen, cav, ts)
            if scan is None:
                return None
            sc = scan_columns()
            xyz = scan.points[:, sc.xyz].astype(np.float64)
            v_rel = scan.points[:, sc["v_rel"]].astype(np.float64)
            flag = getattr(scan, "velocity_encoding", "mps") == "flag"
            if len(scan) == 0:
                return xyz, v_rel, v_rel, xyz, (np.zeros(0, bool) if flag else None)
            origins = scan.origins.astype(np.float64)
            u = line_of_sight(xyz, origins)
            if flag:
                zero = np.zeros_like(v_rel)
                return xyz, zero, zero, u, v_rel > 0.5
            v_r = compensate_doppler(xyz, v_rel, self.sensor_velocities(scen, cav, ti, scan), origins, u=u)
            return xyz, v_rel, v_r, u, None

        return self._eq1_cache.get((scen.path, cav, ts), load)

    def ego_motion(self, scen, cav: str, ti: int, scan: Optional[RadarScan] = None) -> Tuple[np.ndarray, np.ndarray]:
        """``(v, w)``: linear velocity (m/s) of the LiDAR origin and angular velocity (rad/s) in the CAV's LiDAR
        frame at timestamp index ``ti``, from ``radar.ego_velocity``:

        * ``backward`` (default, causal): twist from the previous pose to the current one
          (:func:`doppler.ego_motion_from_poses`); the first frame of a sequence uses ``ego_speed``;
        * ``central`` (offline: reads the next frame): twist over the previous and next poses;
        * ``ego_speed``: the recorded speed along the vehicle yaw (:func:`doppler.ego_velocity_from_speed`),
          yaw rate from the backward pose difference;
        * ``estimate``: robust fit to the scan's own Doppler (:func:`doppler.estimate_ego_velocity_robust`),
          else ``backward``.
        Road-side units are static: ``(0, 0)``. Time steps come from the timestamps, a repeated frame takes the
        previous frame's motion and an implausible speed is refused (:mod:`opencood_radar.data.frame_time`).
        """
        ts = scen.timestamps
        zero = np.zeros(3)
        if self.is_rsu(scen, cav, ts[ti]):
            return zero, zero
        pose_of = lambda t: self._pose(scen, cav, t)  # noqa: E731
        if frame_time.is_repeat(scen, cav, ti, pose_of):
            self.issues.add("repeated_frame", 1, f"{frame_time.frame_path(scen, cav, ts[ti])}: same lidar_pose as "
                            f"frame {ts[ti - 1]} while moving (a repeated frame): its ego motion is that frame's")
            return self.ego_motion(scen, cav, ti - 1, scan)
        v, w = self._ego_motion_from_data(scen, cav, ti, scan, pose_of)
        frame_time.check_ego_speed(v, scen, cav, ts[ti], f"radar.ego_velocity: {self.ego_velocity_source}")
        return v, w

    def _ego_motion_from_data(self, scen, cav: str, ti: int, scan, pose_of) -> Tuple[np.ndarray, np.ndarray]:
        """:meth:`ego_motion` of a frame that is not a repeat (time steps from the timestamps)."""
        ts = scen.timestamps
        zero = np.zeros(3)
        cur = self._slim(scen, cav, ts[ti])
        back_frame = frame_time.previous_frame(scen, cav, ti, pose_of, self.frame_dt)
        prev, dt_prev = (None, self.frame_dt) if back_frame is None else back_frame[:2]
        src = self.ego_velocity_source
        if src == "estimate" and scan is not None:
            sc = scan_columns()
            v, ratio, _ = estimate_ego_velocity_robust(scan.points[:, sc.xyz], scan.points[:, sc["v_rel"]],
                                                               scan.origins)
            if ratio > 0:
                back = ego_motion_from_poses(cur["lidar_pose"], prev, None, dt_prev, "backward")
                return v, (zero if back is None else back[1])
        if src in ("backward", "central", "estimate"):
            nxt, dt_next = None, None
            if src == "central":
                fwd = frame_time.next_frame(scen, cav, ti, pose_of, self.frame_dt)
                nxt, dt_next = (None, None) if fwd is None else fwd[:2]
            mode = "central" if src == "central" else "backward"
            vw = ego_motion_from_poses(cur["lidar_pose"], prev, nxt, dt_prev if prev is not None else dt_next, mode,
                                       dt_next=dt_next)
            if vw is not None:
                return vw
        vehicle_pose = cur.get("true_ego_pos", cur["lidar_pose"])
        v = ego_velocity_from_speed(float(cur.get("ego_speed", 0.0) or 0.0), vehicle_pose, cur["lidar_pose"])
        back = ego_motion_from_poses(cur["lidar_pose"], prev, None, dt_prev, "backward")
        return v, (zero if back is None else back[1])

    def _ego_velocity(self, scen, cav: str, ti: int, scan: RadarScan) -> np.ndarray:
        """Linear ego velocity (m/s) of the LiDAR origin in its frame (:meth:`ego_motion`)."""
        return self.ego_motion(scen, cav, ti, scan)[0]

    def sensor_velocities(self, scen, cav: str, ti: int, scan: RadarScan) -> np.ndarray:
        """Per-point velocity (N, 3) m/s of the radar that saw each point, in the LiDAR frame: the ``v_ego`` of
        Eq. (1) for that radar, ``v + w x r_s`` with ``r_s`` its mount (``scan.origins``;
        :func:`doppler.sensor_velocity`); ``radar.lever_arm: false`` gives every radar the LiDAR's ``v``."""
        v, w = self.ego_motion(scen, cav, ti, scan)
        if not self.lever_arm or not np.any(w):
            return v
        return sensor_velocity(v, w, scan.origins.astype(np.float64))

    def radar_features(self, scen, cav: str, ti: int) -> Optional[np.ndarray]:
        """(N, F) RADAR_FEATURES of CAV ``cav`` at timestamp index ``ti`` (current + history), in its LiDAR
        frame at ``ti``; None if the current scan is missing. History frames that do not exist (start of the
        sequence) or are missing are skipped."""
        out = self.radar_features_and_flags(scen, cav, ti)
        return None if out is None else out[0]

    def radar_features_and_flags(self, scen, cav: str, ti: int) -> Optional[Tuple[np.ndarray, Optional[np.ndarray]]]:
        """:meth:`radar_features` plus the per-point dynamic flag (N,) bool of flag-encoded data (None when
        every scan used carries speeds in m/s)."""
        ts = scen.timestamps
        cur_pose = self._slim(scen, cav, ts[ti])["lidar_pose"]
        feats, flags, have_current, any_flag = [], [], False, False
        for k in range(0, self.history_frames + 1):
            tk = ti - k
            if tk < 0:
                break
            if not scen.has(cav, ts[tk]):
                continue
            pre = self._radar_eq1(scen, cav, tk)
            if pre is None:
                continue
            if k == 0:
                have_current = True
            xyz, v_rel, v_r, u, dyn = pre
            any_flag = any_flag or dyn is not None
            if xyz.shape[0] == 0:
                continue
            T = None if k == 0 else x1_to_x2(self._slim(scen, cav, ts[tk])["lidar_pose"], cur_pose)
            age = frame_time.seconds_back(scen, ts[tk], ts[ti], self.frame_dt)  # from the timestamps (a gap counts)
            feats.append(aggregate_scan_features(xyz, v_rel, v_r, u, age, T, self.dynamic_eps,
                                                         self.history_compensation))
            flags.append(dyn)
        if not have_current:
            return None
        F = radar_feature_dim()
        if not feats:
            return np.zeros((0, F), np.float32), (np.zeros(0, bool) if any_flag else None)
        out = np.concatenate(feats, 0).astype(np.float32)
        if not any_flag:
            return out, None
        vr = radar_columns()["v_r"]
        dyn = np.concatenate([d if d is not None else dynamic_mask(f[:, vr], self.dynamic_eps)
                              for d, f in zip(flags, feats)])
        return out, dyn

    def _camera(self, scen, cav: str, ts: str, meta: dict, depth_points: np.ndarray) -> dict:
        """``{imgs, intrins, extrinsics, depth_map}`` of the cameras ``camera.cams`` of one agent's frame: images
        normalised (and resized to ``final_dim``, intrinsics scaled alike), optical camera -> LiDAR extrinsics,
        sparse depth of ``depth_points`` (:mod:`opencood_radar.data.io.camera`)."""
        imgs, intr, extr, depth = [], [], [], []
        where = os.path.join(scen.cav_dir(cav), ts + ".yaml")
        for c in self.cams:
            path = os.path.join(scen.cav_dir(cav), f"{ts}_camera{c}.png")
            key = f"camera{c}"
            if key not in meta:
                raise ValueError(f"{where}: {key}: missing camera calibration")
            arr, (W0, H0), (Hi, Wi) = read_camera_image(path, self.final_dim, self.img_mean, self.img_std)
            imgs.append(arr)
            K = check_image_intrinsics(path, (W0, H0), meta[key].get("intrinsic"), f"{where}: {key}.intrinsic")
            K[0] *= Wi / W0
            K[1] *= Hi / H0
            E = optical_to_lidar(camera_to_lidar(meta[key], meta["lidar_pose"], f"{where}: {key}", self.issues))
            intr.append(K)
            extr.append(E)
            depth.append(sparse_depth(depth_points, E, K, Hi, Wi))
        return {"imgs": np.stack(imgs).astype(np.float32), "intrins": np.stack(intr).astype(np.float32),
                "extrinsics": np.stack(extr).astype(np.float32), "depth_map": np.stack(depth).astype(np.float32)}
