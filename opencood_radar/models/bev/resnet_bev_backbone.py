"""ResNet BEV backbone (Where2comm's ``resnet: true`` option): residual stages instead of plain conv stacks.

Structure (Where2comm's ``ResNetBEVBackbone`` over a torchvision-style ``ResNetModified`` without stem):
stage ``i`` = ``layer_nums[i]`` BasicBlocks of ``num_filters[i]`` channels, the first with stride
``layer_strides[i]`` and a 1x1-conv + BN shortcut when the stride or width changes; the deblocks, the
concatenation and the optional extra deblock are those of :class:`BaseBEVBackbone`. Parameter names follow
torchvision (``resnet.layer1.0.conv1.weight``, ``...bn1``, ``...downsample.0``) so torchvision-style
checkpoints map by name. Written in plain torch (torchvision is not required).
"""
from __future__ import annotations

from typing import List, Sequence

import numpy as np
import torch
from torch import nn

from opencood_radar.errors import ModelConfigError
from ..vfe.args import as_float_list, as_int_list
from .base_bev_backbone import BaseBEVBackbone


class BasicBlock(nn.Module):
    """torchvision's BasicBlock: conv3x3(stride) -> BN -> ReLU -> conv3x3 -> BN, + shortcut, ReLU."""

    expansion = 1

    def __init__(self, inplanes: int, planes: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(planes, planes, 3, stride=1, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = None
        if stride != 1 or inplanes != planes:
            self.downsample = nn.Sequential(nn.Conv2d(inplanes, planes, 1, stride=stride, bias=False), nn.BatchNorm2d(planes))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class _ResNetStages(nn.Module):
    """``layer1 .. layerK`` (torchvision names), no stem, no pooling."""

    def __init__(self, inplanes: int, layer_nums: Sequence[int], layer_strides: Sequence[int], num_filters: Sequence[int]):
        super().__init__()
        self.num_layers = len(layer_nums)
        c = int(inplanes)
        for i, (n, s, f) in enumerate(zip(layer_nums, layer_strides, num_filters)):
            if n < 1:
                raise ModelConfigError(f"base_bev_backbone.layer_nums[{i}]: a ResNet stage needs >= 1 block, got {n}")
            blocks = [BasicBlock(c, f, s)] + [BasicBlock(f, f, 1) for _ in range(n - 1)]
            setattr(self, f"layer{i + 1}", nn.Sequential(*blocks))
            c = f
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.constant_(m.weight, 1)
                nn.init.constant_(m.bias, 0)

    def stages(self) -> List[nn.Module]:
        return [getattr(self, f"layer{i + 1}") for i in range(self.num_layers)]


class ResNetBEVBackbone(BaseBEVBackbone):
    """Where2comm's ResNet BEV backbone; the same interface as :class:`BaseBEVBackbone` (``blocks``,
    ``forward_levels``, ``upsample_and_concat``, ``stride``, ``level_channels``), so multi-scale fusion runs
    each residual stage as a level. Where2comm's configs: ``layer_nums [3, 4, 5]``, ``layer_strides
    [2, 2, 2]``, ``num_filters [64, 128, 256]``, ``upsample_strides [1, 2, 4]``, ``num_upsample_filter
    [128, 128, 128]``."""

    def __init__(
        self,
        input_channels: int,
        layer_nums: Sequence[int],
        layer_strides: Sequence[int],
        num_filters: Sequence[int],
        upsample_strides: Sequence[float] = (),
        num_upsample_filter: Sequence[int] = (),
    ):
        nn.Module.__init__(self)
        layer_nums = as_int_list(layer_nums, "base_bev_backbone.layer_nums")
        n = len(layer_nums)
        layer_strides = as_int_list(layer_strides, "base_bev_backbone.layer_strides", n)
        num_filters = as_int_list(num_filters, "base_bev_backbone.num_filters", n)
        upsample_strides = as_float_list(upsample_strides, "base_bev_backbone.upsample_strides")
        num_upsample_filter = as_int_list(num_upsample_filter, "base_bev_backbone.num_upsample_filter")
        if len(upsample_strides) != len(num_upsample_filter) or len(upsample_strides) not in (0, n, n + 1):
            raise ModelConfigError(
                f"base_bev_backbone: upsample_strides {upsample_strides} / num_upsample_filter {num_upsample_filter}: "
                f"expected equal lengths of 0, {n} or {n + 1}")
        self.input_channels = int(input_channels)
        self.num_levels = n
        self.resnet = _ResNetStages(self.input_channels, layer_nums, layer_strides, num_filters)
        self.deblocks = nn.ModuleList()
        if upsample_strides:
            for i in range(n):
                self.deblocks.append(self._deblock(num_filters[i], num_upsample_filter[i], upsample_strides[i]))
        c_out = sum(num_upsample_filter[:n]) if upsample_strides else num_filters[-1]
        if len(upsample_strides) > n:
            self.deblocks.append(self._deblock(c_out, num_upsample_filter[-1], upsample_strides[-1]))
            c_out = num_upsample_filter[-1]
        self.has_extra_deblock = len(upsample_strides) > n
        self.layer_strides = layer_strides
        self.upsample_strides = upsample_strides
        self.level_channels = list(num_filters)
        self.out_channels = int(c_out)
        s = layer_strides[0] / upsample_strides[0] if upsample_strides else float(np.prod(layer_strides))
        if len(upsample_strides) > n:
            s = s / upsample_strides[-1]
        self.stride = s

    @property
    def blocks(self) -> List[nn.Module]:
        """The residual stages, one per level (``resnet.layer1`` ...)."""
        return self.resnet.stages()
