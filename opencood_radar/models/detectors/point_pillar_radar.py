"""Single-vehicle PointPillars family for MAN TruckScenes (paper §4.9, Table "truckscenes").

Variants by YAML (``hypes_yaml/truckscenes/pp_*.yaml``):

=====================  ==================================================================
PP-L                   LiDAR pillars only (``modality.radar: false``)
PP-LR                  + radar pillars (RadarPillarVFE without velocity MLP), BEV concatenated
PP-LR+A                + Doppler mask, pre-fusion gate, channel gate, mask spatial attention
PP-LR+A+Vel            + velocity MLP of Eq. (5) in the radar VFE
PP-LR+A+Vel+Temp       + radar history frames (dataset ``radar.history_frames``) and time-lag channel
=====================  ==================================================================

Composition: ``[PillarVFE -> scatter] (+) [RadarPillarVFE -> scatter]`` -> concat ->
PreFusionGate(mask) -> BaseBEVBackbone -> ChannelGate -> MaskSpatialAttention(mask) -> AnchorHead.
"""
from __future__ import annotations

from typing import Optional

import torch
from torch import nn

from ...registry import MODELS
from ..bev import BaseBEVBackbone, PointPillarScatter
from ..doppler import ChannelGate, DopplerMask, MaskSpatialAttention, PreFusionGate
from ..heads import AnchorHead
from ..vfe import PillarVFE, RadarPillarVFE
from opencood_radar.errors import ModelConfigError
from ..vfe.args import as_float_list, as_int_list, check_keys
from opencood_radar.data.schema import radar_feature_dim

LIDAR_NUM_POINT_FEATURES = 4  # [x, y, z, intensity] (docs/design.md)

MODEL_KEYS = (
    "voxel_size", "lidar_range", "anchor_number", "box_code_size", "modality", "pillar_vfe",
    "radar_pillar_vfe", "point_pillar_scatter", "doppler_mask", "attention", "base_bev_backbone",
)
ATTENTION_KEYS = ("pre_fusion", "channel", "spatial")


def grid_from_range(lidar_range, voxel_size) -> list:
    """``(nx, ny, nz) = round((range[3:6] - range[0:3]) / voxel_size)`` (docs/design.md)."""
    return [int(round((lidar_range[i + 3] - lidar_range[i]) / voxel_size[i])) for i in range(3)]


@MODELS.register()
class PointPillarRadar(nn.Module):
    """PointPillars with optional radar pillars and Doppler-guided attention (one vehicle).

    ``args`` = ``hypes['model']['args']`` with keys :data:`MODEL_KEYS`:
    ``voxel_size`` (3,) m, ``lidar_range`` (6,) m, ``anchor_number`` A, ``box_code_size`` (7),
    ``modality {lidar, radar, camera}`` (camera must be false), ``pillar_vfe`` (LiDAR, OpenCOOD keys;
    null without LiDAR), ``radar_pillar_vfe`` (null without radar), ``point_pillar_scatter
    {num_features, grid_size}`` (LiDAR scatter; grid_size optional, checked against the range),
    ``doppler_mask`` (null or DopplerMask keys; needs radar), ``attention`` (null or
    ``{pre_fusion: {init_gamma}, channel: {reduction, init_gamma}, spatial: {kernel_size, norm,
    init_gamma}}``; needs ``doppler_mask``), ``base_bev_backbone`` (OpenCOOD keys).
    """

    def __init__(self, args: dict):
        super().__init__()
        a = check_keys(args, "model.args", MODEL_KEYS,
                       ("voxel_size", "lidar_range", "anchor_number", "modality", "base_bev_backbone"))
        self.voxel_size = as_float_list(a["voxel_size"], "model.args.voxel_size", 3)
        self.lidar_range = as_float_list(a["lidar_range"], "model.args.lidar_range", 6)
        grid = grid_from_range(self.lidar_range, self.voxel_size)
        mod = check_keys(a["modality"], "model.args.modality", ("lidar", "radar", "camera"), ("lidar", "radar"))
        if mod.get("camera", False):
            raise ModelConfigError("model.args.modality.camera: PointPillarRadar has no camera branch; expected false")
        self.use_lidar, self.use_radar = bool(mod["lidar"]), bool(mod["radar"])
        if not (self.use_lidar or self.use_radar):
            raise ModelConfigError("model.args.modality: expected lidar and/or radar true, got both false")

        bev_channels = 0
        self.lidar_vfe = self.lidar_scatter = None
        if self.use_lidar:
            if a.get("pillar_vfe") is None:
                raise ModelConfigError("model.args.pillar_vfe: required when modality.lidar is true")
            self.lidar_vfe = PillarVFE.from_config(a["pillar_vfe"], LIDAR_NUM_POINT_FEATURES, self.voxel_size, self.lidar_range)
        elif a.get("pillar_vfe") is not None:
            raise ModelConfigError("model.args.pillar_vfe: given but modality.lidar is false; set it to null")
        sc = check_keys(a.get("point_pillar_scatter") or {}, "model.args.point_pillar_scatter", ("num_features", "grid_size"))
        if "grid_size" in sc and as_int_list(sc["grid_size"], "model.args.point_pillar_scatter.grid_size", 3) != grid:
            raise ModelConfigError(
                f"model.args.point_pillar_scatter.grid_size: {list(sc['grid_size'])} disagrees with lidar_range / "
                f"voxel_size, which give {grid}"
            )
        self.grid_size = grid
        if self.use_lidar:
            nf = int(sc.get("num_features", self.lidar_vfe.out_channels))
            if nf != self.lidar_vfe.out_channels:
                raise ModelConfigError(
                    f"model.args.point_pillar_scatter.num_features: {nf} != pillar_vfe output {self.lidar_vfe.out_channels}"
                )
            self.lidar_scatter = PointPillarScatter(nf, grid)
            bev_channels += self.lidar_scatter.out_channels

        self.radar_vfe = self.radar_scatter = None
        if self.use_radar:
            if a.get("radar_pillar_vfe") is None:
                raise ModelConfigError("model.args.radar_pillar_vfe: required when modality.radar is true")
            self.radar_vfe = RadarPillarVFE.from_config(a["radar_pillar_vfe"], radar_feature_dim(), self.voxel_size, self.lidar_range)
            self.radar_scatter = PointPillarScatter(self.radar_vfe.out_channels, grid)
            bev_channels += self.radar_scatter.out_channels
        elif a.get("radar_pillar_vfe") is not None:
            raise ModelConfigError("model.args.radar_pillar_vfe: given but modality.radar is false; set it to null")

        self.doppler_mask: Optional[DopplerMask] = None
        if a.get("doppler_mask") is not None:
            if not self.use_radar:
                raise ModelConfigError("model.args.doppler_mask: needs modality.radar true (or set it to null)")
            self.doppler_mask = DopplerMask.from_config(a["doppler_mask"], grid)

        self.backbone = BaseBEVBackbone.from_config(a["base_bev_backbone"], bev_channels)
        c = self.backbone.out_channels

        self.pre_fusion_gate = self.channel_gate = self.spatial_attention = None
        if a.get("attention") is not None:
            if self.doppler_mask is None:
                raise ModelConfigError("model.args.attention: needs model.args.doppler_mask (the gates read the mask)")
            att = check_keys(a["attention"], "model.args.attention", ATTENTION_KEYS)
            pre = check_keys(att.get("pre_fusion"), "model.args.attention.pre_fusion", ("init_gamma",))
            ch = check_keys(att.get("channel"), "model.args.attention.channel", ("reduction", "init_gamma"))
            sp = check_keys(att.get("spatial"), "model.args.attention.spatial", ("kernel_size", "norm", "init_gamma"))
            self.pre_fusion_gate = PreFusionGate(**pre)
            self.channel_gate = ChannelGate(c, **ch)
            self.spatial_attention = MaskSpatialAttention(**sp)

        self.head = AnchorHead(c, int(a["anchor_number"]), int(a.get("box_code_size", 7)))
        self.bev_channels = bev_channels
        self.out_channels = c

    @staticmethod
    def _voxels(batch: dict, key: str):
        if key not in batch:
            raise KeyError(f"PointPillarRadar: batch has no {key!r} (keys: {sorted(batch)}); check the hypes modality")
        d = batch[key]
        for k in ("voxel_features", "voxel_coords", "voxel_num_points"):
            if k not in d:
                raise KeyError(f"PointPillarRadar: batch[{key!r}] has no {k!r}")
        return d["voxel_features"], d["voxel_num_points"], d["voxel_coords"]

    def forward(self, batch_ego: dict) -> dict:
        """Reads ``batch_ego`` (docs/design.md): ``record_len`` (B,) all ones (single vehicle);
        ``processed_lidar`` {voxel_features (M, P, 4), voxel_coords (M, 4) [b, z, y, x],
        voxel_num_points (M,)} when LiDAR; ``processed_radar`` (same, features (M, P, 8)) when radar.
        Writes {``psm`` (B, A, H, W), ``rm`` (B, 7A, H, W), ``comm_rate`` 0-dim (0: not cooperative),
        ``doppler_mask`` (B, 1, ny, nx) when a Doppler mask is configured}; H, W = grid / backbone stride.
        """
        record_len = batch_ego["record_len"]
        if bool((record_len != 1).any()):
            raise ValueError(f"PointPillarRadar is single-vehicle: record_len must be all ones, got {record_len.tolist()}")
        B = int(record_len.shape[0])
        branches = []  # (pillar features, coords, scatter) per modality, LiDAR first
        mask = None
        if self.use_lidar:
            f, n, c = self._voxels(batch_ego, "processed_lidar")
            branches.append((self.lidar_vfe(f, n, c), c, self.lidar_scatter))
        if self.use_radar:
            f, n, c = self._voxels(batch_ego, "processed_radar")
            branches.append((self.radar_vfe(f, n, c), c, self.radar_scatter))
            if self.doppler_mask is not None:
                mask = self.doppler_mask(f, n, c, B)
        bevs = []
        for pillars, coords, scatter in branches:
            if self.pre_fusion_gate is not None:
                # Eq. (6) on the combined BEV S, applied per pillar (identical: S is zero off the pillars)
                pillars = self.pre_fusion_gate.forward_pillars(pillars, coords, mask)
            bevs.append(scatter(pillars, coords, B))
        S = torch.cat(bevs, dim=1) if len(bevs) > 1 else bevs[0]
        F_ = self.backbone(S)
        if self.channel_gate is not None:
            F_ = self.channel_gate(F_)
            F_ = self.spatial_attention(F_, DopplerMask.resample(mask, F_.shape[-2:]))
        psm, rm = self.head(F_)
        out = {"psm": psm, "rm": rm, "comm_rate": psm.new_zeros(())}
        if mask is not None:
            out["doppler_mask"] = mask
        return out
