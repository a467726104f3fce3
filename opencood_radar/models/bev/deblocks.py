"""The deblock stage shared by every BEV backbone (OpenCOOD ``base_bev_backbone`` semantics): the level lists of
a ``base_bev_backbone`` section checked once, one deblock per level, the optional extra deblock on the
concatenation, and the resulting output width and stride.

Deblock ``i`` brings level ``i`` to a common resolution: ConvTranspose with kernel = stride =
``upsample_strides[i]`` if >= 1, else a strided conv with stride ``1 / upsample_strides[i]``; then BN + ReLU.
One extra entry in ``upsample_strides`` adds a final deblock on the concatenation.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import List, Sequence

import numpy as np
from torch import nn

from opencood_radar.errors import ModelConfigError
from opencood_radar.config.model_args import as_float_list, as_int_list


def bev_bn(c: int) -> nn.BatchNorm2d:
    """The BatchNorm of the BEV backbones (OpenCOOD's ``eps=1e-3, momentum=0.01``)."""
    return nn.BatchNorm2d(c, eps=1e-3, momentum=0.01)


def make_deblock(c_in: int, c_out: int, stride: float) -> nn.Sequential:
    """One deblock: ``ConvTranspose2d(k = s = stride)`` (stride >= 1) or ``Conv2d(k = s = 1 / stride)``, BN, ReLU."""
    if stride >= 1:
        s = int(round(stride))
        conv = nn.ConvTranspose2d(c_in, c_out, s, stride=s, bias=False)
    else:
        s = int(round(1.0 / stride))
        conv = nn.Conv2d(c_in, c_out, s, stride=s, bias=False)
    return nn.Sequential(conv, bev_bn(c_out), nn.ReLU())


@dataclass
class BEVLevels:
    """The checked level lists of a ``base_bev_backbone`` section (``n`` levels)."""

    layer_nums: List[int]
    layer_strides: List[int]
    num_filters: List[int]
    upsample_strides: List[float]
    num_upsample_filter: List[int]

    @property
    def n(self) -> int:
        return len(self.layer_nums)

    @property
    def has_extra_deblock(self) -> bool:
        return len(self.upsample_strides) > self.n

    def level_deblock(self, i: int) -> nn.Sequential:
        """Deblock of level ``i`` (call only when ``upsample_strides`` is given)."""
        return make_deblock(self.num_filters[i], self.num_upsample_filter[i], self.upsample_strides[i])

    def concat_channels(self) -> int:
        """Width of the concatenated deblocked levels (the last level's when there are no deblocks)."""
        return sum(self.num_upsample_filter[: self.n]) if self.upsample_strides else self.num_filters[-1]

    def out_channels(self) -> int:
        return self.num_upsample_filter[-1] if self.has_extra_deblock else self.concat_channels()

    def extra_deblock(self) -> nn.Sequential:
        return make_deblock(self.concat_channels(), self.num_upsample_filter[-1], self.upsample_strides[-1])

    def stride(self) -> float:
        """Output stride w.r.t. the input: ``layer_strides[0] / upsample_strides[0]`` (the product of the
        strides without deblocks), divided by the extra deblock's stride."""
        if self.upsample_strides:
            s = self.layer_strides[0] / self.upsample_strides[0]
        else:
            s = float(np.prod(self.layer_strides))
        if self.has_extra_deblock:
            s = s / self.upsample_strides[-1]
        return s


def parse_bev_levels(where: str, layer_nums: Sequence[int], layer_strides: Sequence[int], num_filters: Sequence[int],
                     upsample_strides: Sequence[float] = (), num_upsample_filter: Sequence[int] = ()) -> BEVLevels:
    """The level lists as ints / floats, checked: >= 1 level, ``layer_strides`` and ``num_filters`` one per level,
    the two upsample lists of equal length 0, n or n + 1. Raises :class:`ModelConfigError` naming ``where``."""
    nums = as_int_list(layer_nums, f"{where}.layer_nums")
    n = len(nums)
    if n < 1:
        raise ModelConfigError(f"{where}.layer_nums: expected >= 1 level, got {layer_nums!r}")
    lv = BEVLevels(nums, as_int_list(layer_strides, f"{where}.layer_strides", n),
                   as_int_list(num_filters, f"{where}.num_filters", n),
                   as_float_list(upsample_strides, f"{where}.upsample_strides"),
                   as_int_list(num_upsample_filter, f"{where}.num_upsample_filter"))
    if len(lv.upsample_strides) != len(lv.num_upsample_filter):
        raise ModelConfigError(
            f"{where}: upsample_strides and num_upsample_filter must have the same length, got "
            f"{lv.upsample_strides} and {lv.num_upsample_filter}")
    if len(lv.upsample_strides) not in (0, n, n + 1):
        raise ModelConfigError(
            f"{where}.upsample_strides: expected 0, {n} or {n + 1} entries (levels={n}), got {lv.upsample_strides}")
    return lv
