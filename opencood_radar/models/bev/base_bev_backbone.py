"""2D BEV backbone of PointPillars/SECOND (OpenCOOD ``base_bev_backbone`` semantics), with
per-level access for multi-scale fusion (Where2comm)."""
from __future__ import annotations

from typing import List, Sequence

import torch
from torch import nn

from .deblocks import BEVLevels, bev_bn, parse_bev_levels

BASE_BEV_BACKBONE_KEYS = ("layer_nums", "layer_strides", "num_filters", "upsample_strides", "num_upsample_filter")


class BaseBEVBackbone(nn.Module):
    """Level ``i``: ``ZeroPad(1) + Conv3x3(stride layer_strides[i]) + BN + ReLU`` then ``layer_nums[i]``
    x ``Conv3x3 + BN + ReLU``; deblock ``i`` brings level ``i`` to a common resolution and the deblocked levels
    are concatenated (:mod:`.deblocks`: ConvTranspose with kernel = stride = ``upsample_strides[i]`` if >= 1,
    else a strided conv with stride ``1 / upsample_strides[i]``; one extra entry in ``upsample_strides`` adds a
    final deblock on the concatenation, OpenCOOD).

    ``out_channels = sum(num_upsample_filter)`` (or the extra deblock's width);
    output stride w.r.t. the input = ``layer_strides[0] / upsample_strides[0]`` (``self.stride``).
    Subclasses replace the levels (:meth:`_build_levels`) and keep the deblocks. Built from a YAML section by
    :func:`~.build_bev_backbone.build_bev_backbone`; ``where`` names the section in errors.
    """

    def __init__(
        self,
        input_channels: int,
        layer_nums: Sequence[int],
        layer_strides: Sequence[int],
        num_filters: Sequence[int],
        upsample_strides: Sequence[float] = (),
        num_upsample_filter: Sequence[int] = (),
        where: str = "base_bev_backbone",
    ):
        super().__init__()
        lv = parse_bev_levels(where, layer_nums, layer_strides, num_filters, upsample_strides, num_upsample_filter)
        self.input_channels = int(input_channels)
        self.num_levels = lv.n
        self.layer_nums = list(lv.layer_nums)
        self._build_levels(lv, where)  # the levels and their deblocks (in this order: the init draws follow it)
        if lv.has_extra_deblock:
            self.deblocks.append(lv.extra_deblock())
        self.has_extra_deblock = lv.has_extra_deblock
        self.layer_strides = lv.layer_strides
        self.upsample_strides = lv.upsample_strides
        self.level_channels = list(lv.num_filters)
        self.out_channels = int(lv.out_channels())
        self.stride = lv.stride()

    def _build_levels(self, lv: BEVLevels, where: str) -> None:
        """``self.blocks`` (plain conv stacks) and ``self.deblocks`` (one per level when upsampling)."""
        self.blocks = nn.ModuleList()
        self.deblocks = nn.ModuleList()
        c_in = [self.input_channels] + lv.num_filters[:-1]
        for i in range(lv.n):
            f = lv.num_filters[i]
            # OpenCOOD's ZeroPad2d(1) + Conv2d(padding=0) is the convolution's own padding=1 (the same values and
            # gradients, tested) without a padded copy of the map; the Identity keeps the layer indices, and so the
            # parameter names, of the official checkpoints
            layers = [nn.Identity(), nn.Conv2d(c_in[i], f, 3, stride=lv.layer_strides[i], padding=1, bias=False),
                      bev_bn(f), nn.ReLU()]
            for _ in range(lv.layer_nums[i]):
                layers += [nn.Conv2d(f, f, 3, padding=1, bias=False), bev_bn(f), nn.ReLU()]
            self.blocks.append(nn.Sequential(*layers))
            if lv.upsample_strides:
                self.deblocks.append(lv.level_deblock(i))

    def forward_levels(self, x: torch.Tensor) -> List[torch.Tensor]:
        """Reads (N, input_channels, H, W); writes the per-level features, level ``i`` of shape
        (N, num_filters[i], H / prod(layer_strides[:i+1]), W / ...) (before the deblocks)."""
        feats = []
        for block in self.blocks:
            x = block(x)
            feats.append(x)
        return feats

    def upsample_and_concat(self, feats: Sequence[torch.Tensor]) -> torch.Tensor:
        """Reads the per-level list from :meth:`forward_levels` (possibly fused per level); writes
        (N, out_channels, H / stride, W / stride): deblocks, concatenation, optional extra deblock."""
        if len(feats) != self.num_levels:
            raise ValueError(f"BaseBEVBackbone.upsample_and_concat: expected {self.num_levels} levels, got {len(feats)}")
        if len(self.deblocks) == 0:
            return feats[-1]
        ups = [self.deblocks[i](f) for i, f in enumerate(feats)]
        x = torch.cat(ups, dim=1) if len(ups) > 1 else ups[0]
        if self.has_extra_deblock:
            x = self.deblocks[-1](x)
        return x

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Reads (N, input_channels, H, W) BEV features; writes (N, out_channels, H / stride, W / stride)."""
        if x.dim() != 4 or x.shape[1] != self.input_channels:
            raise ValueError(f"BaseBEVBackbone: expected (N, {self.input_channels}, H, W), got {tuple(x.shape)}")
        return self.upsample_and_concat(self.forward_levels(x))
