"""BM2CP-lite: a light CPU stand-in of BM2CP (LC / RC / RCA), kept for fast CPU runs.

Not the published architecture (see :mod:`point_pillar_bm2cp_radar` for that): a small CNN image trunk,
a per-cell modality gate instead of the voxel-level cross-attention fusion, Where2comm's fixed-threshold
communication and the plain BEV backbone. Same inputs, outputs and YAML schema as before.


Paper §3.5 "BM2CP (radar-camera)": the LiDAR branch is replaced by a radar branch (pillars and depth
guidance of the camera lift-splat); pre-fusion gating acts after the radar-camera projection into BEV
(on the modality-fused map), channel gating inside the backbone (on its output), and the residual
spatial attention refines the fused BEV before detection. Collaboration: Where2comm confidence masks
and attention fusion (:class:`~opencood_radar.models.fusion.Where2commFusion`).
"""
from __future__ import annotations

import torch
import torch.nn as nn

from ...registry import MODELS
from ..camera import LiftSplat
from ..fusion import ModalityGateFusion
from ..fusion.collaborative_pipeline import CollaborativeBEVPipeline, PillarBranch, build_doppler_mask, grid_size_from_range
from ..fusion.communication import regroup
from ..fusion.fusers import as_lengths
from opencood_radar.ops.device_voxelize import voxelize_batch_inputs
from opencood_radar.errors import ModelConfigError
from opencood_radar.config.model_args import as_float_list, check_args

BM2CP_KEYS = [
    "voxel_size", "lidar_range", "anchor_number", "max_cav", "pillar_modality", "pc_params", "img_params",
    "modality_fusion", "doppler_mask", "attention", "base_bev_backbone", "shrink_header", "fusion_args",
]
IMG_KEYS = ["grid_conf", "img_downsample", "bev_dim", "backbone", "trunk_channels", "lift_splat"]
WHERE = "model.args (point_pillar_bm2cp_lite_radar)"


@MODELS.register()
class PointPillarBm2cpLiteRadar(nn.Module):
    """``pillar_modality: lidar`` (LC) or ``radar`` (RC; + ``attention`` for RCA) feeds ``pc_params``;
    ``img_params`` builds the lift-splat camera branch whose depth is guided by ``image_inputs.depth_map``
    (the dataset fills it from the point cloud named by ``camera.depth_source``); ``img_params.lift_splat``: the
    lift-splat rules as BM2CP's (:mod:`~opencood_radar.models.camera.lift_splat`, released rules by default)."""

    #: bumped when the model's numerics change at the same hypes (cached `reproduce` trainings of an older
    #: revision are then retrained; :func:`opencood_radar.registry.model_code_revision`). 2: the lift-splat
    #: follows the released BM2CP code by default (``img_params.lift_splat``, 0.2.0)
    CODE_REVISION = 2

    def __init__(self, args: dict):
        super().__init__()
        a = check_args(args, WHERE, BM2CP_KEYS, ["voxel_size", "lidar_range", "anchor_number", "pillar_modality",
                                                  "pc_params", "img_params", "modality_fusion", "base_bev_backbone",
                                                  "fusion_args"])
        self.voxel_size, self.lidar_range = a["voxel_size"], a["lidar_range"]
        self.grid_size = grid_size_from_range(self.voxel_size, self.lidar_range, "model.args")
        self.max_cav = int(a.get("max_cav", 5))
        kind = a["pillar_modality"]
        if kind not in ("lidar", "radar"):
            raise ModelConfigError(f"model.args.pillar_modality: expected 'lidar' or 'radar', got {kind!r}")
        self.pillar = PillarBranch(a["pc_params"], kind, self.voxel_size, self.lidar_range, "model.args.pc_params")
        ip = check_args(a["img_params"], "model.args.img_params", IMG_KEYS, ["grid_conf", "bev_dim"])
        gc = ip["grid_conf"]
        r = as_float_list(self.lidar_range, "model.args.lidar_range", 6)
        for key, lo, hi in (("xbound", r[0], r[3]), ("ybound", r[1], r[4])):
            b = as_float_list(gc.get(key, []), f"model.args.img_params.grid_conf.{key}", 3) if key in gc else None
            if b is not None and (abs(b[0] - lo) > 1e-6 or abs(b[1] - hi) > 1e-6):
                raise ModelConfigError(
                    f"model.args.img_params.grid_conf.{key}: [{b[0]}, {b[1]}] must cover lidar_range [{lo}, {hi}]")
        self.camera = LiftSplat(gc, int(ip["bev_dim"]), int(ip.get("img_downsample", 8)),
                                ip.get("backbone", "small_cnn"), int(ip.get("trunk_channels", 64)),
                                options=ip.get("lift_splat"), options_where="model.args.img_params.lift_splat")
        mf = check_args(a["modality_fusion"], "model.args.modality_fusion", ["out_channels"], ["out_channels"])
        self.modality_fusion = ModalityGateFusion(self.pillar.out_channels, self.camera.C, int(mf["out_channels"]))
        if a.get("doppler_mask") is not None and kind != "radar":
            raise ModelConfigError("model.args.doppler_mask: needs pillar_modality: radar")
        self.doppler = build_doppler_mask(a.get("doppler_mask"), self.grid_size)
        if a.get("attention") is not None and self.doppler is None:
            raise ModelConfigError("model.args.attention: needs model.args.doppler_mask")
        self.pipeline = CollaborativeBEVPipeline(
            self.modality_fusion.out_channels, a["base_bev_backbone"], a.get("shrink_header"), a["fusion_args"],
            a.get("attention"), "backbone", int(a["anchor_number"]), self.voxel_size, self.lidar_range)

    def forward(self, batch: dict) -> dict:
        """Reads ``processed_lidar`` (LC) or ``processed_radar`` (RC/RCA), ``image_inputs`` (imgs
        (N, Ncam, 3, Hi, Wi), intrins, extrinsics optical -> LiDAR, depth_map (N, Ncam, 1, Hi, Wi) m),
        ``record_len`` (B,), ``pairwise_t_matrix`` (B, L, L, 4, 4).
        Writes ``psm`` (B, A, H, W), ``rm`` (B, 7A, H, W), ``psm_single``/``rm_single`` (N, ...),
        ``comm_rate`` 0-dim in [0, 1], ``depth_prob`` (N*Ncam, D, fH, fW) guided depth distribution, and
        for radar ``doppler_mask`` (B, 1, ny, nx) of the ego; ego LiDAR frame.
        Deferred point inputs (``preprocess.args.voxelize_on: device``) are voxelised here first, on the batch's device.
        """
        voxelize_batch_inputs(batch)  # no-op for voxel inputs
        record_len = as_lengths(batch["record_len"])  # a list (collate) or a tensor, read once
        n_cav = sum(record_len)
        P = self.pillar(batch, n_cav)
        if "image_inputs" not in batch:
            raise KeyError("batch: missing 'image_inputs' (BM2CP needs modality.camera: true)")
        cam = self.camera(batch["image_inputs"])
        S = self.modality_fusion(P, cam["camera_bev"])
        M = None
        if self.doppler is not None:
            r = batch["processed_radar"]
            M = self.doppler(r["voxel_features"], r["voxel_num_points"], r["voxel_coords"], n_cav,
                             r.get("voxel_dynamic"))
        out = self.pipeline(S, M, record_len, batch["pairwise_t_matrix"])
        out["depth_prob"] = cam["depth_prob"]
        if M is not None:
            out["doppler_mask"] = torch.stack([m[0] for m in regroup(M, record_len)], 0)
        return out
