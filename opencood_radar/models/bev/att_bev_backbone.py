"""AttFuse's BEV backbone (OpenCOOD ``AttBEVBackbone``, Xu et al., "OPV2V", ICRA 2022): the PointPillars/SECOND
backbone of :class:`~.base_bev_backbone.BaseBEVBackbone` run on every agent's map, each level's output fused
across the agents of a sample by per-cell scaled dot-product self-attention (the ego's row kept), and the fused
levels deblocked and concatenated.

The attention is the registered ``att_fuse`` fuser (``softmax(q k^T / sqrt(C)) v`` over the agents at every cell,
q = the ego's feature, k = v = every agent's: row 0 of OpenCOOD's full self-attention, which is all AttFuse keeps).
Like OpenCOOD's, the module does not warp: the agents' maps must already be on the ego's grid
(``fusion.args.proj_first: true``).
"""
from __future__ import annotations

from typing import List, Sequence

import torch

from opencood_radar.errors import ModelConfigError
from ..fusion.fusers import AttFuseFuser, FuserInputs, as_lengths
from opencood_radar.config.model_args import check_args
from .base_bev_backbone import BASE_BEV_BACKBONE_KEYS, BaseBEVBackbone

ATT_BEV_BACKBONE_KEYS = BASE_BEV_BACKBONE_KEYS + ("compression",)


class AttBEVBackbone(BaseBEVBackbone):
    """``forward(x (N, input_channels, H, W), record_len)`` -> (B, out_channels, H / stride, W / stride), B =
    len(record_len); each sample's agents contiguous in x, its ego first. H, W multiples of prod(layer_strides)."""

    def __init__(self, input_channels: int, **cfg):
        super().__init__(input_channels, **cfg)
        self.fuse_modules = torch.nn.ModuleList(AttFuseFuser(c) for c in self.level_channels)

    @classmethod
    def from_config(cls, cfg: dict, input_channels: int, where: str = "model.args.base_bev_backbone") -> "AttBEVBackbone":
        """OpenCOOD's ``base_bev_backbone`` section of AttFuse (``BASE_BEV_BACKBONE_KEYS`` + ``compression``, which
        must be 0: the auto-encoder compression of the messages is not part of this model)."""
        c = check_args(cfg, where, ATT_BEV_BACKBONE_KEYS, ("layer_nums", "layer_strides", "num_filters"))
        comp = c.pop("compression", 0)
        if comp not in (0, None, False):
            raise ModelConfigError(f"{where}.compression: only 0 (no compression) is supported, got {comp!r}")
        return cls(int(input_channels), **c)

    def fuse_levels(self, feats: Sequence[torch.Tensor], record_len) -> List[torch.Tensor]:
        """Per-level (N, C_i, H_i, W_i) -> (B, C_i, H_i, W_i): the ego's self-attention over its sample's agents at
        every cell (every agent sends every cell)."""
        lens = as_lengths(record_len)
        out = []
        for f, fuse in zip(feats, self.fuse_modules):
            sent = f.new_ones((f.shape[0], 1) + tuple(f.shape[-2:]))
            out.append(fuse(FuserInputs(features=f, record_len=lens, comm_mask=sent)))
        return out

    def forward(self, x: torch.Tensor, record_len) -> torch.Tensor:  # type: ignore[override]
        if x.dim() != 4 or x.shape[1] != self.input_channels:
            raise ValueError(f"AttBEVBackbone: expected (N, {self.input_channels}, H, W), got {tuple(x.shape)}")
        lens = as_lengths(record_len)
        if sum(lens) != x.shape[0]:
            raise ValueError(f"AttBEVBackbone: record_len {lens} sums to {sum(lens)}, x has {x.shape[0]} agents")
        return self.upsample_and_concat(self.fuse_levels(self.forward_levels(x), lens))
