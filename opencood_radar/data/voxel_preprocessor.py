"""The registered voxel pre-processor (``preprocess.core_method: RadarVoxelPreprocessor``): its configuration and
flow; the voxelisation kernels are in :mod:`opencood_radar.ops.voxelize` (the policy is written there) and the
deferred (``voxelize_on: device``) route in :mod:`opencood_radar.ops.device_voxelize`."""
from __future__ import annotations

from typing import Dict

import numpy as np
import torch

from opencood_radar.config.validate import check_keys
from opencood_radar.ops.collate import collate_voxels
from opencood_radar.ops.device_voxelize import deferred_points, voxelize_args
from opencood_radar.ops.voxelize import grid_size_of, voxelize_numpy, voxelize_spconv, voxelize_torch
from opencood_radar.registry import PREPROCESSORS

_ARGS = {"voxel_size", "max_points_per_voxel", "max_voxel_train", "max_voxel_test", "backend", "voxelize_on"}
_TOP = {"core_method", "args", "cav_lidar_range"}


@PREPROCESSORS.register()
class RadarVoxelPreprocessor:
    """Voxel pre-processor for LiDAR (C = 4) and radar (C = 8) points, OpenCOOD ``SpVoxelPreprocessor`` style.

    ``preprocess_params``: ``{core_method: RadarVoxelPreprocessor, cav_lidar_range: [6], args: {voxel_size: [3],
    max_points_per_voxel, max_voxel_train, max_voxel_test, backend: torch|spconv, voxelize_on: dataset|device}}``.
    Any other key raises.
    ``preprocess(points (N, C) np) -> dict(voxel_features (M, P, C), voxel_coords (M, 3) zyx, voxel_num_points (M,))``
    as numpy arrays, like OpenCOOD. ``prepare(points)`` is what the datasets call: ``preprocess`` with
    ``voxelize_on: dataset`` (the default), the points to voxelise in the model's forward with ``device``
    (:mod:`opencood_radar.ops.device_voxelize`).
    """

    def __init__(self, preprocess_params: dict, train: bool):
        check_keys(preprocess_params, _TOP, "preprocess", allow_none=False)
        args = check_keys(preprocess_params.get("args") or {}, _ARGS, "preprocess.args")
        if "cav_lidar_range" not in preprocess_params:
            raise ValueError("preprocess.cav_lidar_range: missing; expected [xmin, ymin, zmin, xmax, ymax, zmax]")
        self.params = preprocess_params
        self.train = bool(train)
        self.lidar_range = [float(v) for v in preprocess_params["cav_lidar_range"]]
        if len(self.lidar_range) != 6:
            raise ValueError(f"preprocess.cav_lidar_range: expected 6 numbers, got {self.lidar_range}")
        self.voxel_size = [float(v) for v in args.get("voxel_size", [0.4, 0.4, 4.0])]
        if len(self.voxel_size) != 3 or min(self.voxel_size) <= 0:
            raise ValueError(f"preprocess.args.voxel_size: expected 3 positive numbers, got {self.voxel_size}")
        self.max_points_per_voxel = int(args.get("max_points_per_voxel", 32))
        self.max_voxels = int(args.get("max_voxel_train", 32000) if train else args.get("max_voxel_test", 70000))
        self.backend = str(args.get("backend", "torch"))
        if self.backend not in ("torch", "spconv"):
            raise ValueError(f"preprocess.args.backend: expected 'torch' or 'spconv', got {self.backend!r}")
        if self.backend == "spconv":
            try:
                import spconv.pytorch.utils  # noqa: F401
            except Exception as exc:
                raise ImportError("preprocess.args.backend: 'spconv' needs the optional package spconv "
                                  "(pip install spconv); use backend: torch otherwise") from exc
        self.voxelize_on = str(args.get("voxelize_on", "dataset"))
        if self.voxelize_on not in ("dataset", "device"):
            raise ValueError(f"preprocess.args.voxelize_on: expected 'dataset' (voxelise in __getitem__) or "
                             f"'device' (voxelise in the model's forward), got {self.voxelize_on!r}")
        if self.voxelize_on == "device" and self.backend == "spconv":
            raise ValueError("preprocess.args.voxelize_on: 'device' voxelises with our torch voxeliser (the voxel sets "
                             "of spconv's); set backend: torch, or voxelize_on: dataset to use spconv")
        self.grid_size = grid_size_of(self.lidar_range, self.voxel_size)

    def voxelize_args(self) -> dict:
        """The arguments that travel with deferred points (``voxelize_on: device``)."""
        return voxelize_args(self.voxel_size, self.lidar_range, self.max_points_per_voxel, self.max_voxels)

    def prepare(self, points: np.ndarray, dynamic_column: bool = False) -> dict:
        """What a dataset stores per agent: the voxels (``voxelize_on: dataset``) or the points with the voxeliser's
        arguments (``device``). ``dynamic_column``: the last column is the 0/1 dynamic flag of flag-encoded radar;
        with ``dataset`` it is split off into ``voxel_dynamic`` (M, P) bool here, with ``device`` after the
        voxelisation in the model."""
        if self.voxelize_on == "device":
            return deferred_points(points, self.voxelize_args(), dynamic_column)
        vox = self.preprocess(points)
        if dynamic_column:
            vf = vox["voxel_features"]
            vox = dict(vox, voxel_features=np.ascontiguousarray(vf[..., :-1]), voxel_dynamic=np.ascontiguousarray(vf[..., -1] > 0.5))
        return vox

    def voxelize(self, points) -> Dict[str, torch.Tensor]:
        fn = voxelize_torch if self.backend == "torch" else voxelize_spconv
        return fn(points, self.voxel_size, self.lidar_range, self.max_points_per_voxel, self.max_voxels)

    def preprocess(self, points: np.ndarray) -> Dict[str, np.ndarray]:
        pts = np.ascontiguousarray(np.asarray(points, np.float32))
        if self.backend == "torch":  # numpy end to end (no torch round trip)
            return voxelize_numpy(pts, self.voxel_size, self.lidar_range, self.max_points_per_voxel,
                                  self.max_voxels)
        out = self.voxelize(torch.from_numpy(pts))
        return {k: v.numpy() for k, v in out.items()}

    @staticmethod
    def collate_batch(batch):
        """List of per-CAV ``preprocess`` dicts -> torch dict with ``voxel_coords`` (M, 4) [cav_idx, z, y, x]."""
        return collate_voxels(batch)
