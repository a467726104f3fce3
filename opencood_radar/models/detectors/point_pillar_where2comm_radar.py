"""Where2comm with 4D radar: L (LiDAR only), LR (LiDAR + radar BEV), LRA (LR + Doppler-guided attention).

Paper §3.5 "Where2comm (LiDAR-radar)": radar pillar features are concatenated with the LiDAR's while a
Doppler mask is computed in parallel; the pre-fusion gate modulates the combined BEV before the
backbone and the communication, the channel gate follows the feature compression (shrink header),
and the mask-guided spatial attention acts before the spatial confidence map is generated (and, with
the same weights and the ego's mask, on the fused map before the final head). The pre-fusion gate is applied
per pillar before the scatter (the same map: the scattered BEV is zero off the pillars) and all modalities are
scattered into one preallocated, zero-padded canvas.
"""
from __future__ import annotations

import torch
import torch.nn as nn

from ...registry import MODELS
from ..fusion.collaborative_pipeline import (CollaborativeBEVPipeline, agent_modality_table, pillar_branches,
                                             build_doppler_mask, grid_size_from_range, mask_pillars_by_agent,
                                             modality_availability, scatter_pillars_into)
from ..fusion.fusers import as_lengths, ego_rows
from opencood_radar.ops.device_voxelize import voxelize_batch_inputs
from opencood_radar.errors import ModelConfigError
from opencood_radar.config.model_args import check_args

WHERE2COMM_KEYS = [
    "voxel_size", "lidar_range", "anchor_number", "max_cav", "lidar_pillar", "radar_pillar", "doppler_mask",
    "attention", "base_bev_backbone", "shrink_header", "fusion_args",
]
WHERE = "model.args (point_pillar_where2comm_radar)"


@MODELS.register()
class PointPillarWhere2commRadar(nn.Module):
    """Variant by sections of ``model.args``: ``lidar_pillar`` (L), + ``radar_pillar`` and
    ``doppler_mask`` (LR), + ``attention`` (LRA). ``radar_pillar`` alone gives a radar-only Where2comm."""

    def __init__(self, args: dict):
        super().__init__()
        a = check_args(args, WHERE, WHERE2COMM_KEYS,
                       ["voxel_size", "lidar_range", "anchor_number", "base_bev_backbone", "fusion_args"])
        self.voxel_size, self.lidar_range = a["voxel_size"], a["lidar_range"]
        self.grid_size = grid_size_from_range(self.voxel_size, self.lidar_range, "model.args")
        self.max_cav = int(a.get("max_cav", 5))
        branches = pillar_branches(a, self.voxel_size, self.lidar_range)
        if not branches:
            raise ModelConfigError(f"{WHERE}: needs lidar_pillar and/or radar_pillar")
        self.branches = branches
        if a.get("doppler_mask") is not None and "radar" not in branches:
            raise ModelConfigError("model.args.doppler_mask: needs radar_pillar (radar input)")
        self.doppler = build_doppler_mask(a.get("doppler_mask"), self.grid_size)
        if a.get("attention") is not None and self.doppler is None:
            raise ModelConfigError("model.args.attention: needs model.args.doppler_mask")
        bev_channels = sum(b.out_channels for b in branches.values())
        self.pipeline = CollaborativeBEVPipeline(
            bev_channels, a["base_bev_backbone"], a.get("shrink_header"), a["fusion_args"], a.get("attention"),
            "shrink", int(a["anchor_number"]), self.voxel_size, self.lidar_range)
        self.pipeline.fusion.message_modality = "+".join(branches.keys())
        self.pipeline.fusion.modality_names = tuple(branches.keys())

    @property
    def comm_threshold(self):
        """Where2comm's confidence threshold; set it at run time to sweep the bandwidth (no rebuild)."""
        return self.pipeline.comm_threshold

    @comm_threshold.setter
    def comm_threshold(self, value: float) -> None:
        self.pipeline.comm_threshold = value

    def forward(self, batch: dict) -> dict:
        """Reads ``processed_lidar`` / ``processed_radar`` (per the variant; voxel coords [cav_idx, z, y, x]
        over the N = sum(record_len) CAVs), ``record_len`` (B,), ``pairwise_t_matrix`` (B, L, L, 4, 4)
        i -> j metric (identity with proj_first).
        Writes ``psm`` (B, A, H, W) logits, ``rm`` (B, 7A, H, W), ``psm_single``/``rm_single`` (N, ...)
        single-agent outputs, ``comm_rate`` 0-dim in [0, 1], ``comm_volume`` (bytes per message / frame,
        log2 bytes, Mbit/s at 10 Hz: docs/models.md), with radar ``doppler_mask`` (B, 1, ny, nx) (the ego's
        mask, BEV grid) and with attention ``fused_doppler_mask`` (B, 1, H, W) -- all in the ego LiDAR frame.
        ``batch["modality_available"]`` ``{lidar: (N,) bool, radar: (N,) bool}`` (mixed fleets), if present:
        an agent without a sensor gets zero pillar features of it and an empty Doppler mask, and the (N, K)
        table (columns = the model's branches) is handed to the fuser; ``batch["agent_modality"]`` (N, K)
        bool, if present, is handed to the fuser as is.
        Deferred point inputs (``preprocess.args.voxelize_on: device``) are voxelised here first, on the batch's device.
        """
        voxelize_batch_inputs(batch)  # no-op for voxel inputs
        record_len = as_lengths(batch["record_len"])  # a list from the collate: no device read
        n_cav = sum(record_len)
        # mixed fleets: an agent without a sensor contributes zero features of it and an empty Doppler mask
        avail = {kind: modality_availability(batch, kind, n_cav) for kind in self.branches}
        pillars = []  # (features (M, C), coords) per modality
        for kind, branch in self.branches.items():
            f, c = branch.pillars(batch)
            pillars.append((mask_pillars_by_agent(f, c, avail[kind]), c))
        M = None
        if self.doppler is not None:
            r = batch["processed_radar"]
            M = self.doppler(r["voxel_features"], r["voxel_num_points"], r["voxel_coords"], n_cav,
                             r.get("voxel_dynamic"))
            if avail.get("radar") is not None:
                M = M * avail["radar"].to(M.device, M.dtype).view(-1, 1, 1, 1)
        pre = self.pipeline.attention.pre
        nx, ny, nz = self.grid_size
        if pre is not None:
            # Eq. (6) on the combined BEV S, applied per pillar (identical: S is zero off the pillars)
            pillars = [(pre.forward_pillars(f, c, M), c) for f, c in pillars]
        # one zero-padded canvas for all modalities (no torch.cat / F.pad copies of the dense map)
        ph, pw = self.pipeline.padded_hw(ny, nx)
        f0 = pillars[0][0]
        S = f0.new_zeros((n_cav, sum(b.out_channels for b in self.branches.values()), ph, pw))
        off = 0
        for (f, c), branch in zip(pillars, self.branches.values()):
            scatter_pillars_into(S, f, c, off, nz)
            off += branch.out_channels // nz
        out = self.pipeline(S, M, record_len, batch["pairwise_t_matrix"], grid_hw=(ny, nx), pre_gated=pre is not None,
                            modality=agent_modality_table(batch, tuple(self.branches), n_cav, S.device))
        if M is not None:
            out["doppler_mask"] = ego_rows(M, record_len)
        return out
