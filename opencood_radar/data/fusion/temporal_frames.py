"""The ego's previous frames for temporal models (hypes ``temporal: {frames: K}``; Scope, docs/models.md).

Scope (Yang et al., ICCV 2023) fuses the ego's BEV features of the current frame with those of its K previous
frames. With ``temporal.frames: K`` the dataset hands the model, per sample, the ego's LiDAR of the K frames
before the current one, each projected into the ego's *current* LiDAR frame with the ego's own (true) poses
(``x1_to_x2(pose_past, pose_now)``), range-filtered and voxelised like the current LiDAR. Collaborators get no
history: Scope's loader reads the previous frames of the ego only and its model uses only the ego's.

Order: frame ``t-1`` first, then ``t-2``, ... ``t-K`` (``history_timestamps`` of a sample lists them).
Scenario start: a frame before the first one of the scenario is the scenario's first frame, repeated
(:func:`past_frame_indices`); Scope's own loader instead moves the current frame K frames forward, which
samples some frames twice and never evaluates the first K frames of a scenario as the current one.

With radar in ``modality`` the ego's radar of the same previous frames comes too (``processed_radar_history``):
each previous frame's radar features as the dataset makes them for that frame (its own ``radar.history_frames``
aggregation, Eq. (1)-(4)), moved into the current ego frame like ``proj_first`` moves a collaborator's radar
(positions and the planar velocity vectors rotated). A flag-encoded radar's dynamic flag is not carried.

Batch keys (collate): ``processed_lidar_history`` (and ``processed_radar_history``; one voxel dict each, or
deferred points with ``voxelize_on: device``) whose agent index is ``b * K + k`` (sample b, k = 0 for ``t-1``),
and ``history_frames`` = K.
"""
from __future__ import annotations

from typing import Callable, List, Optional, Sequence

import numpy as np
import torch

from opencood_radar.data.doppler import rotate_radar_features
from opencood_radar.ops.point_masks import mask_ego_points, mask_points_by_range
from opencood_radar.data.io.lidar import read_lidar_file
from opencood_radar.config.radar_schema import radar_columns, radar_feature_dim
from opencood_radar.errors import ConfigError
from opencood_radar.ops.collate import collate_voxels
from opencood_radar.ops.device_voxelize import collate_points, is_deferred
from opencood_radar.ops.point_masks import camera_fov_mask
from opencood_radar.utils.transforms import x1_to_x2

TEMPORAL_KEYS = ("frames",)
HISTORY_KEY = "processed_lidar_history"
RADAR_HISTORY_KEY = "processed_radar_history"
HISTORY_FRAMES_KEY = "history_frames"


def parse_temporal(cfg, src: str = "hypes") -> int:
    """The hypes ``temporal`` section -> K (0 when absent: no history). ``{frames: K}``, K an integer >= 1;
    anything else is a ConfigError naming ``temporal.frames`` (or the stray key)."""
    if cfg is None:
        return 0
    if not isinstance(cfg, dict):
        raise ConfigError(f"{src}: temporal: expected a mapping {{frames: K}}, got {cfg!r}")
    bad = sorted(set(cfg) - set(TEMPORAL_KEYS))
    if bad:
        raise ConfigError(f"{src}: temporal: unknown key(s) {bad}; expected {list(TEMPORAL_KEYS)}")
    if "frames" not in cfg:
        raise ConfigError(f"{src}: temporal.frames: missing; expected the number K >= 1 of previous ego frames")
    k = cfg["frames"]
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or int(k) < 1:
        raise ConfigError(f"{src}: temporal.frames: expected an integer >= 1 (previous ego frames), got {k!r}")
    return int(k)


def past_frame_indices(t: int, frames: int, available: Optional[Callable[[int], bool]] = None) -> List[int]:
    """Timestamp indices of the ``frames`` previous frames of frame ``t`` of a scenario, newest first:
    ``[t-1, t-2, ..., t-K]``, each clamped to 0 (the scenario's first frame is repeated at its start; frame 0
    itself gets K copies of frame 0). ``available(i)``: whether the ego has frame i; a missing frame is
    replaced by the next later one that exists (at most ``t``, the current frame)."""
    if t < 0 or frames < 0:
        raise ValueError(f"past_frame_indices: expected t >= 0 and frames >= 0, got {t}, {frames}")
    out = []
    for k in range(1, frames + 1):
        i = max(t - k, 0)
        while available is not None and i < t and not available(i):
            i += 1
        out.append(i)
    return out


class TemporalFramesMixin:
    """Adds :meth:`ego_history` to a cooperative dataset with ``temporal_frames`` K > 0 (hypes ``temporal``).

    The dataset provides ``lidar_path``, ``_slim`` (frame poses), ``ego_camera0_fov``, ``fov``, ``issues``,
    ``lidar_range``, ``pre_processor`` / ``radar_pre_processor``, ``use_radar`` and
    ``radar_features_and_flags`` (:class:`~opencood_radar.data.fusion.intermediate.RadarIntermediateFusionDataset`)."""

    temporal_frames: int = 0

    def ego_history(self, scen, ti: int, ego_pose) -> dict:
        """The ego's previous-frame LiDAR of one sample: ``{processed_lidar_history: [K voxel dicts (or deferred
        points)], history_timestamps: [K str]}``, frame t-1 first, each in the ego's current LiDAR frame (true ego
        poses), ego-body points removed, range-filtered and, with ``fov: true``, cropped to the current camera-0
        field of view, then voxelised by the dataset's LiDAR pre-processor; with radar in ``modality`` also
        ``processed_radar_history`` (the same frames' radar, :meth:`_past_radar`, the radar pre-processor)."""
        ego = scen.cavs[0]
        idx = past_frame_indices(ti, self.temporal_frames, lambda i: scen.has(ego, scen.timestamps[i]))
        now = np.asarray(ego_pose, np.float64)
        fov = self.ego_camera0_fov(scen, ego, scen.timestamps[ti]) if self.fov else None
        vox, rvox, stamps = [], [], []
        for i in idx:
            ts = scen.timestamps[i]
            pts = mask_ego_points(read_lidar_file(self.lidar_path(scen, ego, ts), self.issues))
            T = x1_to_x2(self._slim(scen, ego, ts)["lidar_pose"], now)
            pts = pts.copy()
            pts[:, :3] = (pts[:, :3].astype(np.float64) @ T[:3, :3].T + T[:3, 3]).astype(np.float32)
            if fov is not None:
                pts = pts[camera_fov_mask(pts[:, :3], *fov)]
            vox.append(self.pre_processor.prepare(mask_points_by_range(pts, self.lidar_range)))
            if self.use_radar:
                rvox.append(self.radar_pre_processor.prepare(mask_points_by_range(
                    self._past_radar(scen, ego, i, T, fov), self.lidar_range)))
            stamps.append(ts)
        out = {HISTORY_KEY: vox, "history_timestamps": stamps}
        if self.use_radar:
            out[RADAR_HISTORY_KEY] = rvox
        return out

    def _past_radar(self, scen, ego: str, i: int, T: np.ndarray, fov) -> np.ndarray:
        """The ego's radar features of frame i (the dataset's own per-frame radar: Eq. (1)-(4) with its history
        aggregation), moved into the current ego frame by ``T``; (0, F) when the frame has no radar."""
        got = self.radar_features_and_flags(scen, ego, i)
        feats = np.zeros((0, radar_feature_dim()), np.float32) if got is None else got[0]
        feats = rotate_radar_features(feats, T)
        if fov is not None and len(feats):
            feats = feats[camera_fov_mask(feats[:, radar_columns().xyz], *fov)]
        return feats


def collate_history(samples: Sequence[dict]) -> dict:
    """Per-sample ``processed_lidar_history`` lists (K each) -> the batch keys: ``processed_lidar_history``
    (agent index b * K + k) and ``history_frames`` K. Every sample must hold the same K."""
    ks = {len(s[HISTORY_KEY]) for s in samples}
    if len(ks) != 1:
        raise ValueError(f"collate: samples hold different numbers of previous frames {sorted(ks)} "
                         "(temporal.frames must be the same for the whole batch)")
    out = {HISTORY_FRAMES_KEY: ks.pop()}
    for key in (HISTORY_KEY, RADAR_HISTORY_KEY):
        if all(key in s for s in samples):
            flat = [v for s in samples for v in s[key]]
            out[key] = collate_points(flat, key) if is_deferred(flat[0]) else collate_voxels(flat)
    return out


def repeat_current_as_history(batch: dict, frames: int) -> dict:
    """Synthetic batches (tests, benchmarks) without a dataset: every sample's previous frames are copies of
    its ego's current ``processed_lidar`` (and ``processed_radar``) voxels (a static scene). Adds
    ``processed_lidar_history`` (``processed_radar_history``) and ``history_frames`` to ``batch`` (in place)
    and returns it. ``record_len`` may be a list or a tensor."""
    rl = batch["record_len"]
    lens = [int(v) for v in (rl.reshape(-1).tolist() if torch.is_tensor(rl) else rl)]
    for src, dst in (("processed_lidar", HISTORY_KEY), ("processed_radar", RADAR_HISTORY_KEY)):
        if src not in batch:
            continue
        vox = batch[src]
        coords = vox["voxel_coords"]
        feats, cs, nums = [], [], []
        start = 0
        for b, n in enumerate(lens):
            keep = coords[:, 0] == start
            for k in range(frames):
                c = coords[keep].clone()
                c[:, 0] = b * frames + k
                cs.append(c)
                feats.append(vox["voxel_features"][keep])
                nums.append(vox["voxel_num_points"][keep])
            start += n
        batch[dst] = {"voxel_features": torch.cat(feats), "voxel_coords": torch.cat(cs),
                      "voxel_num_points": torch.cat(nums)}
    batch[HISTORY_FRAMES_KEY] = int(frames)
    return batch
