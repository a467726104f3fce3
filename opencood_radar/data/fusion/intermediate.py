"""``RadarIntermediateFusionDataset``: OPV2V-R frames -> the batch dict of docs/design.md (HEAL's "dataset =
fusion strategy x source": this module is the intermediate-fusion strategy; the reading of the folders is
:class:`~opencood_radar.data.sources.opv2v_r.OPV2VRSource` and :class:`~opencood_radar.data.sources.v2x_r.V2XRSource`,
the labels' classes :mod:`opencood_radar.data.sources.adver_city`, the ego's previous frames
:class:`~opencood_radar.data.fusion.temporal_frames.TemporalFramesMixin`).

One class for every modality combination (``modality: {lidar, radar, camera}``), OpenCOOD's intermediate
fusion semantics: the ego plus up to ``train_params.max_cav - 1`` CAVs within ``fusion.args.comm_range`` (m);
GT boxes of all selected CAVs projected into the ego LiDAR frame, deduplicated by id (first seen wins,
the ego's first), range-filtered, order ``hwl``, padded to ``postprocess.max_num``; per-CAV voxelised
LiDAR / radar, optional camera tensors; ``pairwise_t_matrix`` ``[i, j]`` = CAV i frame -> CAV j frame
(identity with ``proj_first``); anchors and labels from the postprocessor.

``__getitem__`` runs named steps: :meth:`_choose_agents` -> :meth:`_ground_truth` -> :meth:`_read_agent` (each)
-> ``fov`` crop -> augmentation hook -> :meth:`_blank_missing_sensors` -> :meth:`_project_agents` ->
:meth:`_ego_dict`.

Layouts: OPV2V-R / V2X-R (``<ts>.pcd`` LiDAR) and Adver-City(-R) (``<ts>_lidar.ply``, labelled scenarios in
run folders, ``class`` per object, ``walkers``); GT classes from ``classes:`` (default cars).
"""
from __future__ import annotations

import os
from collections import OrderedDict
from typing import List, Optional

import numpy as np

from opencood_radar.data.voxel_preprocessor import RadarVoxelPreprocessor  # noqa: F401  (registers it)
from opencood_radar.data.doppler import dynamic_mask, rotate_radar_features
from opencood_radar.config.validate import check_keys as _check_keys
from opencood_radar.data.fusion.base import PAPER_RANGE, PAPER_VOXEL, RadarDatasetBase, check_objects
from opencood_radar.ops.point_masks import mask_ego_points, mask_points_by_range
from opencood_radar.data.fusion.temporal_frames import TemporalFramesMixin, parse_temporal
from opencood_radar.data.io.issues import DataIssues
from opencood_radar.data.io.lidar import read_lidar_file
from opencood_radar.data.io.radar import radar_reader_from_config
from opencood_radar.data.layout import index_split
from opencood_radar.config.radar_schema import RADAR_SECTION_KEYS, radar_columns, radar_feature_dim
from opencood_radar.data.sources.adver_city import frame_objects, parse_classes
from opencood_radar.data.sources.opv2v_r import OPV2VRSource, project_world_objects
from opencood_radar.data.sources.v2x_r import V2XRSource
from opencood_radar.data.wild import WildSetting
from opencood_radar.errors import ConfigError, DataError
from opencood_radar.registry import DATASETS
from opencood_radar.utils.transforms import x1_to_x2

_MODALITY_KEYS = {"lidar", "radar", "camera"}
#: hypes ``radar`` keys: the reader's + the dataset's (:data:`~opencood_radar.config.radar_schema.RADAR_SECTION_KEYS`)
_RADAR_KEYS = set(RADAR_SECTION_KEYS)
_CAMERA_KEYS = {"depth_source", "cams", "final_dim", "mean", "std"}
_FUSION_ARGS = {"proj_first", "comm_range", "cur_ego_pose_flag", "clip_pc"}
_LIDAR_KEYS = {"file_name"}


def _to_frame(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    """A copy of (N, >=3) points with xyz moved by the 4x4 ``T`` (float64 maths, float32 result)."""
    out = points.copy()
    out[:, :3] = (out[:, :3].astype(np.float64) @ T[:3, :3].T + T[:3, 3]).astype(np.float32)
    return out


@DATASETS.register()
class RadarIntermediateFusionDataset(OPV2VRSource, V2XRSource, TemporalFramesMixin, RadarDatasetBase):
    """Intermediate-fusion dataset with LiDAR / 4D radar / camera switches (see module docstring).

    Args:
        params: the hypes dict (OpenCOOD schema + ``modality``, ``radar``, ``camera`` sections; docs/data.md).
        visualize: also return ``origin_lidar`` (all CAVs' LiDAR points in the ego frame).
        train: picks ``root_dir`` (True) or ``validate_dir`` (False) and ``max_voxel_train/test``.
        split_dir: explicit split folder, or the name of a hypes key (``'test_dir'``), overriding the train
            flag's choice of ``root_dir`` / ``validate_dir``.
        post_processor: an object with the VoxelPostprocessor interface (default: built from ``postprocess``).
    """

    def __init__(self, params: dict, visualize: bool = False, train: bool = True, split_dir: Optional[str] = None,
                 post_processor=None):
        self.params = params
        self.visualize = bool(visualize)
        self.train = bool(train)
        src = params.get("__file__", "hypes")
        self.split_dir = self.resolve_split_dir(params, train, split_dir)

        mod = _check_keys(params.get("modality"), _MODALITY_KEYS, "modality")
        self.use_lidar = bool(mod.get("lidar", True))
        self.use_radar = bool(mod.get("radar", True))
        self.use_camera = bool(mod.get("camera", False))
        if not (self.use_lidar or self.use_radar or self.use_camera):
            raise ValueError("modality: at least one of lidar / radar / camera must be true")

        rad = _check_keys(params.get("radar"), _RADAR_KEYS, "radar")
        self.radar_format = str(rad.get("format", "npy_multi"))
        self.radar_reader = radar_reader_from_config(rad)
        self.dynamic_eps = float(rad.get("dynamic_eps", 0.5))
        self.history_frames = int(rad.get("history_frames", 3))
        if self.history_frames < 0:
            raise ValueError(f"radar.history_frames: expected >= 0, got {self.history_frames}")
        self.frame_dt = float(rad.get("frame_dt", 0.1))
        if not self.frame_dt > 0 or not np.isfinite(self.frame_dt):
            raise ConfigError(f"{src}: radar.frame_dt: expected seconds per frame > 0, got {rad.get('frame_dt')!r}")
        self.ego_velocity_source = self._ego_velocity_key(rad.get("ego_velocity", "backward"), src)
        self.history_compensation = bool(rad.get("history_compensation", True))
        self.lever_arm = rad.get("lever_arm", True)
        if not isinstance(self.lever_arm, bool):
            raise ConfigError(f"{src}: radar.lever_arm: expected true or false, got {self.lever_arm!r}")
        self.classes = parse_classes(params.get("classes"), f"{src}: classes")

        cam = _check_keys(params.get("camera"), _CAMERA_KEYS, "camera")
        self.depth_source = str(cam.get("depth_source", "lidar"))
        if self.depth_source not in ("lidar", "radar"):
            raise ValueError(f"camera.depth_source: expected 'lidar' or 'radar', got {self.depth_source!r}")
        self.cams = [int(c) for c in cam.get("cams", [0, 1, 2, 3])]
        self.final_dim = None if cam.get("final_dim") is None else [int(v) for v in cam["final_dim"]]
        self.img_mean = np.asarray(cam.get("mean", [0.485, 0.456, 0.406]), np.float32)
        self.img_std = np.asarray(cam.get("std", [0.229, 0.224, 0.225]), np.float32)

        fus = params.get("fusion") or {}
        fargs = _check_keys(fus.get("args"), _FUSION_ARGS, "fusion.args")
        self.proj_first = bool(fargs.get("proj_first", False))
        self.comm_range = float(fargs.get("comm_range", 70.0))
        if not self.comm_range > 0:
            raise ConfigError(f"{src}: fusion.args.comm_range: expected metres > 0, got {fargs.get('comm_range')!r}")
        self.max_cav = int((params.get("train_params") or {}).get("max_cav", 5))

        pre = params.get("preprocess")
        if pre is None:
            pre = {"core_method": "RadarVoxelPreprocessor", "cav_lidar_range": PAPER_RANGE,
                   "args": {"voxel_size": PAPER_VOXEL, "max_points_per_voxel": 32, "max_voxel_train": 32000,
                            "max_voxel_test": 70000}}
        self._setup_processors(pre, params.get("radar_preprocess"), params.get("postprocess"), train, post_processor)
        self.wild = WildSetting(params.get("wild_setting"), self.frame_dt)

        self.issues = DataIssues()
        lid = _check_keys(params.get("lidar"), _LIDAR_KEYS, "lidar")
        self.lidar_file_name = None if lid.get("file_name") is None else self._check_file_name(
            lid["file_name"], "lidar.file_name", src)
        self._reference_setup(params, train, split_dir, src)
        self.fov = params.get("fov", False)
        if not isinstance(self.fov, bool):
            raise ConfigError(f"{src}: fov: expected true or false, got {self.fov!r}")
        if self.fov and not (self.use_lidar or self.use_radar):
            raise ConfigError(f"{src}: fov: true crops point clouds and keeps boxes with points; this dataset reads "
                              "neither LiDAR nor radar")
        self.temporal_frames = parse_temporal(params.get("temporal"), src)  # 0: no previous frames
        if self.temporal_frames and not self.use_lidar:
            raise ConfigError(f"{src}: temporal.frames: the previous frames are the ego's LiDAR; needs modality.lidar: true")
        if self.temporal_frames and self.train and params.get("data_augment"):
            raise ConfigError(f"{src}: temporal.frames: not supported with data_augment (the previous frames would "
                              "need the same augmentation); set data_augment: []")
        self.scenarios = index_split(self.split_dir)
        self.samples = [(si, ti) for si, s in enumerate(self.scenarios) for ti in range(len(s.timestamps))]
        self._init_source_caches()
        if self.use_radar:
            self._probe_radar_files(src)

    def _probe_radar_files(self, src: str, n_scenarios: int = 3) -> None:
        """Refuse a radar dataset whose reader finds no radar file at all in the first frame of the first
        scenarios (every CAV): the format does not match the data (e.g. ``radar.format: pcd`` on ``.npy``
        radar), and training on zero radar points would otherwise pass with one warning."""
        probed = []
        for scen in self.scenarios[:n_scenarios]:
            if not scen.timestamps:
                continue
            ts = scen.timestamps[0]
            for cav in scen.cavs:
                if scen.has(cav, ts):
                    if self.radar_reader.exists(scen.cav_dir(cav), ts):
                        return
                    probed.append(scen.cav_dir(cav))
        if probed:
            first = probed[0]
            found = sorted(f for f in os.listdir(first) if "radar" in f)[:4] if os.path.isdir(first) else []
            raise DataError(f"{src}: radar.format: {self.radar_format!r} finds no radar file in the first frame of "
                            f"{len(probed)} CAV folder(s) (e.g. {first}); radar files there: {found or 'none'}. "
                            "Set radar.format to the data's format (docs/data.md) or modality.radar: false")

    def __len__(self) -> int:
        return len(self.samples)

    # ------------------------------------------------------------------ one sample, step by step
    def _choose_agents(self, scen, ti: int, idx: int, ego_pose) -> list:
        """``[(cav, rank, delayed timestamp index, (noisy) pose)]``: ego first, then by folder order, within
        ``comm_range`` of the ego, at most ``max_cav`` (wild setting: latency and pose noise)."""
        ts_now, ego_cav = scen.timestamps[ti], scen.cavs[0]
        chosen = []
        for rank, cav in enumerate(scen.cavs):
            if not scen.has(cav, ts_now):
                continue
            is_ego = cav == ego_cav
            delay = self.wild.delay_frames(idx, rank, is_ego)
            td = max(ti - delay, 0)
            while td < ti and not scen.has(cav, scen.timestamps[td]):
                td += 1
            meta_d = self._slim(scen, cav, scen.timestamps[td])
            pose = self.wild.noisy_pose(meta_d["lidar_pose"], idx, rank, is_ego)
            if not is_ego and np.hypot(pose[0] - ego_pose[0], pose[1] - ego_pose[1]) > self.comm_range:
                continue
            chosen.append((cav, rank, td, pose))
            if len(chosen) >= self.max_cav:
                break
        return chosen

    def _ground_truth(self, scen, ts_now: str, chosen: list, ego_pose) -> "OrderedDict[int, np.ndarray]":
        """GT ``{id: (7,) box}`` from the current frame of every chosen CAV, in the ego frame (first seen wins)."""
        objects = OrderedDict()
        for cav, _, _, _ in chosen:
            meta_now = self._yaml(scen, cav, ts_now)
            where = os.path.join(scen.cav_dir(cav), f"{ts_now}.yaml")
            found = check_objects(frame_objects(meta_now, self.classes), where)
            for oid, box in project_world_objects(found, ego_pose, self.gt_range, skip=objects).items():
                if oid not in objects:
                    objects[oid] = box
        return objects

    def _read_agent(self, scen, idx: int, cav: str, rank: int, td: int, pose) -> dict:
        """One chosen agent's raw data in its own LiDAR frame (a delayed CAV: its delayed frame): LiDAR, the
        clean reference LiDAR, radar features (+ dynamic flag), camera tensors and the sensors it carries."""
        ego_cav = scen.cavs[0]
        ts_d = scen.timestamps[td]
        need_lidar = self.use_lidar or self.visualize or (self.use_camera and self.depth_source == "lidar")
        need_radar = self.use_radar or (self.use_camera and self.depth_source == "radar")
        # the sensors this agent carries (hypes ``fleet``: mixed fleets; all of ``modality`` without one)
        sensors = self.agent_sensors(cav, cav == ego_cav, self.is_rsu(scen, cav, ts_d), scen.name, idx)
        lidar = reference = None
        if need_lidar:
            lidar = mask_ego_points(read_lidar_file(self.lidar_path(scen, cav, ts_d), self.issues))
        if self.reference_dir is not None and self.use_lidar:  # the clean LiDAR of the same frame
            reference = mask_ego_points(read_lidar_file(self.reference_lidar_path(scen, cav, ts_d), self.issues))
        radar, radar_dynamic = None, None
        if need_radar:
            got = self.radar_features_and_flags(scen, cav, td) if (sensors["radar"] or not self.use_radar) else None
            if got is None:
                radar = np.zeros((0, radar_feature_dim()), np.float32)
            else:
                radar, radar_dynamic = got
        camera = None
        if self.use_camera:
            dpts = lidar if self.depth_source == "lidar" else radar
            if dpts is not None and not sensors["lidar" if self.depth_source == "lidar" else "radar"] and (
                    self.use_lidar if self.depth_source == "lidar" else self.use_radar):
                dpts = dpts[:0]  # no depth from a sensor the agent does not carry
            camera = self._camera(scen, cav, ts_d, self._yaml(scen, cav, ts_d), dpts)
        return {"cav_id": cav, "rank": rank, "is_ego": cav == ego_cav, "timestamp": ts_d,
                "lidar_pose": pose, "lidar": lidar, "reference_lidar": reference,
                "radar": radar, "radar_dynamic": radar_dynamic, "camera": camera, "sensors": sensors}

    def _blank_missing_sensors(self, sample: dict) -> None:
        """A sensor the agent lacks yields nothing (run after augmentation: no ghosts)."""
        for entry in sample["cavs"]:
            sensors = entry.get("sensors") or {}
            self.blank_modalities(entry, {k: v for k, v in sensors.items()
                                          if (self.use_lidar if k == "lidar" else self.use_radar)})

    def _project_agents(self, sample: dict, ego_pose) -> dict:
        """Projection (``proj_first``), range filter and voxelisation of every agent: ``{lidar, reference,
        radar, camera, poses, origin_lidar, flagged}`` lists (one entry per agent).

        Flag-encoded radar (a 0/1 dynamic flag instead of a speed) in any CAV: every CAV's radar voxels carry
        ``voxel_dynamic`` (the flag, or :func:`~opencood_radar.data.doppler.dynamic_mask` of ``v_r`` for speed
        data) and the sample says per CAV whether its velocity features are real (``radar_velocity_available``)."""
        flagged = self.use_radar and any(e.get("radar_dynamic") is not None for e in sample["cavs"])
        vr_col = radar_columns()["v_r"]
        out = {"lidar": [], "reference": [], "radar": [], "camera": [], "poses": [], "origin_lidar": [],
               "flagged": flagged}
        for entry in sample["cavs"]:
            pose = entry["lidar_pose"]
            T_to_ego = x1_to_x2(pose, ego_pose)
            out["poses"].append(pose)
            lidar, radar = entry["lidar"], entry["radar"]
            if self.use_camera:
                out["camera"].append(entry["camera"])
            if lidar is not None:
                lid = _to_frame(lidar, T_to_ego) if self.proj_first else lidar
                lid = mask_points_by_range(lid, self.lidar_range)
                if self.visualize:
                    if self.proj_first:
                        out["origin_lidar"].append(lid)
                    else:
                        vis = lid.copy()
                        vis[:, :3] = (vis[:, :3].astype(np.float64) @ T_to_ego[:3, :3].T + T_to_ego[:3, 3])
                        out["origin_lidar"].append(vis)
                if self.use_lidar:
                    out["lidar"].append(self.pre_processor.prepare(lid))
            if entry.get("reference_lidar") is not None:  # projected, filtered and voxelised as the LiDAR
                ref = entry["reference_lidar"]
                ref = _to_frame(ref, T_to_ego) if self.proj_first else ref
                out["reference"].append(self.pre_processor.prepare(mask_points_by_range(ref, self.lidar_range)))
            if self.use_radar:
                if flagged:
                    dyn = entry.get("radar_dynamic")
                    if dyn is None:
                        dyn = dynamic_mask(radar[:, vr_col], self.dynamic_eps)
                    radar = np.concatenate([radar, dyn.reshape(-1, 1).astype(np.float32)], 1)
                rad = rotate_radar_features(radar, T_to_ego) if self.proj_first else radar
                rad = mask_points_by_range(rad, self.lidar_range)
                # voxels, or the points to voxelise in the model (preprocess.args.voxelize_on: device)
                out["radar"].append(self.radar_pre_processor.prepare(rad, dynamic_column=flagged))
        return out

    def _pairwise(self, poses: List) -> np.ndarray:
        """(max_cav, max_cav, 4, 4) ``[i, j]`` = CAV i frame -> CAV j frame (identity with ``proj_first``)."""
        n = len(poses)
        pairwise = np.tile(np.eye(4, dtype=np.float32), (self.max_cav, self.max_cav, 1, 1))
        if not self.proj_first:
            for i in range(n):
                for j in range(n):
                    if i != j:
                        pairwise[i, j] = x1_to_x2(poses[i], poses[j])
        return pairwise

    def _ego_dict(self, sample: dict, proj: dict, scen, ti: int, idx: int) -> dict:
        """The sample's ``ego`` dict: GT, anchors and labels, ``pairwise_t_matrix``, poses, ids, per-agent
        sensors and the processed modalities of :meth:`_project_agents`."""
        bbx, mask, ids = sample["object_bbx_center"], sample["object_bbx_mask"], sample["object_ids"]
        anchors = self.anchor_box()
        label = self.post_processor.generate_label(gt_box_center=bbx, anchors=anchors, mask=mask)
        cavs = sample["cavs"]
        ego = {"object_bbx_center": bbx, "object_bbx_mask": mask, "object_ids": ids, "cav_num": len(cavs),
               "anchor_box": anchors, "label_dict": label, "pairwise_t_matrix": self._pairwise(proj["poses"]),
               "lidar_pose": np.stack(proj["poses"]).astype(np.float32), "cav_ids": [e["cav_id"] for e in cavs],
               "sample_idx": idx, "scenario": scen.name, "timestamp": scen.timestamps[ti],
               "modality_available": {k: np.array([bool((e.get("sensors") or {}).get(k, on)) for e in cavs])
                                      for k, on in (("lidar", self.use_lidar), ("radar", self.use_radar))}}
        if self.use_lidar:
            ego["processed_lidar"] = proj["lidar"]
            if self.reference_dir is not None:
                ego["processed_de_lidar"] = proj["reference"]
        if self.use_radar:
            ego["processed_radar"] = proj["radar"]
            if proj["flagged"]:
                ego["radar_velocity_available"] = np.array([e.get("radar_dynamic") is None for e in cavs])
        if self.use_camera:
            ego["image_inputs"] = proj["camera"]
        if self.visualize:
            ol = proj["origin_lidar"]
            ego["origin_lidar"] = np.concatenate(ol, 0) if ol else np.zeros((0, 4), np.float32)
        return ego

    def __getitem__(self, idx: int) -> dict:
        si, ti = self.samples[idx]
        scen = self.scenarios[si]
        ts_now = scen.timestamps[ti]
        ego_cav = scen.cavs[0]
        ego_pose = np.asarray(self._slim(scen, ego_cav, ts_now)["lidar_pose"], np.float64)
        chosen = self._choose_agents(scen, ti, idx, ego_pose)
        objects = self._ground_truth(scen, ts_now, chosen, ego_pose)
        ids = list(objects)[: self.max_num]
        bbx, mask = self.pad_boxes([objects[i] for i in ids])
        cav_entries = [self._read_agent(scen, idx, cav, rank, td, pose) for cav, rank, td, pose in chosen]
        if self.fov:  # V2X-R's setting: points and boxes cropped to the ego's camera-0 field of view
            ids = self._crop_to_fov(scen, ego_cav, ts_now, ego_pose, cav_entries, objects, ids)
            bbx, mask = self.pad_boxes([objects[i] for i in ids])
        sample = {"sample_idx": idx, "scenario": scen.name, "timestamp": ts_now, "ego_pose": ego_pose,
                  "cavs": cav_entries, "object_bbx_center": bbx, "object_bbx_mask": mask, "object_ids": ids}
        self._augment(sample, self._augment_rng(idx))  # augmentation hook (RadarDatasetBase._augment)
        self._blank_missing_sensors(sample)
        ego_pose = np.asarray(sample["ego_pose"], np.float64)
        ego = self._ego_dict(sample, self._project_agents(sample, ego_pose), scen, ti, idx)
        if self.temporal_frames:  # the ego's previous frames (hypes ``temporal``; TemporalFramesMixin)
            ego.update(self.ego_history(scen, ti, ego_pose))
        return {"ego": ego}
