"""AttFuse w/MDD (LiDAR + 4D radar): the V2X-R baseline (Huang et al., "V2X-R"), with our radar branch.

Per agent: LiDAR pillars -> PillarVFE -> scatter (BEV map L); radar pillars -> RadarPillarVFE -> scatter (BEV map R).
MDD (:class:`~opencood_radar.models.mdd.CondDiffDenoise`) carries L through the diffusion chain conditioned on R and
returns the denoised map L^, kept only where L is non-zero (``L^ * (L != 0)``, element-wise as in V2X-R).
``cat([L^, R])`` -> AttFuse's backbone (per-level attention over the agents of a sample, ego row kept) -> anchor head.
In training the clean-weather LiDAR of the same agents (``batch['processed_de_lidar']``) goes through the same
LiDAR VFE and scatter without gradient; its map is the target ``gt_feature`` of the feature loss.
"""
from __future__ import annotations

import math

import torch
import torch.nn as nn

from ...registry import MODELS
from ..bev.att_bev_backbone import AttBEVBackbone
from ..fusion.collaborative_pipeline import (PillarBranch, grid_size_from_range, mask_pillars_by_agent,
                                             modality_availability, scatter_pillars_into)
from ..fusion.fusers import as_lengths
from ..fusion.warping import is_identity
from ..heads import AnchorHead
from ..mdd import CondDiffDenoise
from opencood_radar.ops.device_voxelize import voxelize_batch_inputs
from opencood_radar.errors import DataError
from opencood_radar.config.model_args import check_args

ATTFUSE_MDD_KEYS = ["voxel_size", "lidar_range", "anchor_number", "max_cav", "lidar_pillar", "radar_pillar",
                    "mdd_block", "base_bev_backbone"]
WHERE = "model.args (point_pillar_attfuse_mdd_radar)"
CLEAN_LIDAR_KEY = "processed_de_lidar"


@MODELS.register()
class PointPillarAttfuseMddRadar(nn.Module):
    """``model.args``: ``voxel_size``, ``lidar_range``, ``anchor_number``, ``max_cav`` (optional), ``lidar_pillar``
    and ``radar_pillar`` (:class:`PillarBranch` sections), ``mdd_block`` (:meth:`CondDiffDenoise.from_config`),
    ``base_bev_backbone`` (:meth:`AttBEVBackbone.from_config`)."""

    def __init__(self, args: dict):
        super().__init__()
        a = check_args(args, WHERE, ATTFUSE_MDD_KEYS, [k for k in ATTFUSE_MDD_KEYS if k != "max_cav"])
        self.voxel_size, self.lidar_range = a["voxel_size"], a["lidar_range"]
        self.grid_size = grid_size_from_range(self.voxel_size, self.lidar_range, "model.args")
        self.max_cav = int(a.get("max_cav", 5))
        self.lidar = PillarBranch(a["lidar_pillar"], "lidar", self.voxel_size, self.lidar_range, "model.args.lidar_pillar")
        self.radar = PillarBranch(a["radar_pillar"], "radar", self.voxel_size, self.lidar_range, "model.args.radar_pillar")
        self.mdd = CondDiffDenoise.from_config(a["mdd_block"], self.lidar.out_channels, self.radar.out_channels)
        self.backbone = AttBEVBackbone.from_config(a["base_bev_backbone"], self.lidar.out_channels + self.radar.out_channels)
        self.head = AnchorHead(self.backbone.out_channels, int(a["anchor_number"]))
        m = 1
        for s in self.backbone.layer_strides:
            m *= int(s)
        # the maps are zero-padded (empty space) to what the backbone strides and the UNet's downsampling need,
        # e.g. the paper's 700 x 200 grid to 704 x 200; outputs are cropped back
        self.pad_multiple = math.lcm(m, self.mdd.size_multiple)

    def _canvas(self, branch: PillarBranch, feats: torch.Tensor, coords: torch.Tensor, n_cav: int, hw) -> torch.Tensor:
        c = feats.new_zeros((n_cav, branch.out_channels) + tuple(hw))
        return scatter_pillars_into(c, feats, coords, 0, self.grid_size[2])

    def forward(self, batch: dict) -> dict:
        """Reads ``processed_lidar``, ``processed_radar`` (voxel coords [cav_idx, z, y, x] over the N =
        sum(record_len) agents, already in the ego frame: ``proj_first``), ``record_len`` (B,),
        ``pairwise_t_matrix`` (B, L, L, 4, 4) if present (must be identity: AttFuse does not warp), in training
        ``processed_de_lidar`` (the clean-weather LiDAR, same layout as ``processed_lidar``); optional
        ``modality_available`` {lidar, radar: (N,) bool}.
        Writes ``psm`` (B, A, H, W) logits, ``rm`` (B, 7A, H, W), ``pred_feature`` (N, C_L, ny, nx) the masked
        denoised LiDAR map and, in training, ``gt_feature`` (N, C_L, ny, nx) the clean LiDAR map (no gradient).
        """
        voxelize_batch_inputs(batch)  # no-op for voxel inputs
        record_len = as_lengths(batch["record_len"])
        n_cav = sum(record_len)
        pw = batch.get("pairwise_t_matrix")
        if pw is not None and not is_identity(pw, atol=1e-4):
            raise DataError("batch['pairwise_t_matrix'] is not the identity: AttFuse w/MDD fuses the agents' maps "
                            "without warping and needs the points projected to the ego first "
                            "(fusion.args.proj_first: true)")
        nx, ny, _ = self.grid_size
        hw = (ny + (-ny) % self.pad_multiple, nx + (-nx) % self.pad_multiple)
        maps = {}
        for kind, branch in (("lidar", self.lidar), ("radar", self.radar)):
            f, c = branch.pillars(batch)
            f = mask_pillars_by_agent(f, c, modality_availability(batch, kind, n_cav))
            maps[kind] = self._canvas(branch, f, c, n_cav, hw)
        L, R = maps["lidar"], maps["radar"]
        out = {}
        if self.training:
            clean = batch.get(CLEAN_LIDAR_KEY)
            if clean is None:
                raise DataError(f"batch: training AttFuse w/MDD needs {CLEAN_LIDAR_KEY!r} (the clean-weather LiDAR of "
                                "the same agents and frame, the target of the denoiser; the dataset provides it when "
                                "the reference LiDAR is configured, docs/models.md 'AttFuse w/MDD'); "
                                f"have {sorted(batch)}")
            with torch.no_grad():
                fc = self.lidar.vfe(clean["voxel_features"], clean["voxel_num_points"], clean["voxel_coords"])
                gt = self._canvas(self.lidar, fc, clean["voxel_coords"], n_cav, hw)
            out["gt_feature"] = gt[..., :ny, :nx]
        den = self.mdd(L, R) * (L != 0)
        out["pred_feature"] = den[..., :ny, :nx]
        fused = self.backbone(torch.cat([den, R], dim=1), record_len)
        psm, rm = self.head(fused)
        s = self.backbone.stride
        h, w = int(ny // s), int(nx // s)
        out["psm"], out["rm"] = psm[..., :h, :w], rm[..., :h, :w]
        return out
