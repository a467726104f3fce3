"""Where2comm collaboration: confidence-masked messages, warping to the ego, per-location agent fusion."""
from __future__ import annotations

from typing import Optional, Sequence, Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F

from opencood_radar.errors import ModelConfigError
from ..vfe.args import as_float_list, check_keys
from .agent_fusion import build_agg_operator
from .communication import Communication, regroup
from .warping import is_identity, normalize_pairwise_tfm, warp_affine

FUSION_ARGS_KEYS = ["voxel_size", "downsample_rate", "in_channels", "multi_scale", "agg_operator", "communication"]


class Where2commFusion(nn.Module):
    """Where2comm's fusion net (single- or multi-scale), shared by both detector families.

    Args:
        voxel_size: (dx, dy, dz) metres of one BEV cell at the resolution of the fusion input.
        downsample_rate: cell size of the fusion input in voxels (1 for multi-scale, which receives the
            scattered pillar map; the backbone output stride for single-scale).
        in_channels: channels of the features the detection head reads (Where2comm's meaning; for
            single-scale that is the fusion input, checked at run time).
        multi_scale: fuse every backbone level (the backbone is then passed to ``forward``).
        agg_operator: ``{mode: ATTEN|MAX}``; communication: see :class:`Communication` (None: send all).
        bev_origin: (x_min, y_min) metres of the grid's first cell corner in the LiDAR frame (from the
            detector's range); the grid centre follows from the map's actual size (padding allowed).
    """

    def __init__(
        self,
        voxel_size: Sequence[float],
        downsample_rate: float,
        in_channels: int,
        multi_scale: bool,
        agg_operator: dict,
        communication: Optional[dict] = None,
        bev_origin: Optional[Sequence[float]] = None,
    ):
        super().__init__()
        self.voxel_size = as_float_list(voxel_size, "fusion_args.voxel_size", 3)
        self.downsample_rate = float(downsample_rate)
        self.in_channels = int(in_channels)
        self.multi_scale = bool(multi_scale)
        self.agg_cfg = dict(agg_operator)
        self.agg = build_agg_operator(agg_operator)
        fd = self.agg_cfg.get("feature_dim")
        if fd is not None and int(fd) != self.in_channels:
            raise ModelConfigError(
                f"fusion_args.agg_operator.feature_dim: {fd} disagrees with fusion_args.in_channels {self.in_channels}")
        self.communication = Communication.from_config(communication, "fusion_args.communication") if communication else None
        self.bev_origin = None if bev_origin is None else (float(bev_origin[0]), float(bev_origin[1]))

    @classmethod
    def from_config(cls, cfg: dict, bev_origin=None, where: str = "model.args.fusion_args") -> "Where2commFusion":
        c = check_keys(cfg, where, FUSION_ARGS_KEYS, ["voxel_size", "downsample_rate", "in_channels", "multi_scale", "agg_operator"])
        return cls(c["voxel_size"], c["downsample_rate"], c["in_channels"], c["multi_scale"], c["agg_operator"],
                   c.get("communication"), bev_origin)

    # ------------------------------------------------------------------------------------------
    def _masks(self, psm_single, record_len, like: torch.Tensor, valid_hw):
        if self.communication is None:
            return None, like.new_zeros(())
        return self.communication(psm_single, record_len, valid_hw)

    def bev_center(self, H: int, W: int):
        """(x, y) metres of the centre of an H x W input grid (OpenCOOD: the origin when no range is known)."""
        if self.bev_origin is None:
            return (0.0, 0.0)
        return (self.bev_origin[0] + W * self.voxel_size[0] * self.downsample_rate / 2.0,
                self.bev_origin[1] + H * self.voxel_size[1] * self.downsample_rate / 2.0)

    def _fuse_level(self, x: torch.Tensor, record_len, affine, identity: bool) -> torch.Tensor:
        """x (N, C, H, W) -> (B, C, H, W): warp each sample's agents to its ego, aggregate per location."""
        H, W = x.shape[-2:]
        out = []
        for b, feats in enumerate(regroup(x, record_len)):
            L = feats.shape[0]
            if not identity and L > 1:
                feats = warp_affine(feats, affine[b, 0, :L], (H, W))
            out.append(self.agg(feats))
        return torch.stack(out, 0)

    def forward(
        self,
        x: torch.Tensor,
        psm_single: torch.Tensor,
        record_len: torch.Tensor,
        pairwise_t_matrix: torch.Tensor,
        backbone: Optional[nn.Module] = None,
        valid_hw=None,
    ) -> Tuple[torch.Tensor, torch.Tensor]:
        """Collaborative fusion.

        Reads: ``x`` (N, C, H, W) per-CAV BEV features in each CAV's LiDAR frame (single-scale: the
        shrunk backbone output; multi-scale: the pre-backbone BEV map, run through ``backbone.blocks``
        here); ``psm_single`` (N, A, h, w) single-agent class logits (h, w = the level-0 grid for
        multi-scale, the input grid for single-scale; resized by nearest neighbour otherwise);
        ``record_len`` (B,); ``pairwise_t_matrix`` (B, max_cav, max_cav, 4, 4) metric, [b, i, j] = i -> j.
        ``valid_hw``: real (unpadded) size of ``psm_single`` (see :class:`Communication`).
        Returns ``(fused, comm_rate)``: fused (B, C', H', W') ego-frame features (multi-scale: the
        backbone's up-sampled concatenation), comm_rate 0-dim tensor in [0, 1].
        """
        H, W = x.shape[-2:]
        identity = is_identity(pairwise_t_matrix)
        affine = None if identity else normalize_pairwise_tfm(
            pairwise_t_matrix, H, W, self.voxel_size, self.downsample_rate, self.bev_center(H, W))
        if not self.multi_scale:
            if x.shape[1] != self.in_channels:
                raise ModelConfigError(
                    f"model.args.fusion_args.in_channels: is {self.in_channels} but the fusion input has {x.shape[1]} channels")
            masks, rate = self._masks(psm_single, record_len, x, valid_hw)
            if masks is not None:
                x = x * _resize_mask(masks, x.shape[-2:])
            return self._fuse_level(x, record_len, affine, identity), rate
        if backbone is None:
            raise ValueError("Where2commFusion(multi_scale=True).forward needs the BEV backbone")
        fused_levels, rate = [], x.new_zeros(())
        for i, block in enumerate(backbone.blocks):
            x = block(x)
            if i == 0:
                masks, rate = self._masks(psm_single, record_len, x, valid_hw)
                if masks is not None:
                    x = x * _resize_mask(masks, x.shape[-2:])
            fused_levels.append(self._fuse_level(x, record_len, affine, identity))
        return backbone.upsample_and_concat(fused_levels), rate


def _resize_mask(mask: torch.Tensor, size) -> torch.Tensor:
    if tuple(mask.shape[-2:]) == tuple(size):
        return mask
    return F.interpolate(mask, size=tuple(size), mode="nearest")
