"""Image trunks for the camera branch: a small CNN (default, no downloads) or a timm backbone (optional)."""
from __future__ import annotations

import torch
import torch.nn as nn

from opencood_radar.errors import ModelConfigError


class SmallImageTrunk(nn.Module):
    """Conv-BN-ReLU stages, each halving the resolution, to an output stride ``downsample`` (a power of 2).

    Stage ``s`` has ``min(base_channels * 2**s, out_channels)`` channels (``base_channels`` defaults to
    ``out_channels // 2``), then a 1x1 conv to ``out_channels``.
    """

    def __init__(self, out_channels: int, downsample: int = 8, base_channels: int = None):
        super().__init__()
        n = int(downsample).bit_length() - 1
        if downsample < 2 or (1 << n) != int(downsample):
            raise ModelConfigError(f"img_params.img_downsample: expected a power of 2 >= 2, got {downsample!r}")
        base = max(int(out_channels) // 2, 4) if base_channels is None else int(base_channels)
        layers, c_in = [], 3
        for s in range(n):
            c_out = min(base * 2 ** s, int(out_channels))
            layers += [nn.Conv2d(c_in, c_out, 3, stride=2, padding=1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True),
                       nn.Conv2d(c_out, c_out, 3, padding=1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True)]
            c_in = c_out
        layers += [nn.Conv2d(c_in, out_channels, 1)]
        self.net = nn.Sequential(*layers)
        self.out_channels = int(out_channels)
        self.downsample = int(downsample)

    def forward(self, imgs: torch.Tensor) -> torch.Tensor:
        """Reads imgs (M, 3, Hi, Wi) normalised RGB; writes (M, out_channels, Hi/ds, Wi/ds)."""
        return self.net(imgs)


class TimmImageTrunk(nn.Module):
    """A ``timm`` backbone (``features_only``, no pretrained download) taken at stride ``downsample``, 1x1 to ``out_channels``."""

    def __init__(self, name: str, out_channels: int, downsample: int = 8, pretrained: bool = False):
        super().__init__()
        try:
            import timm  # noqa: WPS433 (optional dependency)
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise ModelConfigError(
                f"img_params.backbone: {name!r} needs the optional package 'timm' (pip install timm); "
                f"use backbone: small_cnn for the built-in trunk") from exc
        try:
            self.body = timm.create_model(name, pretrained=bool(pretrained), features_only=True)
        except Exception as exc:  # timm raises RuntimeError for unknown names
            raise ModelConfigError(f"img_params.backbone: timm cannot build {name!r}: {exc}") from exc
        reductions = list(self.body.feature_info.reduction())
        if int(downsample) not in reductions:
            raise ModelConfigError(
                f"img_params.img_downsample: timm model {name!r} offers strides {reductions}, got {downsample}")
        self.level = reductions.index(int(downsample))
        self.proj = nn.Conv2d(self.body.feature_info.channels()[self.level], out_channels, 1)
        self.out_channels = int(out_channels)
        self.downsample = int(downsample)

    def forward(self, imgs: torch.Tensor) -> torch.Tensor:
        """Reads imgs (M, 3, Hi, Wi); writes (M, out_channels, Hi/ds, Wi/ds)."""
        return self.proj(self.body(imgs)[self.level])


def build_image_trunk(name: str, out_channels: int, downsample: int) -> nn.Module:
    """``small_cnn`` (default) or any timm model name."""
    if name in (None, "small_cnn"):
        return SmallImageTrunk(out_channels, downsample)
    return TimmImageTrunk(str(name), out_channels, downsample)
