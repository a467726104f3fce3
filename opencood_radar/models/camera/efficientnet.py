"""EfficientNet-B0 image trunk in plain torch, with the parameter names of ``efficientnet_pytorch``.

BM2CP's official image encoder is ``EfficientNet.from_pretrained("efficientnet-b0")`` of the
``efficientnet_pytorch`` package, read through its block end points (``reduction_3`` / ``_4`` / ``_5``: the
stride-8, -16 and -32 maps). :class:`EfficientNetB0Trunk` computes the same network without that package:

- the same modules under the same names (``_conv_stem``, ``_bn0``, ``_blocks.<i>._expand_conv`` / ``_bn0`` /
  ``_depthwise_conv`` / ``_bn1`` / ``_se_reduce`` / ``_se_expand`` / ``_project_conv`` / ``_bn2``), so the ImageNet
  weight file that ``from_pretrained`` downloads (``efficientnet-b0-355c32eb.pth``) loads key for key
  (:func:`load_efficientnet_weights`; ``_conv_head`` / ``_bn1`` / ``_fc``, the classifier head that BM2CP never
  reads, are reported and ignored);
- batch norm with ``momentum=0.01``, ``eps=1e-3``; swish (SiLU); squeeze-and-excitation on ``int(0.25 x`` block
  input channels``)``; drop-connect on the residual blocks in training with rate ``0.2 x block_index / 16``;
- TensorFlow "SAME" padding computed once for a 224 x 224 input, as ``from_pretrained`` builds it
  (``Conv2dStaticSamePadding``): the same asymmetric pads are applied whatever the real image size.

The end points follow ``extract_endpoints`` (and BM2CP's ``get_eff_features``): ``reduction_k`` is the last map
before the k-th resolution drop; ``reduction_5`` is the last block's output (320 channels, stride 32).
Nothing is ever downloaded.
"""
from __future__ import annotations

import math
from typing import Dict, List, Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F

from .trunk_weights import load_trunk_weights

# (repeats, kernel, stride, expand_ratio, in_channels, out_channels) of EfficientNet-B0's seven stages
# (width and depth multipliers 1.0, squeeze-excitation ratio 0.25)
B0_STAGES: Tuple[Tuple[int, int, int, int, int, int], ...] = (
    (1, 3, 1, 1, 32, 16),
    (2, 3, 2, 6, 16, 24),
    (2, 5, 2, 6, 24, 40),
    (3, 3, 2, 6, 40, 80),
    (3, 5, 1, 6, 80, 112),
    (4, 5, 2, 6, 112, 192),
    (1, 3, 1, 6, 192, 320),
)
SE_RATIO = 0.25
DROP_CONNECT_RATE = 0.2
BN_MOMENTUM = 0.01  # TensorFlow's 0.99 decay
BN_EPS = 1e-3
PAD_REFERENCE_SIZE = 224  # from_pretrained's image_size: the static pads are computed for it
ENDPOINT_CHANNELS = (16, 24, 40, 112, 320)  # reduction_1 .. reduction_5 (strides 2 .. 32)
IGNORED_PREFIXES = ("_conv_head.", "_bn1.", "_fc.")  # efficientnet_pytorch's classifier head


def same_padding(size: int, kernel: int, stride: int) -> Tuple[int, int]:
    """TensorFlow "SAME" padding (before, after) of one axis of length ``size``: the output has
    ``ceil(size / stride)`` cells; ``max((out - 1) * stride + kernel - size, 0)`` zeros, the extra one after."""
    out = math.ceil(size / stride)
    pad = max((out - 1) * stride + kernel - size, 0)
    return pad // 2, pad - pad // 2


class StaticSameConv2d(nn.Conv2d):
    """A conv whose zero padding is fixed at construction for a reference input of ``image_size`` (square)."""

    def __init__(self, c_in: int, c_out: int, kernel: int, stride: int = 1, groups: int = 1, bias: bool = False,
                 image_size: int = PAD_REFERENCE_SIZE):
        super().__init__(c_in, c_out, kernel, stride=stride, groups=groups, bias=bias)
        lo, hi = same_padding(int(image_size), int(kernel), int(stride))
        self.static_pad = (lo, hi, lo, hi)  # (left, right, top, bottom)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if any(self.static_pad):
            x = F.pad(x, self.static_pad)
        return F.conv2d(x, self.weight, self.bias, self.stride, 0, self.dilation, self.groups)


def drop_connect(x: torch.Tensor, rate: float, training: bool) -> torch.Tensor:
    """Stochastic depth of a residual branch: each sample's branch is kept with probability ``1 - rate`` and
    scaled by ``1 / (1 - rate)`` (identity in evaluation or at rate 0)."""
    if not training or rate <= 0.0:
        return x
    keep = 1.0 - rate
    mask = torch.floor(keep + torch.rand((x.shape[0], 1, 1, 1), dtype=x.dtype, device=x.device))
    return x / keep * mask


class MBConvBlock(nn.Module):
    """Mobile inverted bottleneck: (1x1 expand + BN + swish) -> depthwise k x k + BN + swish -> squeeze-and-
    excitation -> 1x1 project + BN (+ the input, with drop-connect, when stride 1 and widths agree)."""

    def __init__(self, c_in: int, c_out: int, kernel: int, stride: int, expand: int, image_size: int):
        super().__init__()
        mid = c_in * expand
        self.has_expand = expand != 1
        if self.has_expand:
            self._expand_conv = StaticSameConv2d(c_in, mid, 1, image_size=image_size)
            self._bn0 = nn.BatchNorm2d(mid, momentum=BN_MOMENTUM, eps=BN_EPS)
        self._depthwise_conv = StaticSameConv2d(mid, mid, kernel, stride=stride, groups=mid, image_size=image_size)
        self._bn1 = nn.BatchNorm2d(mid, momentum=BN_MOMENTUM, eps=BN_EPS)
        squeezed = max(1, int(c_in * SE_RATIO))
        self._se_reduce = nn.Conv2d(mid, squeezed, 1)
        self._se_expand = nn.Conv2d(squeezed, mid, 1)
        self._project_conv = nn.Conv2d(mid, c_out, 1, bias=False)
        self._bn2 = nn.BatchNorm2d(c_out, momentum=BN_MOMENTUM, eps=BN_EPS)
        self.residual = stride == 1 and c_in == c_out

    def forward(self, inputs: torch.Tensor, drop_rate: float = 0.0) -> torch.Tensor:
        x = inputs
        if self.has_expand:
            x = F.silu(self._bn0(self._expand_conv(x)))
        x = F.silu(self._bn1(self._depthwise_conv(x)))
        s = self._se_expand(F.silu(self._se_reduce(F.adaptive_avg_pool2d(x, 1))))
        x = torch.sigmoid(s) * x
        x = self._bn2(self._project_conv(x))
        if self.residual:
            x = drop_connect(x, drop_rate, self.training) + inputs
        return x


class EfficientNetB0Trunk(nn.Module):
    """EfficientNet-B0 body (stem + 16 MBConv blocks, no head). ``forward`` reads (M, 3, H, W) and returns the end
    points ``{reduction_1 .. reduction_5}`` (strides 2, 4, 8, 16, 32; channels :data:`ENDPOINT_CHANNELS`).

    ``channels`` lists the widths of the stride-4 .. stride-32 maps (24, 40, 112, 320), the pyramid an image
    neck reads (:meth:`pyramid`)."""

    name = "efficientnet-b0"

    def __init__(self):
        super().__init__()
        size = PAD_REFERENCE_SIZE
        self._conv_stem = StaticSameConv2d(3, 32, 3, stride=2, image_size=size)
        self._bn0 = nn.BatchNorm2d(32, momentum=BN_MOMENTUM, eps=BN_EPS)
        size = math.ceil(size / 2)
        blocks: List[nn.Module] = []
        for repeats, k, s, e, c_in, c_out in B0_STAGES:
            for r in range(repeats):
                stride = s if r == 0 else 1
                blocks.append(MBConvBlock(c_in if r == 0 else c_out, c_out, k, stride, e, size))
                size = math.ceil(size / stride)
        self._blocks = nn.ModuleList(blocks)
        self.channels: List[int] = list(ENDPOINT_CHANNELS[1:])

    def endpoints(self, x: torch.Tensor) -> Dict[str, torch.Tensor]:
        """The ``reduction_k`` maps, as ``efficientnet_pytorch``'s ``extract_endpoints`` (without its head)."""
        out: Dict[str, torch.Tensor] = {}
        x = F.silu(self._bn0(self._conv_stem(x)))
        prev = x
        n = len(self._blocks)
        for i, block in enumerate(self._blocks):
            x = block(x, drop_rate=DROP_CONNECT_RATE * float(i) / n)
            if prev.shape[-2] > x.shape[-2]:
                out[f"reduction_{len(out) + 1}"] = prev
            prev = x
        out[f"reduction_{len(out) + 1}"] = x
        return out

    def pyramid(self, x: torch.Tensor) -> List[torch.Tensor]:
        """The stride-4, -8, -16 and -32 maps (``reduction_2`` .. ``reduction_5``)."""
        e = self.endpoints(x)
        return [e[f"reduction_{k}"] for k in range(2, 6)]

    def forward(self, x: torch.Tensor) -> Dict[str, torch.Tensor]:
        return self.endpoints(x)


def load_efficientnet_weights(trunk: EfficientNetB0Trunk, state_dict_or_path) -> dict:
    """Load ``efficientnet_pytorch``-named EfficientNet-B0 weights (e.g. ``efficientnet-b0-355c32eb.pth``, or a
    ``state_dict`` of ``EfficientNet.from_name("efficientnet-b0")``) into ``trunk``: strict on the trunk's keys
    and shapes, the classifier head (``_conv_head``, ``_bn1``, ``_fc``) ignored. Raises
    :class:`~opencood_radar.errors.CheckpointError` naming the file and the offending keys."""
    return load_trunk_weights(trunk, state_dict_or_path, IGNORED_PREFIXES,
                              "an efficientnet_pytorch efficientnet-b0 state_dict")
