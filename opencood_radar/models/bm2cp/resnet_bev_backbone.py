"""BM2CP's ResNet BEV backbone: residual levels (``resnet.layer0`` .. ``layer{n-1}``) + up-sampling deblocks.

Level ``i`` is ``layer_nums[i]`` :class:`~opencood_radar.models.bm2cp.resnet.BasicBlock` s of
``num_filters[i]`` channels, the first with stride ``layer_strides[i]`` (and a 1x1 projection); deblock ``i``
(ConvTranspose k = s = ``upsample_strides[i]``, or a strided conv for strides < 1, + BN + ReLU) brings the level
to the common resolution, the deblocked levels are concatenated (one extra ``upsample_strides`` entry adds a
final deblock). Same per-level interface as :class:`~opencood_radar.models.bev.BaseBEVBackbone`
(``blocks``, ``forward_levels``, ``upsample_and_concat``, ``stride``, ``out_channels``) for multi-scale fusion.
"""
from __future__ import annotations

from typing import List, Sequence

import numpy as np
import torch
import torch.nn as nn

from opencood_radar.errors import ModelConfigError
from ..vfe.args import as_float_list, as_int_list, check_keys
from .resnet import BasicBlock, init_resnet_, make_res_layer

RESNET_BEV_KEYS = ("layer_nums", "layer_strides", "num_filters", "upsample_strides", "num_upsample_filter", "inplanes")


def _bn(c: int) -> nn.BatchNorm2d:
    return nn.BatchNorm2d(c, eps=1e-3, momentum=0.01)


class _Levels(nn.Module):
    """Holds ``layer0`` .. ``layer{n-1}`` (the official module names, so its weights map one to one)."""

    def __init__(self, layers: Sequence[nn.Module]):
        super().__init__()
        for i, layer in enumerate(layers):
            setattr(self, f"layer{i}", layer)
        self.n = len(layers)

    def level(self, i: int) -> nn.Module:
        return getattr(self, f"layer{i}")


class ResNetBEVBackbone(nn.Module):
    def __init__(self, input_channels: int, layer_nums: Sequence[int], layer_strides: Sequence[int],
                 num_filters: Sequence[int], upsample_strides: Sequence[float] = (),
                 num_upsample_filter: Sequence[int] = (), where: str = "modality_fusion.bev_backbone"):
        super().__init__()
        layer_nums = as_int_list(layer_nums, f"{where}.layer_nums")
        n = len(layer_nums)
        layer_strides = as_int_list(layer_strides, f"{where}.layer_strides", n)
        num_filters = as_int_list(num_filters, f"{where}.num_filters", n)
        ups = as_float_list(upsample_strides, f"{where}.upsample_strides")
        upf = as_int_list(num_upsample_filter, f"{where}.num_upsample_filter")
        if n < 1 or len(ups) != len(upf) or len(ups) not in (0, n, n + 1):
            raise ModelConfigError(f"{where}: expected >= 1 level and 0, {n} or {n + 1} upsample entries of equal "
                                   f"length, got layer_nums {layer_nums}, upsample_strides {ups}, num_upsample_filter {upf}")
        self.input_channels = int(input_channels)
        layers, c = [], self.input_channels
        for i in range(n):
            layers.append(make_res_layer(BasicBlock, c, num_filters[i], layer_nums[i], layer_strides[i]))
            c = num_filters[i]
        self.resnet = _Levels(layers)
        init_resnet_(self.resnet)
        self.deblocks = nn.ModuleList()
        for i in range(len(ups[:n])):
            self.deblocks.append(self._deblock(num_filters[i], upf[i], ups[i]))
        c_out = sum(upf[:n]) if ups else num_filters[-1]
        self.has_extra_deblock = len(ups) > n
        if self.has_extra_deblock:
            self.deblocks.append(self._deblock(c_out, upf[-1], ups[-1]))
            c_out = upf[-1]
        self.num_levels = n
        self.layer_strides = layer_strides
        self.layer_nums = list(layer_nums)
        self.level_channels = list(num_filters)
        self.out_channels = int(c_out)
        s = layer_strides[0] / ups[0] if ups else float(np.prod(layer_strides))
        self.stride = s / ups[-1] if self.has_extra_deblock else s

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
    def from_config(cls, cfg: dict, input_channels: int, where: str = "model.args.modality_fusion.bev_backbone"):
        c = check_keys(cfg, where, RESNET_BEV_KEYS, ("layer_nums", "layer_strides", "num_filters"))
        inplanes = c.pop("inplanes", None)
        if inplanes is not None and int(inplanes) != int(input_channels):
            raise ModelConfigError(f"{where}.inplanes: {inplanes} but the fused map has {input_channels} channels")
        return cls(int(input_channels), where=where, **c)

    @property
    def blocks(self) -> List[nn.Module]:
        return [self.resnet.level(i) for i in range(self.num_levels)]

    def forward_levels(self, x: torch.Tensor) -> List[torch.Tensor]:
        """(N, input_channels, H, W) -> per-level features (before the deblocks)."""
        feats = []
        for i in range(self.num_levels):
            x = self.resnet.level(i)(x)
            feats.append(x)
        return feats

    def upsample_and_concat(self, feats: Sequence[torch.Tensor]) -> torch.Tensor:
        if len(feats) != self.num_levels:
            raise ValueError(f"ResNetBEVBackbone.upsample_and_concat: expected {self.num_levels} levels, got {len(feats)}")
        if len(self.deblocks) == 0:
            return feats[-1]
        ups = [self.deblocks[i](f) for i, f in enumerate(feats)]
        x = torch.cat(ups, dim=1) if len(ups) > 1 else ups[0]
        return self.deblocks[-1](x) if self.has_extra_deblock else x

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Reads (N, input_channels, H, W); writes (N, out_channels, H / stride, W / stride)."""
        if x.dim() != 4 or x.shape[1] != self.input_channels:
            raise ValueError(f"ResNetBEVBackbone: expected (N, {self.input_channels}, H, W), got {tuple(x.shape)}")
        return self.upsample_and_concat(self.forward_levels(x))
