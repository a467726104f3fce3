"""BM2CP (Zhao et al., CoRL 2023) with 4D radar: LC (LiDAR-camera), RC (radar-camera), RCA (RC + Doppler attention).

Module by module as the published model (docs/models.md, "BM2CP", has the table):

1. point-cloud branch: PillarVFE (LiDAR) or the velocity-conditioned RadarPillarVFE (radar) -> scatter into
   the (C, Z, Y, X) voxel grid (``pillar_modality: lidar | radar | both``; ``both`` merges the two maps with a
   bias-free 1x1x1 convolution so empty voxels stay empty);
2. camera branch: ResNet image encoder with BM2CP's up-sampling neck, depth head and image head
   (:class:`~opencood_radar.models.bm2cp.ImgCamEncode`), point-cloud-guided depth (where a projected LiDAR /
   radar point falls in a feature cell its depth bin replaces the predicted distribution), optional depth
   supervision (``img_params.depth_supervision``; the loss ``point_pillar_depth_loss`` adds it), lift-splat
   voxel pooling into the same voxel grid;
3. voxel-level modality fusion with modality masks and camera-to-point-cloud cross-attention, which also
   gives the adaptive communication threshold map (:class:`~opencood_radar.models.bm2cp.MultiModalFusion`);
4. ResNet BEV backbone -> shrink header -> single-agent head; communication where the confidence exceeds
   the threshold map; warping to the ego and per-level attention fusion over agents; head
   (:class:`~opencood_radar.models.bm2cp.Bm2cpCollaboration`).

Radar (paper §3.5 "BM2CP (radar-camera)"): the LiDAR branch is replaced by the radar branch (pillars and
depth guidance); with ``attention`` (RCA) the pre-fusion gate acts on the fused radar-camera BEV, the channel
gate inside the backbone and the mask-guided spatial attention before the heads.
"""
from __future__ import annotations

import torch
import torch.nn as nn

from ...registry import MODELS
from ..bm2cp import Bm2cpCollaboration, ImgCamEncode, MultiModalFusion
from ..bm2cp.modality_fusion import pointwise_conv3d
from ..camera import LiftSplat
from ..camera.lift_splat import check_voxel_grid
from ..fusion.collaborative_pipeline import PillarBranch, build_doppler_mask, grid_size_from_range
from ..fusion.communication import regroup
from ..fusion.fusers import as_lengths
from opencood_radar.ops.device_voxelize import voxelize_batch_inputs
from opencood_radar.errors import ModelConfigError
from opencood_radar.config.model_args import as_float_list, check_args

BM2CP_KEYS = [
    "voxel_size", "lidar_range", "anchor_number", "max_cav", "pillar_modality", "pc_params", "radar_pc_params",
    "img_params", "modality_fusion", "collaborative_fusion", "doppler_mask", "attention",
]
IMG_KEYS = ["grid_conf", "data_aug_conf", "img_downsample", "bev_dim", "image_encoder", "depth_supervision",
            "lift_splat"]
MODALITY_FUSION_KEYS = ["bev_backbone", "shrink_header", "img_mask_threshold", "mask_grad", "learned_threshold"]
PILLAR_MODALITIES = ("lidar", "radar", "both")
WHERE = "model.args (point_pillar_bm2cp_radar)"


@MODELS.register()
class PointPillarBm2cpRadar(nn.Module):
    """``model.args``: ``voxel_size``, ``lidar_range``, ``anchor_number``, ``max_cav``, ``pillar_modality``,
    ``pc_params {pillar_vfe, point_pillar_scatter}`` (LiDAR for lidar / both, radar for radar),
    ``radar_pc_params`` (the radar branch of ``both``), ``img_params {grid_conf, img_downsample, bev_dim,
    image_encoder {name, pretrained, base_channels, chain_channels, freeze_bn}, depth_supervision,
    lift_splat {depth_samples, pixel_samples, index, depth_guidance} (released rules by default:
    :mod:`~opencood_radar.models.camera.lift_splat`),
    data_aug_conf (accepted for OpenCOOD compatibility, unused: the dataset resizes to camera.final_dim)}``,
    ``modality_fusion {bev_backbone, shrink_header, img_mask_threshold, mask_grad, learned_threshold}``, ``collaborative_fusion``,
    ``doppler_mask`` and ``attention`` (RCA)."""

    #: bumped when the model's numerics change at the same hypes (cached `reproduce` trainings of an older
    #: revision are then retrained; :func:`opencood_radar.registry.model_code_revision`). 2: the lift-splat
    #: follows the released BM2CP code by default (``img_params.lift_splat``, 0.2.0)
    CODE_REVISION = 2

    def __init__(self, args: dict):
        super().__init__()
        a = check_args(args, WHERE, BM2CP_KEYS, ["voxel_size", "lidar_range", "anchor_number", "pillar_modality",
                                                  "pc_params", "img_params", "modality_fusion", "collaborative_fusion"])
        self.voxel_size, self.lidar_range = a["voxel_size"], a["lidar_range"]
        self.grid_size = grid_size_from_range(self.voxel_size, self.lidar_range, "model.args")
        nz = self.grid_size[2]
        self.max_cav = int(a.get("max_cav", 5))
        kind = a["pillar_modality"]
        if kind not in PILLAR_MODALITIES:
            raise ModelConfigError(f"model.args.pillar_modality: expected one of {PILLAR_MODALITIES}, got {kind!r}")
        self.pillar_modality = kind
        first = "radar" if kind == "radar" else "lidar"
        self.pillar = PillarBranch(a["pc_params"], first, self.voxel_size, self.lidar_range, "model.args.pc_params")
        self.radar_pillar = None
        self.pc_merge = None
        if kind == "both":
            if a.get("radar_pc_params") is None:
                raise ModelConfigError("model.args.radar_pc_params: required for pillar_modality: both")
            self.radar_pillar = PillarBranch(a["radar_pc_params"], "radar", self.voxel_size, self.lidar_range,
                                             "model.args.radar_pc_params")
        elif a.get("radar_pc_params") is not None:
            raise ModelConfigError("model.args.radar_pc_params: only for pillar_modality: both; set it to null")

        ip = check_args(a["img_params"], "model.args.img_params", IMG_KEYS, ["grid_conf", "bev_dim"])
        self.bev_dim = int(ip["bev_dim"])
        pc_c = self.pillar.out_channels // nz
        if kind == "both":
            rc = self.radar_pillar.out_channels // nz
            self.pc_merge = nn.Conv3d(pc_c + rc, self.bev_dim, 1, bias=False)
        elif pc_c != self.bev_dim:
            raise ModelConfigError(f"model.args.img_params.bev_dim: {self.bev_dim} must equal "
                                   f"pc_params.point_pillar_scatter.num_features {pc_c} (voxel-level fusion)")
        gc = ip["grid_conf"]
        # x / y: the point-cloud grid; z: any height with as many slices (BM2CP's own YAML: one [-10, 10] slab)
        check_voxel_grid(gc, self.lidar_range, self.voxel_size, "model.args.img_params.grid_conf")
        ds = int(ip.get("img_downsample", 8))
        D = int(as_float_list(gc["ddiscr"], "model.args.img_params.grid_conf.ddiscr", 3)[2])
        encoder = ImgCamEncode(D, self.bev_dim, ds, ip.get("image_encoder"))
        self.camera = LiftSplat(gc, self.bev_dim, ds, encoder=encoder, voxel_output=True,
                                options=ip.get("lift_splat"), options_where="model.args.img_params.lift_splat")
        self.depth_supervision = bool(ip.get("depth_supervision", False))

        mf = check_args(a["modality_fusion"], "model.args.modality_fusion", MODALITY_FUSION_KEYS, ["bev_backbone"])
        self.modality_fusion = MultiModalFusion(self.bev_dim, nz, float(mf.get("img_mask_threshold", 0.5)),
                                                str(mf.get("mask_grad", "none")),
                                                mf.get("learned_threshold", False))
        if a.get("doppler_mask") is not None and kind == "lidar":
            raise ModelConfigError("model.args.doppler_mask: needs radar (pillar_modality: radar or both)")
        self.doppler = build_doppler_mask(a.get("doppler_mask"), self.grid_size)
        if a.get("attention") is not None and self.doppler is None:
            raise ModelConfigError("model.args.attention: needs model.args.doppler_mask")
        self.pipeline = Bm2cpCollaboration(self.modality_fusion.out_channels, mf["bev_backbone"], mf.get("shrink_header"),
                                           a["collaborative_fusion"], a.get("attention"), int(a["anchor_number"]),
                                           self.voxel_size, self.lidar_range)

    def _pc_voxels(self, batch: dict, n_cav: int) -> torch.Tensor:
        nx, ny, nz = self.grid_size
        P = self.pillar(batch, n_cav).view(n_cav, -1, nz, ny, nx)
        if self.radar_pillar is not None:
            R = self.radar_pillar(batch, n_cav).view(n_cav, -1, nz, ny, nx)
            P = pointwise_conv3d(self.pc_merge, torch.cat([P, R], 1))
        return P

    def forward(self, batch: dict) -> dict:
        """Reads ``processed_lidar`` (LC) and/or ``processed_radar`` (RC/RCA), ``image_inputs`` (imgs
        (N, Ncam, 3, Hi, Wi), intrins, extrinsics optical -> LiDAR, depth_map (N, Ncam, 1, Hi, Wi) m, 0 = none),
        ``record_len`` (B,), ``pairwise_t_matrix`` (B, L, L, 4, 4).
        Writes ``psm`` (B, A, H, W), ``rm`` (B, 7A, H, W), ``psm_single``/``rm_single`` (N, ...), ``comm_rate``
        0-dim in [0, 1], ``comm_mask`` (N, 1, H, W), ``thres_map`` (N, 1, ny, nx), ``modality_mask`` (N, 1, ny, nx)
        (1 both, 2 point cloud only, 3 camera only, 4 none), ``depth_prob`` (N*Ncam, D, fH, fW) guided depth
        distribution; with ``depth_supervision`` also ``depth_logits`` and ``depth_target`` (N*Ncam, fH, fW);
        with radar and a Doppler mask ``doppler_mask`` (B, 1, ny, nx) of the ego. Ego LiDAR frame.
        Deferred point inputs (``preprocess.args.voxelize_on: device``) are voxelised here first, on the batch's device.
        """
        voxelize_batch_inputs(batch)  # no-op for voxel inputs
        record_len = as_lengths(batch["record_len"])  # a list (collate) or a tensor, read once
        n_cav = sum(record_len)
        pc = self._pc_voxels(batch, n_cav)
        if "image_inputs" not in batch:
            raise KeyError("batch: missing 'image_inputs' (BM2CP needs modality.camera: true)")
        cam = self.camera(batch["image_inputs"])
        mm = self.modality_fusion(cam["camera_voxels"], pc, record_len)
        M = None
        if self.doppler is not None:
            r = batch["processed_radar"]
            M = self.doppler(r["voxel_features"], r["voxel_num_points"], r["voxel_coords"], n_cav,
                             r.get("voxel_dynamic"))
        out = self.pipeline(mm["fused"], mm["thres_map"], M, record_len, batch["pairwise_t_matrix"])
        out["thres_map"] = mm["thres_map"]
        out["modality_mask"] = mm["modality_mask"]
        out["depth_prob"] = cam["depth_prob"]
        if self.depth_supervision:
            if cam["depth_target"] is None:
                raise KeyError("image_inputs: missing 'depth_map' (img_params.depth_supervision: true needs it)")
            out["depth_logits"] = cam["depth_logits"]
            out["depth_target"] = cam["depth_target"]
        if M is not None:
            out["doppler_mask"] = torch.stack([m[0] for m in regroup(M, record_len)], 0)
        return out
