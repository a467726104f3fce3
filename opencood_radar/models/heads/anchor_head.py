"""Anchor-based single-class head (PointPillars/OpenCOOD ``cls_head`` + ``reg_head``)."""
from __future__ import annotations

import torch
from torch import nn

from opencood_radar.errors import ModelConfigError


class AnchorHead(nn.Module):
    """Two 1x1 convolutions: class logits (A per cell) and box deltas (``box_code_size * A``)."""

    def __init__(self, in_channels: int, num_anchors: int, box_code_size: int = 7):
        super().__init__()
        if int(num_anchors) < 1 or int(box_code_size) < 1 or int(in_channels) < 1:
            raise ModelConfigError(
                f"AnchorHead: in_channels, num_anchors, box_code_size must be >= 1, got {in_channels}, {num_anchors}, {box_code_size}"
            )
        self.num_anchors = int(num_anchors)
        self.box_code_size = int(box_code_size)
        self.cls_head = nn.Conv2d(int(in_channels), self.num_anchors, 1)
        self.reg_head = nn.Conv2d(int(in_channels), self.box_code_size * self.num_anchors, 1)
        self.out_channels = self.num_anchors * (1 + self.box_code_size)

    def forward(self, x: torch.Tensor):
        """Reads (N, in_channels, H, W) BEV features; writes ``(psm (N, A, H, W) logits,
        rm (N, box_code_size * A, H, W) box deltas in OpenCOOD's anchor encoding)``.

        The two 1x1 convolutions run in fp32 also under AMP autocast (a negligible cost): scores and box deltas
        keep full precision for the loss, the decoding and the ranking of detections (fp16 logits would collapse
        tens of thousands of distinct scores into a few thousand ties)."""
        with torch.autocast(device_type=x.device.type, enabled=False):
            xf = x.float()
            return self.cls_head(xf), self.reg_head(xf)
