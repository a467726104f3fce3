"""2D BEV backbone of PointPillars/SECOND (OpenCOOD ``base_bev_backbone`` semantics), with
per-level access for multi-scale fusion (Where2comm)."""
from __future__ import annotations

from typing import List, Sequence

import numpy as np
import torch
from torch import nn

from opencood_radar.errors import ModelConfigError
from ..vfe.args import as_float_list, as_int_list, check_keys

BASE_BEV_BACKBONE_KEYS = ("layer_nums", "layer_strides", "num_filters", "upsample_strides", "num_upsample_filter")


def _bn(c: int) -> nn.BatchNorm2d:
    return nn.BatchNorm2d(c, eps=1e-3, momentum=0.01)


class BaseBEVBackbone(nn.Module):
    """Level ``i``: ``ZeroPad(1) + Conv3x3(stride layer_strides[i]) + BN + ReLU`` then ``layer_nums[i]``
    x ``Conv3x3 + BN + ReLU``; deblock ``i`` brings level ``i`` to a common resolution
    (ConvTranspose with kernel = stride = ``upsample_strides[i]`` if >= 1, else a strided conv with
    stride ``1 / upsample_strides[i]``), then the deblocked levels are concatenated.
    One extra entry in ``upsample_strides`` adds a final deblock on the concatenation (OpenCOOD).

    ``out_channels = sum(num_upsample_filter)`` (or the extra deblock's width);
    output stride w.r.t. the input = ``layer_strides[0] / upsample_strides[0]`` (``self.stride``).
    """

    def __init__(
        self,
        input_channels: int,
        layer_nums: Sequence[int],
        layer_strides: Sequence[int],
        num_filters: Sequence[int],
        upsample_strides: Sequence[float] = (),
        num_upsample_filter: Sequence[int] = (),
    ):
        super().__init__()
        layer_nums = as_int_list(layer_nums, "base_bev_backbone.layer_nums")
        n = len(layer_nums)
        layer_strides = as_int_list(layer_strides, "base_bev_backbone.layer_strides", n)
        num_filters = as_int_list(num_filters, "base_bev_backbone.num_filters", n)
        upsample_strides = as_float_list(upsample_strides, "base_bev_backbone.upsample_strides")
        num_upsample_filter = as_int_list(num_upsample_filter, "base_bev_backbone.num_upsample_filter")
        if len(upsample_strides) != len(num_upsample_filter):
            raise ModelConfigError(
                "base_bev_backbone: upsample_strides and num_upsample_filter must have the same length, got "
                f"{upsample_strides} and {num_upsample_filter}"
            )
        if len(upsample_strides) not in (0, n, n + 1):
            raise ModelConfigError(
                f"base_bev_backbone.upsample_strides: expected 0, {n} or {n + 1} entries (levels={n}), got {upsample_strides}"
            )
        self.input_channels = int(input_channels)
        self.num_levels = n
        self.blocks = nn.ModuleList()
        self.deblocks = nn.ModuleList()
        c_in = [self.input_channels] + num_filters[:-1]
        for i in range(n):
            layers = [
                nn.ZeroPad2d(1),
                nn.Conv2d(c_in[i], num_filters[i], 3, stride=layer_strides[i], padding=0, bias=False),
                _bn(num_filters[i]),
                nn.ReLU(),
            ]
            for _ in range(layer_nums[i]):
                layers += [nn.Conv2d(num_filters[i], num_filters[i], 3, padding=1, bias=False), _bn(num_filters[i]), nn.ReLU()]
            self.blocks.append(nn.Sequential(*layers))
            if len(upsample_strides) > 0:
                self.deblocks.append(self._deblock(num_filters[i], num_upsample_filter[i], upsample_strides[i]))
        c_out = sum(num_upsample_filter[:n]) if len(upsample_strides) else num_filters[-1]
        if len(upsample_strides) > n:
            self.deblocks.append(self._deblock(c_out, num_upsample_filter[-1], upsample_strides[-1]))
            c_out = num_upsample_filter[-1]
        self.has_extra_deblock = len(upsample_strides) > n
        self.layer_strides = layer_strides
        self.upsample_strides = upsample_strides
        self.level_channels = list(num_filters)
        self.out_channels = int(c_out)
        if len(upsample_strides):
            s = layer_strides[0] / upsample_strides[0]
        else:
            s = float(np.prod(layer_strides))
        if len(upsample_strides) > n:
            s = s / upsample_strides[-1]
        self.stride = s

    @staticmethod
    def _deblock(c_in: int, c_out: int, stride: float) -> nn.Sequential:
        if stride >= 1:
            s = int(round(stride))
            conv = nn.ConvTranspose2d(c_in, c_out, s, stride=s, bias=False)
        else:
            s = int(round(1.0 / stride))
            conv = nn.Conv2d(c_in, c_out, s, stride=s, bias=False)
        return nn.Sequential(conv, _bn(c_out), nn.ReLU())

    @classmethod
    def from_config(cls, cfg: dict, input_channels: int) -> "BaseBEVBackbone":
        """OpenCOOD's ``base_bev_backbone`` section (keys ``BASE_BEV_BACKBONE_KEYS``); ``resnet: true`` builds
        Where2comm's residual variant (:class:`~.resnet_bev_backbone.ResNetBEVBackbone`)."""
        c = check_keys(cfg, "base_bev_backbone", BASE_BEV_BACKBONE_KEYS + ("resnet",),
                       ("layer_nums", "layer_strides", "num_filters"))
        resnet = c.pop("resnet", False)
        if not isinstance(resnet, bool):
            raise ModelConfigError(f"base_bev_backbone.resnet: expected true or false, got {resnet!r}")
        if resnet:
            from .resnet_bev_backbone import ResNetBEVBackbone

            return ResNetBEVBackbone(int(input_channels), **c)
        return cls(int(input_channels), **c)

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
