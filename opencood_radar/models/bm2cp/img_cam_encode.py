"""BM2CP's image encoder (``ImgCamEncode``): image trunk -> U-Net-style up-sampling neck -> depth head + image head.

BM2CP's trunk is an ImageNet CNN whose stride-32 and stride-16 (and, for ``img_downsample`` 8 / 4, the
stride-8 / stride-4) features are merged by ``Up`` blocks (bilinear x2 up-sampling of the deeper map,
concatenation with the skip, 3x3 conv + BN + ReLU) into ``chain_channels`` (256) channels at the output stride;
two 1x1 convs then give the depth logits over the D bins (``depth_head``) and the C context channels
(``image_head``). The trunk is BM2CP's EfficientNet-B0 (``name: efficientnet-b0``,
:class:`~opencood_radar.models.camera.efficientnet.EfficientNetB0Trunk`, ``efficientnet_pytorch`` parameter
names: its ImageNet weight file loads) or a ResNet (``resnet18`` / ``34`` / ``50``,
:class:`~opencood_radar.models.bm2cp.resnet.ResNetTrunk`, torchvision names); weights only ever from a file.
"""
from __future__ import annotations

from typing import Optional

import torch
import torch.nn as nn
import torch.nn.functional as F

from opencood_radar.errors import ModelConfigError
from opencood_radar.config.model_args import check_args
from ..camera.efficientnet import EfficientNetB0Trunk, load_efficientnet_weights
from .resnet import RESNET_SPECS, ResNetTrunk, load_resnet_weights

IMAGE_ENCODER_KEYS = ["name", "pretrained", "base_channels", "chain_channels", "freeze_bn"]
EFFICIENTNET_NAMES = ("efficientnet-b0",)


def build_trunk(c: dict, where: str) -> nn.Module:
    """The image trunk the ``image_encoder`` section names (``efficientnet-b0`` or ``resnet18`` / ``34`` / ``50``)."""
    name = str(c.get("name", "resnet18"))
    if name in EFFICIENTNET_NAMES:
        if c.get("base_channels", 64) != 64:
            raise ModelConfigError(f"{where}.base_channels: {name} has fixed widths (its ImageNet weights load "
                                   f"by name); remove the key or use a resnet, got {c['base_channels']!r}")
        return EfficientNetB0Trunk()
    if name not in RESNET_SPECS:
        raise ModelConfigError(f"{where}.name: expected one of {', '.join(EFFICIENTNET_NAMES + tuple(RESNET_SPECS))}, "
                               f"got {name!r}")
    return ResNetTrunk(name, int(c.get("base_channels", 64)))


class Up(nn.Module):
    """``x_deep`` up-sampled x2 (bilinear, align_corners), padded / cropped to ``x_skip``'s size, concatenated
    after it, then Conv3x3 (no bias) + BN + ReLU to ``out_channels``."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.conv = nn.Sequential(nn.Conv2d(in_channels, out_channels, 3, padding=1, bias=False),
                                  nn.BatchNorm2d(out_channels), nn.ReLU(inplace=True))

    def forward(self, x_deep: torch.Tensor, x_skip: torch.Tensor) -> torch.Tensor:
        x = F.interpolate(x_deep, scale_factor=2.0, mode="bilinear", align_corners=True)
        dy, dx = x_skip.shape[-2] - x.shape[-2], x_skip.shape[-1] - x.shape[-1]
        if dy or dx:
            x = F.pad(x, [dx // 2, dx - dx // 2, dy // 2, dy - dy // 2])
        return self.conv(torch.cat([x_skip, x], dim=1))


class ImgCamEncode(nn.Module):
    """Reads imgs (M, 3, Hi, Wi); writes ``(depth_logits (M, D, fH, fW), context (M, C, fH, fW))`` with
    fH = ceil(Hi / img_downsample) (the trunk's rounding).

    Args:
        depth_bins: D; out_channels: C (``bev_dim``); downsample: 4, 8 or 16.
        cfg: ``image_encoder`` section ``{name: efficientnet-b0|resnet18|resnet34|resnet50, pretrained: path|null,
        base_channels: 64 (ResNet only), chain_channels: 256, freeze_bn: false}``.
    """

    def __init__(self, depth_bins: int, out_channels: int, downsample: int, cfg: Optional[dict] = None,
                 where: str = "model.args.img_params.image_encoder"):
        super().__init__()
        c = check_args(cfg or {}, where, IMAGE_ENCODER_KEYS)
        if int(downsample) not in (4, 8, 16):
            raise ModelConfigError(f"model.args.img_params.img_downsample: expected 4, 8 or 16 for the image "
                                   f"encoder, got {downsample!r}")
        self.downsample = int(downsample)
        self.trunk = build_trunk(c, where)
        ch = self.trunk.channels  # widths of the stride-4, 8, 16, 32 maps
        chain = int(c.get("chain_channels", 256))
        self.up1 = Up(ch[3] + ch[2], chain)  # stride 32 -> 16
        if self.downsample <= 8:
            self.up2 = Up(chain + ch[1], chain)  # -> 8
        if self.downsample == 4:
            self.up3 = Up(chain + ch[0], chain)  # -> 4
        self.depth_head = nn.Conv2d(chain, int(depth_bins), 1)
        self.image_head = nn.Conv2d(chain, int(out_channels), 1)
        self.chain_channels = chain
        self.freeze_bn = bool(c.get("freeze_bn", False))
        self.pretrained_report = None
        if c.get("pretrained"):
            loader = load_efficientnet_weights if isinstance(self.trunk, EfficientNetB0Trunk) else load_resnet_weights
            self.pretrained_report = loader(self.trunk, c["pretrained"])

    def train(self, mode: bool = True):
        super().train(mode)
        if mode and self.freeze_bn:  # keep pretrained BN statistics
            for m in self.trunk.modules():
                if isinstance(m, nn.BatchNorm2d):
                    m.eval()
        return self

    def features(self, imgs: torch.Tensor) -> torch.Tensor:
        """(M, 3, Hi, Wi) -> (M, chain_channels, fH, fW) at the output stride."""
        s4, s8, s16, s32 = self.trunk.pyramid(imgs)
        x = self.up1(s32, s16)
        if self.downsample <= 8:
            x = self.up2(x, s8)
        if self.downsample == 4:
            x = self.up3(x, s4)
        return x

    def forward(self, imgs: torch.Tensor):
        x = self.features(imgs)
        return self.depth_head(x), self.image_head(x)
