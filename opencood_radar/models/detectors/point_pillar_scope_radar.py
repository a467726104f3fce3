"""Scope (Yang et al., "Spatio-Temporal Domain Awareness for Multi-Agent Collaborative Perception", ICCV 2023),
rebuilt from the official ``point_pillar_scope.py`` (V2X-R's copy) on our parts: LiDAR (Scope-L) and, with a
``radar_pillar`` section, LiDAR + 4D radar (Scope-LR: radar pillars scattered next to the LiDAR's, as our
Where2comm-LR).

Per sample (ego + collaborators at t, the ego's K previous frames from the dataset's ``temporal`` key):

1. every agent's LiDAR at t, and the ego's LiDAR at t-1 .. t-K (projected into the ego's current frame by the
   dataset), go through the same PillarVFE -> scatter -> BEV backbone -> shrink; the single-agent head on the
   agents' maps gives ``psm_single``;
2. context-aware information aggregation (:class:`~opencood_radar.models.scope.ContextAwareTemporal`): the
   ego's current and previous maps -> the temporal map (head: ``psm_temporal``);
3. confidence-aware cross-agent collaboration (:class:`~opencood_radar.models.scope.ScopeCollaboration`):
   Where2comm-style confidence messages, warping onto the ego grid, deformable attention across the agents at
   every backbone level, deblocks, shrink -> the cross-agent map (head: ``psm_cross``);
4. importance-aware adaptive fusion (:class:`~opencood_radar.models.scope.ImportanceAwareFusion`) of the
   temporal, ego and cross-agent maps -> the shared head -> ``psm``, ``rm``.
"""
from __future__ import annotations

import torch.nn as nn

from ...registry import MODELS
from ..bev.build_bev_backbone import build_bev_backbone
from ..bev.downsample_conv import DownsampleConv
from ..fusion.collaborative_pipeline import (PillarBranch, grid_size_from_range, mask_pillars_by_agent,
                                             modality_availability, scatter_pillars_into)
from ..fusion.fusers import as_lengths, ego_rows
from ..heads import AnchorHead
from ..scope import ContextAwareTemporal, ImportanceAwareFusion, ScopeCollaboration
from opencood_radar.config.model_args import as_float_list, check_args
from opencood_radar.ops.device_voxelize import is_deferred, voxelize_batch_entry, voxelize_batch_inputs
from opencood_radar.data.fusion.temporal_frames import HISTORY_FRAMES_KEY, HISTORY_KEY, RADAR_HISTORY_KEY
from opencood_radar.errors import DataError, ModelConfigError

SCOPE_KEYS = ["voxel_size", "lidar_range", "anchor_number", "max_cav", "lidar_pillar", "radar_pillar",
              "base_bev_backbone", "shrink_header", "fusion_args"]
#: current-frame and previous-frame batch keys of each pillar branch
BRANCH_INPUTS = {"lidar": ("processed_lidar", HISTORY_KEY), "radar": ("processed_radar", RADAR_HISTORY_KEY)}
SCOPE_FUSION_KEYS = ["voxel_size", "downsample_rate", "in_channels", "multi_scale", "communication", "cross_agent",
                     "temporal_fusion", "late_fusion", "bytes_per_value"]
WHERE = "model.args (point_pillar_scope_radar)"


@MODELS.register()
class PointPillarScopeRadar(nn.Module):
    """``model.args``: ``voxel_size``, ``lidar_range``, ``anchor_number``, ``max_cav`` (agent slots, default 5),
    ``lidar_pillar`` (:class:`PillarBranch`), ``base_bev_backbone``, ``shrink_header``, ``fusion_args``:
    ``voxel_size``, ``downsample_rate`` (1), ``in_channels`` (the shrink output), ``multi_scale`` (true),
    ``communication`` ``{thre, gaussian_smooth}``, ``cross_agent``, ``temporal_fusion``, ``late_fusion``,
    ``bytes_per_value`` (docs/models.md, "Scope")."""

    def __init__(self, args: dict):
        super().__init__()
        a = check_args(args, WHERE, SCOPE_KEYS, ["voxel_size", "lidar_range", "anchor_number", "lidar_pillar",
                                                 "base_bev_backbone", "shrink_header", "fusion_args"])
        self.voxel_size = as_float_list(a["voxel_size"], "model.args.voxel_size", 3)
        self.lidar_range = as_float_list(a["lidar_range"], "model.args.lidar_range", 6)
        self.grid_size = grid_size_from_range(self.voxel_size, self.lidar_range, "model.args")
        self.max_cav = int(a.get("max_cav", 5))
        if self.max_cav < 1:
            raise ModelConfigError(f"model.args.max_cav: expected an integer >= 1, got {a.get('max_cav')!r}")
        self.lidar = PillarBranch(a["lidar_pillar"], "lidar", self.voxel_size, self.lidar_range, "model.args.lidar_pillar")
        self.radar = None
        if a.get("radar_pillar") is not None:  # Scope-LR: radar pillars scattered next to the LiDAR's (our LR rule)
            self.radar = PillarBranch(a["radar_pillar"], "radar", self.voxel_size, self.lidar_range,
                                      "model.args.radar_pillar")
        self.bev_channels = self.lidar.out_channels + (self.radar.out_channels if self.radar is not None else 0)
        self.backbone = build_bev_backbone(a["base_bev_backbone"], self.bev_channels)
        self.shrink = DownsampleConv.from_config(a["shrink_header"], self.backbone.out_channels)
        C = self.shrink.out_channels
        f = check_args(a["fusion_args"], "model.args.fusion_args", SCOPE_FUSION_KEYS,
                       ["voxel_size", "downsample_rate", "in_channels", "multi_scale"])
        if f["multi_scale"] is not True:
            raise ModelConfigError("model.args.fusion_args.multi_scale: Scope fuses at every backbone level; "
                                   f"expected true, got {f['multi_scale']!r}")
        if float(f["downsample_rate"]) != 1.0:
            raise ModelConfigError("model.args.fusion_args.downsample_rate: expected 1 (multi-scale fusion reads the "
                                   f"scattered map), got {f['downsample_rate']!r}")
        fv = as_float_list(f["voxel_size"], "model.args.fusion_args.voxel_size", 3)
        if any(abs(x - y) > 1e-9 for x, y in zip(fv, self.voxel_size)):
            raise ModelConfigError(f"model.args.fusion_args.voxel_size: {fv} differs from model.args.voxel_size "
                                   f"{self.voxel_size}")
        if int(f["in_channels"]) != C:
            raise ModelConfigError(f"model.args.fusion_args.in_channels: expected {C} (the shrink_header output), "
                                   f"got {f['in_channels']!r}")
        strides = 1
        for s in self.backbone.layer_strides:
            strides *= int(s)
        self.pad_multiple = strides
        self.out_stride = float(self.backbone.stride)
        for s in as_float_list(a["shrink_header"]["stride"], "model.args.shrink_header.stride"):
            self.out_stride *= s
        if self.out_stride != float(self.backbone.layer_strides[0]):
            raise ModelConfigError("model.args.shrink_header / base_bev_backbone: the maps the head reads must have the "
                                   "resolution of backbone level 0 (upsample_strides[0] = 1, shrink stride 1), got "
                                   f"output stride {self.out_stride:g}")
        nx, ny, _ = self.grid_size
        ph, pw = ny + (-ny) % strides, nx + (-nx) % strides
        self.padded_hw = (ph, pw)
        hw = (int(ph // self.out_stride), int(pw // self.out_stride))
        self.temporal = ContextAwareTemporal.from_config(f.get("temporal_fusion"), C, hw)
        self.collaboration = ScopeCollaboration(self.backbone.level_channels, self.max_cav, f.get("communication"),
                                                f.get("cross_agent"), self.voxel_size, self.lidar_range[:2],
                                                f.get("bytes_per_value", 4))
        self.collaboration.message_modality = "lidar" if self.radar is None else "lidar+radar"
        self.late_fusion = ImportanceAwareFusion.from_config(f.get("late_fusion"))
        self.head = AnchorHead(C, int(a["anchor_number"]))

    @property
    def comm_threshold(self):
        """The messages' confidence threshold, settable at run time (``model.comm_threshold = 0.05``)."""
        return self.collaboration.comm_threshold

    @comm_threshold.setter
    def comm_threshold(self, value) -> None:
        self.collaboration.comm_threshold = value

    def _bev(self, batch: dict, frame: int, n: int, available=None):
        """The pillar inputs of the current (``frame`` 0) or previous (1) frames, coords [agent, z, y, x] ->
        ``(S, F)``: the scattered maps (n, C0, H, W) of the padded grid (LiDAR channels first, then radar) and the
        backbone + shrink maps (n, C, h, w). ``available`` ``{kind: (n,) bool or None}`` (mixed fleets)."""
        nz = self.grid_size[2]
        S, off = None, 0
        for kind, branch in (("lidar", self.lidar), ("radar", self.radar)):
            if branch is None:
                continue
            key = BRANCH_INPUTS[kind][frame]
            if key not in batch:
                raise DataError(f"batch: missing {key!r} (model.args.{kind}_pillar reads it; have {sorted(batch)})")
            vox = batch[key]
            feats = branch.vfe(vox["voxel_features"], vox["voxel_num_points"], vox["voxel_coords"])
            feats = mask_pillars_by_agent(feats, vox["voxel_coords"], (available or {}).get(kind))
            if S is None:
                S = feats.new_zeros((n, self.bev_channels) + self.padded_hw)
            scatter_pillars_into(S, feats, vox["voxel_coords"], off, nz)
            off += branch.out_channels // nz
        return S, self.shrink(self.backbone(S))

    def forward(self, batch: dict) -> dict:
        """Reads ``processed_lidar`` (and ``processed_radar`` with ``radar_pillar``; voxel coords [agent, z, y, x]
        over N = sum(record_len) agents),
        ``record_len`` (B,) list or tensor, ``pairwise_t_matrix`` (B, L, L, 4, 4), ``processed_lidar_history``
        (and ``processed_radar_history``: the ego's previous frames, agent index b * K + k, k = 0 for t-1,
        already in the ego's current frame)
        and ``history_frames`` K (dataset key ``temporal.frames``), optional ``modality_available``.
        Writes ``psm`` (B, A, H, W), ``rm`` (B, 7A, H, W), ``psm_single`` / ``rm_single`` (N, ...),
        ``psm_temporal`` / ``rm_temporal`` and ``psm_cross`` / ``rm_cross`` (B, ...), ``fusion_weights``
        (B, 3, H, W) (temporal, ego, cross-agent), ``comm_rate`` 0-dim, ``comm_volume`` (docs/models.md)."""
        voxelize_batch_inputs(batch)
        if HISTORY_KEY not in batch or HISTORY_FRAMES_KEY not in batch:
            raise DataError(f"batch: Scope needs the ego's previous frames ({HISTORY_KEY!r}, {HISTORY_FRAMES_KEY!r}); "
                            "set the dataset key temporal: {frames: K} (docs/data.md) in the hypes")
        for key in (HISTORY_KEY, RADAR_HISTORY_KEY):
            if is_deferred(batch.get(key)):
                batch[key] = voxelize_batch_entry(batch[key])
        K = int(batch[HISTORY_FRAMES_KEY])
        lens = as_lengths(batch["record_len"])
        B, N = len(lens), sum(lens)
        S, feats = self._bev(batch, 0, N, {k: modality_availability(batch, k, N) for k in ("lidar", "radar")})
        _, past = self._bev(batch, 1, B * K)
        psm_single, rm_single = self.head(feats)
        ego = ego_rows(feats, lens)
        temporal = self.temporal(ego, past.view(B, K, *past.shape[1:]))
        psm_t, rm_t = self.head(temporal)
        ny, nx = self.grid_size[1], self.grid_size[0]
        h, w = int(ny // self.out_stride), int(nx // self.out_stride)
        col = self.collaboration(S, psm_single, lens, batch["pairwise_t_matrix"], self.backbone, (h, w))
        cross = self.shrink(col["fused"])
        psm_c, rm_c = self.head(cross)
        final, weights = self.late_fusion([temporal, ego, cross], [psm_t, ego_rows(psm_single, lens), psm_c])
        psm, rm = self.head(final)

        def crop(t):
            return t[..., :h, :w]

        return {"psm": crop(psm), "rm": crop(rm), "psm_single": crop(psm_single), "rm_single": crop(rm_single),
                "psm_temporal": crop(psm_t), "rm_temporal": crop(rm_t), "psm_cross": crop(psm_c),
                "rm_cross": crop(rm_c), "fusion_weights": crop(weights), "comm_rate": col["comm_rate"],
                "comm_volume": col["comm_volume"]}
