"""SlimComm (LiDAR + 4D radar): Doppler-guided sparse queries and multi-scale gated deformable attention
(Yazgan et al., "SlimComm: Doppler-Guided Sparse Queries for Bandwidth-Efficient Cooperative 3-D Perception",
ICCV 2025), a LiDAR-radar baseline of Table 4 and of the pose-error / latency figure.

Per agent (in its own LiDAR frame): LiDAR and radar pillars -> one BEV canvas -> BEV backbone levels ->
single-agent anchor head (its confidence ranks the queries). The motion-centric dynamic map comes from the
radar's Doppler (:func:`~opencood_radar.models.slimcomm.dynamic_map`). Each collaborator selects reference
queries on dynamic or confident cells of the first backbone level's grid and exploratory queries by a two-stage
offset, and sends only those queries (position + feature). The ego moves them into its frame, builds a sparse
multi-scale view of every collaborator, and fuses it into each of its own backbone levels by gated deformable
attention; deblocks -> the same anchor head -> ``psm``, ``rm``. docs/models.md, "SlimComm".
"""
from __future__ import annotations

import torch
import torch.nn as nn

from ...registry import MODELS
from ..bev.build_bev_backbone import build_bev_backbone
from ..doppler import DopplerMask
from ..fusion.collaborative_pipeline import (grid_size_from_range, pillar_branches, mask_pillars_by_agent,
                                             modality_availability, scatter_pillars_into)
from ..fusion.communication import confidence_map
from ..fusion.fusers import as_lengths
from ..fusion.where2comm_fusion import resize_mask
from ..heads import AnchorHead
from ..slimcomm import (ExploratoryQueryHead, GatedDeformableFusion, SparseMessage, bilinear_gather,
                        cells_to_metres, dynamic_map, message_volume, metres_to_cells, pair_tables, query_config,
                        receive_queries, reference_score, select_reference_queries, transform_positions)
from opencood_radar.ops.device_voxelize import voxelize_batch_inputs
from opencood_radar.errors import ModelConfigError
from opencood_radar.config.model_args import as_float_list, check_args

SLIMCOMM_KEYS = ["voxel_size", "lidar_range", "anchor_number", "max_cav", "lidar_pillar", "radar_pillar",
                 "doppler_mask", "base_bev_backbone", "queries", "fusion"]
SLIMCOMM_REQUIRED = ["voxel_size", "lidar_range", "anchor_number", "radar_pillar", "doppler_mask",
                     "base_bev_backbone", "queries", "fusion"]
FUSION_KEYS = ["embed_dims", "num_heads", "num_points", "bytes_per_value"]
WHERE = "model.args (point_pillar_slimcomm_radar)"


@MODELS.register()
class PointPillarSlimcommRadar(nn.Module):
    """``model.args``: ``voxel_size``, ``lidar_range``, ``anchor_number``, ``max_cav`` (optional),
    ``lidar_pillar`` (optional: without it a radar-only SlimComm) and ``radar_pillar`` (:class:`PillarBranch`
    sections), ``doppler_mask`` (the dynamic map, :class:`DopplerMask` keys), ``base_bev_backbone``
    (:func:`build_bev_backbone`, deblocks for every level), ``queries`` (:func:`query_config`),
    ``fusion`` ``{embed_dims, num_heads, num_points, bytes_per_value}``."""

    def __init__(self, args: dict):
        super().__init__()
        a = check_args(args, WHERE, SLIMCOMM_KEYS, SLIMCOMM_REQUIRED)
        self.voxel_size, self.lidar_range = a["voxel_size"], a["lidar_range"]
        self.grid_size = grid_size_from_range(self.voxel_size, self.lidar_range, "model.args")
        self.max_cav = int(a.get("max_cav", 5))
        branches = pillar_branches(a, self.voxel_size, self.lidar_range)
        if "radar" not in branches:
            raise ModelConfigError("model.args.radar_pillar: SlimComm's dynamic map needs the radar branch, got null")
        self.branches = branches
        self.doppler = DopplerMask.from_config(a["doppler_mask"], self.grid_size)
        bev_channels = sum(b.out_channels for b in branches.values())
        self.backbone = build_bev_backbone(a["base_bev_backbone"], bev_channels)
        if len(self.backbone.deblocks) < self.backbone.num_levels:
            raise ModelConfigError("model.args.base_bev_backbone.upsample_strides: SlimComm fuses every level, "
                                   "give one deblock per level (upsample_strides / num_upsample_filter)")
        self.head = AnchorHead(self.backbone.out_channels, int(a["anchor_number"]))
        self.query_cfg = q = query_config(a["queries"])
        self.message_channels = c0 = self.backbone.level_channels[0]
        self.explore = (ExploratoryQueryHead(c0, q["num_exploratory"], q["stage1_range"], q["stage2_range"],
                                             q["hidden_dim"]) if q["num_exploratory"] > 0 else None)
        f = check_args(a["fusion"], "model.args.fusion", FUSION_KEYS, ["embed_dims", "num_heads", "num_points"])
        bpv = f.get("bytes_per_value", 4)
        if not isinstance(bpv, int) or isinstance(bpv, bool) or bpv < 1:
            raise ModelConfigError(f"model.args.fusion.bytes_per_value: expected a positive integer (4 = fp32), got {bpv!r}")
        self.bytes_per_value = bpv
        self.fusion = GatedDeformableFusion(self.backbone.level_channels, c0, f["embed_dims"], f["num_heads"],
                                            f["num_points"], "model.args.fusion")
        self.pad_multiple = 1
        for s in self.backbone.layer_strides:
            self.pad_multiple *= int(s)
        self.query_stride = int(self.backbone.layer_strides[0])
        vs = as_float_list(self.voxel_size, "model.args.voxel_size", 3)
        r = as_float_list(self.lidar_range, "model.args.lidar_range", 6)
        self.query_cell = (vs[0] * self.query_stride, vs[1] * self.query_stride)  # metres of a query-grid cell
        self.bev_origin = (r[0], r[1])
        self.message_modality = "+".join(branches.keys())

    # -- the three stages of a forward ----------------------------------------------------------------------
    def encode(self, batch: dict) -> dict:
        """Per agent: pillars -> BEV -> backbone levels -> single-agent head, confidence and dynamic map on the
        query grid (the first backbone level). Returns a state dict (tensors of all N agents, own frames)."""
        voxelize_batch_inputs(batch)  # no-op for voxel inputs
        lens = as_lengths(batch["record_len"])  # a list from the collate: no device read
        n = sum(lens)
        nx, ny, nz = self.grid_size
        ph, pw = ny + (-ny) % self.pad_multiple, nx + (-nx) % self.pad_multiple
        avail = {kind: modality_availability(batch, kind, n) for kind in self.branches}
        S, off = None, 0
        for kind, branch in self.branches.items():
            f, c = branch.pillars(batch)
            f = mask_pillars_by_agent(f, c, avail[kind])
            if S is None:
                S = f.new_zeros((n, _bev_channels(self.branches), ph, pw))
            scatter_pillars_into(S, f, c, off, nz)
            off += branch.out_channels // nz
        levels = self.backbone.forward_levels(S)
        psm_single, rm_single = self.head(self.backbone.upsample_and_concat(levels))
        F0 = levels[0]
        H0, W0 = F0.shape[-2:]
        h0, w0 = ny // self.query_stride, nx // self.query_stride
        conf = confidence_map(psm_single.detach())
        conf = resize_mask(conf, (H0, W0))
        D = dynamic_map(self.doppler, batch["processed_radar"], n, (h0, w0), (H0, W0))
        if avail.get("radar") is not None:
            D = D * avail["radar"].to(D.device, D.dtype).view(-1, 1, 1, 1)
        s = self.backbone.stride
        return {"lens": lens, "levels": levels, "F0": F0, "confidence": conf, "dynamic": D, "query_hw": (h0, w0),
                "psm_single": psm_single, "rm_single": rm_single, "out_hw": (int(ny // s), int(nx // s))}

    def make_message(self, state: dict) -> SparseMessage:
        """Every agent's queries (the ego's are built and never sent): reference queries (top ``num_reference``
        candidates of :func:`reference_score`), then ``num_exploratory`` children each by the two-stage offset;
        each carries the query-grid feature at its position (exact at a cell, bilinear between cells)."""
        q = self.query_cfg
        F0, hw = state["F0"], state["query_hw"]
        score = reference_score(state["confidence"], state["dynamic"], q["conf_thre"], q["dyn_thre"])
        pos, valid, _ = select_reference_queries(score, q["num_reference"], hw)
        feats = bilinear_gather(F0, pos)
        if self.explore is not None:
            pos_e = self.explore(F0, pos, feats, hw)
            pos = torch.cat([pos, pos_e], 1)
            feats = torch.cat([feats, bilinear_gather(F0, pos_e)], 1)
            valid = torch.cat([valid, valid.repeat_interleave(self.explore.E, dim=1)], 1)
        return SparseMessage(cells_to_metres(pos, self.bev_origin, self.query_cell), feats, valid)

    def fuse(self, state: dict, msg: SparseMessage, pairwise_t_matrix: torch.Tensor) -> dict:
        """The ego's side: receive each collaborator's queries (sender -> ego with ``pairwise_t_matrix[b, j, 0]``),
        gated deformable attention on every backbone level, deblocks, head."""
        lens, levels = state["lens"], state["levels"]
        F0 = state["F0"]
        dev = F0.device
        collab, ego, sample, slot = pair_tables(lens)
        H0, W0 = F0.shape[-2:]
        if collab:
            ci = torch.as_tensor(collab, dtype=torch.long, device=dev)
            T = pairwise_t_matrix[torch.as_tensor(sample, device=pairwise_t_matrix.device),
                                  torch.as_tensor(slot, device=pairwise_t_matrix.device), 0].to(dev)
            xy = transform_positions(msg.positions.index_select(0, ci), T)
            cells = metres_to_cells(xy, self.bev_origin, self.query_cell)
            recv, occ = receive_queries(msg.features.index_select(0, ci), cells, msg.valid.index_select(0, ci),
                                        (H0, W0), state["query_hw"])
        else:
            recv, occ = F0.new_zeros((0, F0.shape[1], H0, W0)), F0.new_zeros((0, 1, H0, W0))
        starts = torch.as_tensor([sum(lens[:b]) for b in range(len(lens))], dtype=torch.long, device=dev)
        ego_levels = [lv.index_select(0, starts) for lv in levels]
        pair_sample = torch.as_tensor(sample, dtype=torch.long, device=dev)
        fused = self.backbone.upsample_and_concat(self.fusion(ego_levels, recv, occ, pair_sample))
        psm, rm = self.head(fused)
        return {"psm": psm, "rm": rm, "received": recv, "received_occupancy": occ}

    def forward(self, batch: dict) -> dict:
        """Reads ``processed_lidar`` (if the model has the LiDAR branch) and ``processed_radar`` (voxel coords
        [cav_idx, z, y, x] over the N = sum(record_len) agents, each in its own LiDAR frame unless proj_first),
        ``record_len`` (B,) list or tensor, ``pairwise_t_matrix`` (B, L, L, 4, 4) metric, [b, i, j] = i -> j;
        optional ``modality_available`` {lidar, radar: (N,) bool}. Deferred point inputs (``voxelize_on: device``)
        are voxelised first.
        Writes ``psm`` (B, A, H, W) logits, ``rm`` (B, 7A, H, W), ``psm_single`` / ``rm_single`` (N, ...),
        ``comm_rate`` 0-dim (sent queries / non-ego query-grid cells), ``comm_volume`` (docs/models.md),
        ``dynamic_map`` (B, 1, h0, w0) the egos' dynamic maps on the query grid, ``query_positions`` (N, K, 2)
        metres in each sender's frame and ``query_valid`` (N, K) bool (the ego rows are not sent).
        """
        state = self.encode(batch)
        msg = self.make_message(state)
        res = self.fuse(state, msg, batch["pairwise_t_matrix"])
        lens = state["lens"]
        h, w = state["out_hw"]
        h0, w0 = state["query_hw"]
        vol = message_volume(msg.valid, self.message_channels, self.bytes_per_value, lens)
        vol["modality"] = self.message_modality
        n_collab = sum(max(k - 1, 0) for k in lens)
        sent = vol["sent_queries"].sum()
        rate = sent / float(n_collab * h0 * w0) if n_collab else sent.new_zeros(())
        starts = torch.as_tensor([sum(lens[:b]) for b in range(len(lens))], dtype=torch.long,
                                 device=state["dynamic"].device)
        return {"psm": res["psm"][..., :h, :w], "rm": res["rm"][..., :h, :w],
                "psm_single": state["psm_single"][..., :h, :w], "rm_single": state["rm_single"][..., :h, :w],
                "comm_rate": rate.detach(), "comm_volume": vol,
                "dynamic_map": state["dynamic"].index_select(0, starts)[..., :h0, :w0],
                "query_positions": msg.positions.detach(), "query_valid": msg.valid}


def _bev_channels(branches: nn.ModuleDict) -> int:
    return sum(b.out_channels for b in branches.values())
